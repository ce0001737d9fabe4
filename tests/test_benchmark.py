"""The throughput benchmark's device measurement runs (on the CPU here; on a GPU where one exists)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import throughput  # noqa: E402


@pytest.mark.parametrize(
    "device",
    ["cpu", pytest.param("cuda", marks=pytest.mark.skipif(
        not torch.cuda.is_available(), reason="no GPU"))],
)  # fmt: skip
def test_device_measurement_times_every_agent_update(device):
    out = throughput.measure_device(device, repeats=1)
    assert out["device"] == device
    cases = {k: v for k, v in out.items() if isinstance(v, dict)}
    assert set(cases) == {
        "car-ddacvar", "td3-halfcheetah", "oddacvar-halfcheetah", "oddacvar-halfcheetah-frozen-vae",
    }  # fmt: skip
    for case in cases.values():
        low, high = case["spread"]
        assert 0 < low <= case["updates_per_s"] <= high
