"""Test-wide settings: headless matplotlib and the smoke profile for every notebook a test executes."""

import os

# Set before any kernel starts, so nbval's and papermill's kernels inherit them.
os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("THESIS_RL_PROFILE", "smoke")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
