"""Input validation helpers shared by every public constructor.

Each helper raises :class:`ValueError` (or :class:`TypeError` for a wrong type) with a message
that names the argument, shows the value, states the allowed range and says what to change.
"""

from __future__ import annotations

import math
from numbers import Real
from typing import Any


def _is_real(value: Any) -> bool:
    return isinstance(value, Real) and not isinstance(value, bool)


def require_real(name: str, value: Any) -> float:
    """Return ``value`` as a float, or raise if it is not a finite real number."""
    if not _is_real(value):
        raise TypeError(f"{name} must be a real number, got {value!r} of type {type(value).__name__}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}; pass a finite number")
    return value


def require_positive(name: str, value: Any, unit: str = "", hint: str = "") -> float:
    """Return ``value`` as a float, or raise unless it is finite and > 0."""
    value = require_real(name, value)
    if value <= 0:
        extra = f" {hint}" if hint else ""
        raise ValueError(
            f"{name} must be > 0{(' ' + unit) if unit else ''}, got {value!r}; pass a positive value.{extra}"
        )
    return value


def require_non_negative(name: str, value: Any, unit: str = "") -> float:
    """Return ``value`` as a float, or raise unless it is finite and >= 0."""
    value = require_real(name, value)
    if value < 0:
        raise ValueError(
            f"{name} must be >= 0{(' ' + unit) if unit else ''}, got {value!r}; pass zero or a positive value"
        )
    return value


def require_in_range(
    name: str, value: Any, low: float, high: float, *, low_open: bool = False, high_open: bool = False
) -> float:
    """Return ``value`` as a float, or raise unless it lies in the stated interval."""
    value = require_real(name, value)
    too_low = value <= low if low_open else value < low
    too_high = value >= high if high_open else value > high
    if too_low or too_high:
        lb = "(" if low_open else "["
        rb = ")" if high_open else "]"
        raise ValueError(f"{name} must lie in {lb}{low}, {high}{rb}, got {value!r}")
    return value


def require_int(name: str, value: Any, minimum: int | None = None, maximum: int | None = None) -> int:
    """Return ``value`` as an int, or raise unless it is an integer within the bounds."""
    if isinstance(value, bool) or not isinstance(value, int):
        try:
            import numpy as np

            if isinstance(value, np.integer):
                value = int(value)
            else:
                raise TypeError
        except TypeError:
            raise TypeError(
                f"{name} must be an integer, got {value!r} of type {type(value).__name__}"
            ) from None
    if minimum is not None and value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    if maximum is not None and value > maximum:
        raise ValueError(f"{name} must be <= {maximum}, got {value}")
    return int(value)
