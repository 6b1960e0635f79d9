"""Validation helpers for the environment's configs and arguments.

Every helper raises :class:`ValueError` (:class:`TypeError` for a wrong type) whose message names
the field, shows the value, states the allowed range and says what to change.
"""

from __future__ import annotations

import math
from numbers import Integral, Real
from typing import Any


def _fail(name: str, value: Any, allowed: str, fix: str) -> ValueError:
    return ValueError(f"{name} = {value!r} is out of range: allowed {allowed}; {fix}")


def real(name: str, value: Any) -> float:
    """``value`` as a finite float, or raise."""
    if isinstance(value, bool) or not isinstance(value, Real):
        raise TypeError(f"{name} must be a real number, got {value!r} of type {type(value).__name__}")
    out = float(value)
    if not math.isfinite(out):
        raise _fail(name, value, "a finite number", "pass a finite value")
    return out


def positive(name: str, value: Any, unit: str, fix: str) -> float:
    """A finite float > 0."""
    out = real(name, value)
    if out <= 0:
        raise _fail(name, value, f"> 0 {unit}".rstrip(), fix)
    return out


def non_negative(name: str, value: Any, unit: str, fix: str) -> float:
    """A finite float >= 0."""
    out = real(name, value)
    if out < 0:
        raise _fail(name, value, f">= 0 {unit}".rstrip(), fix)
    return out


def in_range(name: str, value: Any, low: float, high: float, unit: str, fix: str, low_open: bool = False) -> float:
    """A finite float in ``[low, high]`` (or ``(low, high]``)."""
    out = real(name, value)
    if (out <= low if low_open else out < low) or out > high:
        bracket = "(" if low_open else "["
        raise _fail(name, value, f"{bracket}{low}, {high}] {unit}".rstrip(), fix)
    return out


def integer(name: str, value: Any, low: int, high: int, fix: str) -> int:
    """An integer in ``[low, high]``."""
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise TypeError(f"{name} must be an integer, got {value!r} of type {type(value).__name__}")
    out = int(value)
    if not low <= out <= high:
        raise _fail(name, value, f"integers in [{low}, {high}]", fix)
    return out


def real_tuple(name: str, value: Any) -> tuple[float, ...]:
    """A tuple of finite floats (from any iterable of reals)."""
    if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
        raise TypeError(f"{name} must be a sequence of numbers, got {value!r}")
    return tuple(real(f"{name}[{i}]", v) for i, v in enumerate(value))
