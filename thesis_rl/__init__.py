"""thesis_rl: a literate companion to a thesis on risk-averse reinforcement learning."""

__version__ = "0.1.0"

from . import envs as envs  # registers the Car task with gymnasium as thesis_rl/Car-v0
