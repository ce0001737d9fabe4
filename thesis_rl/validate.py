"""The checks the configs and entry points make of their settings, each with one wording of its
error: what was wrong, with the value given."""

from __future__ import annotations

import numbers
from collections.abc import Iterable
from typing import Any


def check_positive_int(name: str, value: Any) -> None:
    """``value`` is an integer ≥ 1 (numpy integers count; ``True`` and 2.0 do not)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")


def check_positive_ints(obj: Any, names: Iterable[str]) -> None:
    """:func:`check_positive_int` for each attribute ``names`` of ``obj`` (a config)."""
    for name in names:
        check_positive_int(name, getattr(obj, name))


def check_unit_interval(name: str, value: Any) -> None:
    """``value`` lies in [0, 1] (a probability, a discount or a soft-update rate)."""
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"{name} must lie in [0, 1], got {value}")


def check_choice(name: str, value: Any, allowed: Iterable[Any]) -> None:
    """``value`` is one of ``allowed``."""
    allowed = tuple(allowed)
    if value not in allowed:
        listed = ", ".join(repr(a) for a in allowed)
        raise ValueError(f"{name} must be one of {listed}, got {value!r}")
