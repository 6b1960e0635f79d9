"""Piston data sets as in the paper: random pistons in each 0.1-wave subrange.

Subrange ``P_k = (-0.5 + k w, -0.5 + (k + 1) w)`` waves with ``w = 1 / n_subranges`` maps to
region ``R_k``. Labels and bin centres are derived from pistons by :func:`label_of`; they are
circular: ``P_0`` and ``P_{K-1}`` are neighbours modulo one wave.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .checks import require_in_range, require_int


def label_of(piston_waves: torch.Tensor, n_subranges: int = 10) -> torch.Tensor:
    """Subrange index of a piston in waves, after wrapping it into [-0.5, 0.5)."""
    wrapped = torch.remainder(piston_waves + 0.5, 1.0)  # [0, 1)
    return torch.clamp((wrapped * n_subranges).floor().long(), 0, n_subranges - 1)


def bin_center_waves(label: torch.Tensor | np.ndarray | int, n_subranges: int = 10) -> torch.Tensor | np.ndarray:
    """The paper's estimate: the centre of the predicted subrange, in waves (P9 -> 0.45), in float64;
    a torch tensor for a tensor, a numpy array (0-d for an int) otherwise."""
    value = label.to(torch.float64) if isinstance(label, torch.Tensor) else np.asarray(label, dtype=np.float64)
    return -0.5 + (value + 0.5) / n_subranges


def wrap_waves(x: torch.Tensor | np.ndarray) -> torch.Tensor | np.ndarray:
    """Wrap waves into [-0.5, 0.5) (a tensor or a numpy array: ``%`` is each library's remainder,
    with the sign of the divisor)."""
    return (x + 0.5) % 1.0 - 0.5


@dataclass(frozen=True)
class PistonDataset:
    """Pistons (waves) with their labels, split into training and test sets."""

    train_waves: torch.Tensor
    train_labels: torch.Tensor
    test_waves: torch.Tensor
    test_labels: torch.Tensor


def make_dataset(
    samples_per_subrange: int = 1000,
    train_fraction: float = 0.8,
    n_subranges: int = 10,
    seed: int = 0,
) -> PistonDataset:
    """The paper's data: ``samples_per_subrange`` uniform pistons per subrange, split per subrange.

    With the defaults: 8000 training and 2000 test pistons (800 / 200 per subrange).
    """
    samples_per_subrange = require_int("samples_per_subrange", samples_per_subrange, minimum=2)
    require_in_range("train_fraction", train_fraction, 0.0, 1.0, low_open=True, high_open=True)
    n_subranges = require_int("n_subranges", n_subranges, minimum=2)
    gen = torch.Generator().manual_seed(seed)
    width = 1.0 / n_subranges
    u = torch.rand(n_subranges, samples_per_subrange, generator=gen, dtype=torch.float64)
    low = -0.5 + width * torch.arange(n_subranges, dtype=torch.float64)[:, None]
    waves = low + width * u  # (K, S)
    labels = torch.arange(n_subranges)[:, None].expand_as(waves)
    n_train = round(samples_per_subrange * train_fraction)
    if not 0 < n_train < samples_per_subrange:
        raise ValueError(f"train_fraction {train_fraction} leaves an empty split of {samples_per_subrange}")
    return PistonDataset(
        train_waves=waves[:, :n_train].reshape(-1),
        train_labels=labels[:, :n_train].reshape(-1).clone(),
        test_waves=waves[:, n_train:].reshape(-1),
        test_labels=labels[:, n_train:].reshape(-1).clone(),
    )
