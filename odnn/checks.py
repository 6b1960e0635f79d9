"""Input checks for every package: one vocabulary for configurations, constructors and the command line.

A value of the wrong type raises :class:`TypeError` (``"NAME must be a real number, got VALUE of
type T"``); a value out of range raises :class:`ValueError` in one form,
``"NAME must be ALLOWED, got VALUE; FIX"``, which names the argument, states what is allowed,
shows what came and says what to change. ``odnn``, ``phasing_env`` and ``agents`` all check
through these functions; the command line (``piston``) prints such an error as one line and
exits with status 2, so a flag needs no second check of what its configuration checks.

:class:`UserError` is the command line's own mistake (a flag combination, a file that cannot be
written), printed the same way.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from numbers import Integral, Real
from pathlib import Path
from typing import Any

#: Largest seed the commands accept (torch generators take 64-bit seeds; seed + 2 must still fit).
MAX_SEED = 2**63 - 1


class UserError(Exception):
    """A mistake in what the user asked for on the command line: printed as one line, exit status 2."""


def out_of_range(name: str, value: Any, allowed: str, fix: str = "") -> ValueError:
    """The error for ``value`` outside what ``name`` allows (returned, for the caller to raise);
    ``allowed`` is what follows "must be" (an interval reads "must lie in")."""
    verb = "lie" if allowed.startswith("in ") else "be"
    return ValueError(f"{name} must {verb} {allowed}, got {value!r}" + (f"; {fix}" if fix else ""))


def _unit(unit: str) -> str:
    return f" {unit}" if unit else ""


def require_real(name: str, value: Any) -> float:
    """``value`` as a finite float, or raise."""
    if isinstance(value, bool) or not isinstance(value, Real):
        raise TypeError(f"{name} must be a real number, got {value!r} of type {type(value).__name__}")
    out = float(value)
    if not math.isfinite(out):
        raise out_of_range(name, value, "finite", "pass a finite number")
    return out


def require_positive(name: str, value: Any, unit: str = "", fix: str = "pass a positive value") -> float:
    """A finite float > 0."""
    out = require_real(name, value)
    if out <= 0:
        raise out_of_range(name, value, f"> 0{_unit(unit)}", fix)
    return out


def require_non_negative(name: str, value: Any, unit: str = "", fix: str = "pass zero or a positive value") -> float:
    """A finite float >= 0."""
    out = require_real(name, value)
    if out < 0:
        raise out_of_range(name, value, f">= 0{_unit(unit)}", fix)
    return out


def require_in_range(name: str, value: Any, low: float, high: float, unit: str = "", fix: str = "", *,
                     low_open: bool = False, high_open: bool = False) -> float:
    """A finite float in ``[low, high]`` (``(`` / ``)`` with ``low_open`` / ``high_open``)."""
    out = require_real(name, value)
    too_low = out <= low if low_open else out < low
    too_high = out >= high if high_open else out > high
    if too_low or too_high:
        lb, rb = "(" if low_open else "[", ")" if high_open else "]"
        raise out_of_range(name, value, f"in {lb}{low}, {high}{rb}{_unit(unit)}", fix)
    return out


def require_int(name: str, value: Any, minimum: int | None = None, maximum: int | None = None, fix: str = "") -> int:
    """An integer (numpy integers too) within the bounds, or raise."""
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise TypeError(f"{name} must be an integer, got {value!r} of type {type(value).__name__}")
    out = int(value)
    if (minimum is not None and out < minimum) or (maximum is not None and out > maximum):
        if minimum is not None and maximum is not None:
            allowed = f"an integer in [{minimum}, {maximum}]"
        else:
            allowed = f">= {minimum}" if minimum is not None else f"<= {maximum}"
        raise out_of_range(name, value, allowed, fix)
    return out


def require_real_tuple(name: str, value: Any) -> tuple[float, ...]:
    """A tuple of finite floats (from any iterable of reals)."""
    if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
        raise TypeError(f"{name} must be a sequence of numbers, got {value!r}")
    return tuple(require_real(f"{name}[{i}]", v) for i, v in enumerate(value))


def require_bool(name: str, value: Any) -> bool:
    """``value`` if it is ``True`` or ``False``."""
    if not isinstance(value, bool):
        raise TypeError(f"{name} must be True or False, got {value!r}")
    return value


def check_seed(flag: str, value: int, high: int = MAX_SEED) -> int:
    """``value`` unless it lies outside ``[0, high]`` (argparse has already made it an int)."""
    return require_int(flag, value, 0, high, "pass a non-negative seed")


def check_finite(flag: str, value: float, low: float | None = None, low_open: bool = False, fix: str = "") -> float:
    """``value`` unless it is NaN, infinite or below ``low`` (``<= low`` with ``low_open``)."""
    if math.isfinite(value) and (low is None or (value > low if low_open else value >= low)):
        return value
    allowed = "finite" if low is None else f"{'>' if low_open else '>='} {low:g} and finite"
    raise out_of_range(flag, value, allowed, fix)


def check_output(flag: str, path: Path, directory: bool = False, example: str = "out") -> Path:
    """Refuse, before any work, an output ``path`` that cannot be written: a directory where a
    file is wanted (or a file where a directory is), a location under a file, an unwritable one.
    ``example`` is the file name suggested inside a directory given by mistake."""
    if directory and path.exists() and not path.is_dir():
        raise UserError(f"{flag} {path} is an existing file, not a directory; pass a directory "
                        "(it is created if missing)")
    if not directory and path.is_dir():
        raise UserError(f"{flag} {path} is a directory; pass a file path, e.g. {path / example}")
    if directory and path.is_dir():
        if not os.access(path, os.W_OK | os.X_OK):
            raise UserError(f"{flag} {path} is not a writable directory; choose a writable location")
        return path
    ancestor = path.parent
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise UserError(f"{flag} {path} cannot be created: {ancestor} is a file, not a directory; "
                        "choose a path inside a directory")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise UserError(f"{flag} {path} cannot be created: directory {ancestor} is not writable; "
                        "choose a writable location")
    return path


def config_from(name: str, value: Any, kind: type) -> Any:
    """``value`` as a ``kind`` configuration dataclass: an instance, a mapping of its fields, or None
    (returned as None); anything else, or an unknown field, raises ``TypeError`` naming the fields."""
    if value is None or isinstance(value, kind):
        return value
    if isinstance(value, Mapping):
        try:
            return kind(**value)
        except TypeError as exc:
            raise TypeError(f"{name}: {exc}; the fields of {kind.__name__} are "
                            f"{list(kind.__dataclass_fields__)}") from None
    raise TypeError(f"{name} must be a {kind.__name__}, a dict of its fields or None, got {type(value).__name__}")
