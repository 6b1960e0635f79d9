"""Timing primitives and the record every benchmark returns.

Every figure is a median over repeated blocks with its spread (min..max). A figure compared with a
baseline is timed in alternating blocks (contender, baseline, contender, ...) and its ratio is the
median of the per-pair ratios, so a machine that is busy with something else slows both sides of
a pair alike. Nothing here asserts a timing: the numbers are reported, never tested.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import torch


@dataclass(frozen=True)
class Record:
    """One measured figure.

    Attributes:
        section: ``env``, ``optics``, ``training`` or ``controllers``.
        name: What was timed.
        value: Median of the figure.
        unit: Its unit (``us/step``, ``ms/pass``, ``M env-steps/s``, ``samples/s`` ...).
        spread: ``(min, max)`` over the repeats.
        baseline: What it is compared with ('' for none).
        baseline_value: Median of the baseline (same unit), or None.
        ratio: Median per-pair ratio, oriented as described by ``ratio_meaning``, or None.
        ratio_spread: ``(min, max)`` of the per-pair ratios, or None.
        ratio_meaning: How to read the ratio (e.g. "time / CartPole's time").
        params: Sizes of the run (grid, batch, envs, ...).
        extra: Anything else measured alongside (agreement with a reference, targets, ...).
    """

    section: str
    name: str
    value: float
    unit: str
    spread: tuple[float, float]
    baseline: str = ""
    baseline_value: float | None = None
    ratio: float | None = None
    ratio_spread: tuple[float, float] | None = None
    ratio_meaning: str = ""
    params: dict[str, Any] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.ratio is not None and self.ratio_spread is None:
            raise ValueError(f"record {self.name!r} has a ratio but no ratio_spread; time the figure and its "
                             "baseline in alternating blocks and pass the median and (min, max) of the per-pair "
                             "ratios (median_spread)")

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        return asdict(self)

    def line(self) -> str:
        """One human-readable line."""
        size = ", ".join(f"{k} {v}" for k, v in self.params.items())
        text = f"{self.section:<11} {self.name:<46} {_fmt(self.value):>9} {self.unit:<14} " \
               f"[{_fmt(self.spread[0])}..{_fmt(self.spread[1])}]"
        if size:
            text += f"  ({size})"
        if self.ratio is not None:
            text += f"\n{'':<11} {'  vs ' + self.baseline:<46} {_fmt(self.baseline_value)} -> ratio {self.ratio:.3g} " \
                    f"({self.ratio_meaning})"
        for key, value in self.extra.items():
            text += f"\n{'':<11}   {key}: {_fmt(value) if isinstance(value, float) else value}"
        return text


def _fmt(x: float | None) -> str:
    if x is None:
        return "-"
    if x == 0 or 1e-3 <= abs(x) < 1e5:
        return f"{x:.4g}"
    return f"{x:.3e}"


def sync(device: torch.device | None) -> None:
    """Wait for queued CUDA work (a no-op on CPU)."""
    if device is not None and device.type == "cuda":
        torch.cuda.synchronize(device)


def block_seconds(fn: Callable[[], object], calls: int, device: torch.device | None = None) -> float:
    """Seconds per call of ``fn`` over a block of ``calls``."""
    sync(device)
    t0 = time.perf_counter()
    for _ in range(calls):
        fn()
    sync(device)
    return (time.perf_counter() - t0) / calls


def round_robin(fns: dict[str, Callable[[], object]], repeats: int, device: torch.device | None = None,
                calls: dict[str, int] | None = None) -> dict[str, list[float]]:
    """Seconds per call of each function in ``repeats`` rounds; within a round each function runs
    a block of ``calls[name]`` calls (default 1) in turn, after one warm-up block of a quarter."""
    calls = calls if calls is not None else dict.fromkeys(fns, 1)
    for name, fn in fns.items():
        block_seconds(fn, max(1, calls[name] // 4), device)
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            times[name].append(block_seconds(fn, calls[name], device))
    return times


def paired(a: Callable[[], object], b: Callable[[], object], calls_a: int, calls_b: int, repeats: int,
           device: torch.device | None = None) -> tuple[list[float], list[float], list[float]]:
    """Alternating blocks of ``a`` and ``b``: seconds per call of each, and the per-pair ratios a / b."""
    t = round_robin({"a": a, "b": b}, repeats, device, {"a": calls_a, "b": calls_b})
    return t["a"], t["b"], [x / y for x, y in zip(t["a"], t["b"], strict=True)]


def median_spread(values: list[float], scale: float = 1.0) -> tuple[float, tuple[float, float]]:
    """Median and (min, max) of ``values`` times ``scale``."""
    scaled = [v * scale for v in values]
    return statistics.median(scaled), (min(scaled), max(scaled))
