"""The ten photodiode regions R0..R9 on the output plane.

Array layout: masks are ``(n_regions, N, N)`` real (1 inside a region, 0 outside).

The paper does not give the layout; this package's default puts ``n_regions`` square regions
of ``size_px`` neurons on a circle of ``radius_px`` neurons around the axis, region ``k`` at
azimuth ``2 pi k / n_regions`` measured from +x towards +y. A ring suits the circular nature of
the subranges (R0 and R9 are neighbours, as P0 and P9 are) and keeps every region the same
distance from the axis. Both sizes are parameters; regions may not overlap or leave the grid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from .checks import require_int, require_positive, require_real_tuple


@dataclass(frozen=True)
class RegionLayout:
    """Geometry of the detector regions, in neurons of the output grid.

    Attributes:
        n_regions: Number of regions (the paper's 10 subranges of 0.1 wave).
        size_px: Side of each square region, neurons (default 24, i.e. 0.36 mm at 15 um).
        radius_px: Distance of region centres from the axis, neurons (default 80, 1.2 mm).
        gains: Relative gains of the ten photodiode channels in the brightest-region decision (the
            classification is ``argmax_k g_k E_k``), or ``None`` for equal gains (the paper's
            readout). Electronic gains set once on the built sensor; they move each subrange edge
            to where the design wants it (:func:`odnn.readout.fit_region_gains`). The energies,
            the photon counts and the continuous readout do not depend on them.
    """

    n_regions: int = 10
    size_px: int = 24
    radius_px: int = 80
    gains: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        require_int("n_regions", self.n_regions, minimum=2)
        require_int("size_px", self.size_px, minimum=1)
        require_int("radius_px", self.radius_px, minimum=0)
        if self.gains is not None:
            gains = require_real_tuple("gains", self.gains)
            if len(gains) != self.n_regions:
                raise ValueError(f"gains must hold one value per region ({self.n_regions}), got {len(gains)}; "
                                 "give n_regions gains or None for equal gains")
            for i, g in enumerate(gains):
                require_positive(f"gains[{i}]", g, fix="pass positive gains, or None for equal gains")
            object.__setattr__(self, "gains", gains)
        # Neighbouring centres are 2 r sin(pi / n) apart; squares of side s fit if that >= s * sqrt(2).
        chord = 2 * self.radius_px * math.sin(math.pi / self.n_regions)
        if chord < self.size_px * math.sqrt(2):
            raise ValueError(
                f"regions overlap: {self.n_regions} squares of size_px={self.size_px} on radius_px="
                f"{self.radius_px} are only {chord:.1f} neurons apart; increase radius_px to at least "
                f"{math.ceil(self.size_px * math.sqrt(2) / (2 * math.sin(math.pi / self.n_regions)))} "
                "or decrease size_px"
            )

    @classmethod
    def for_grid(cls, grid_n: int, size_px: int | None = None, radius_px: int | None = None) -> RegionLayout:
        """The default layout scaled to a grid of ``grid_n`` neurons (the defaults are for the
        paper's 400), each size at least 2 neurons; ``size_px`` / ``radius_px`` override it."""
        grid_n = require_int("grid_n", grid_n, minimum=1)
        base, scale = cls(), grid_n / 400
        return cls(
            size_px=size_px if size_px is not None else max(2, round(base.size_px * scale)),
            radius_px=radius_px if radius_px is not None else max(2, round(base.radius_px * scale)),
        )

    def centers_px(self) -> list[tuple[float, float]]:
        """Region centres ``(x, y)`` relative to the axis, in neurons."""
        return [
            (self.radius_px * math.cos(2 * math.pi * k / self.n_regions),
             self.radius_px * math.sin(2 * math.pi * k / self.n_regions))
            for k in range(self.n_regions)
        ]

    def masks(self, grid_n: int) -> torch.Tensor:
        """``(n_regions, grid_n, grid_n)`` float32 masks on a grid with the axis at ``grid_n // 2``."""
        grid_n = require_int("grid_n", grid_n, minimum=1)
        reach = self.radius_px + self.size_px / 2 * math.sqrt(2)
        if reach > grid_n // 2 - 1:
            raise ValueError(
                f"regions reach {reach:.0f} neurons from the axis but the output grid has only "
                f"{grid_n // 2 - 1}; decrease radius_px or size_px"
            )
        masks = torch.zeros(self.n_regions, grid_n, grid_n)
        c = grid_n // 2
        for k, (x, y) in enumerate(self.centers_px()):
            x0 = c + round(x - self.size_px / 2)
            y0 = c + round(y - self.size_px / 2)
            masks[k, y0:y0 + self.size_px, x0:x0 + self.size_px] = 1.0
        return masks
