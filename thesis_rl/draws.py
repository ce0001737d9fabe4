"""Random draws that do not depend on the device a run trains on.

The agents and samplers keep their ``torch.Generator`` on the CPU and move what it draws to the device
of the tensors it meets. CUDA's generator draws other numbers from the same seed than the CPU's, so a
generator on the GPU would make a GPU run a different run of the same config (and run folder); with the
draws made on the CPU, a GPU run follows its CPU twin up to floating-point rounding
(``tests/test_cuda.py``). On the CPU, :func:`uniform` and :func:`normal` are ``torch.rand`` and
``torch.randn`` themselves.
"""

from __future__ import annotations

import torch


def _where(generator: torch.Generator | None) -> torch.device:
    """Where ``generator`` draws: its own device, the CPU for torch's global generator (None)."""
    return generator.device if generator is not None else torch.device("cpu")


def uniform(size, generator=None, device=None, dtype=None) -> torch.Tensor:
    """U[0, 1) draws of ``size`` made by ``generator`` on its own device, moved to ``device``."""
    u = torch.rand(size, generator=generator, device=_where(generator), dtype=dtype)
    return u if device is None else u.to(device)


def normal(size, generator=None, device=None, dtype=None) -> torch.Tensor:
    """N(0, 1) draws of ``size`` made by ``generator`` on its own device, moved to ``device``."""
    z = torch.randn(size, generator=generator, device=_where(generator), dtype=dtype)
    return z if device is None else z.to(device)


def integers(high: int, size, generator=None, device=None) -> torch.Tensor:
    """Uniform integers in [0, high) of ``size`` made by ``generator`` on its own device, moved to
    ``device``."""
    i = torch.randint(high, size, generator=generator, device=_where(generator))
    return i if device is None else i.to(device)
