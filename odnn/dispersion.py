"""Material dispersion of the etched layers, and the synthetic wavelength of two bands.

A phase plate etched to depth ``h`` in a material of index ``n(lambda)`` delays light of wavelength
``lambda`` by ``2 pi (n(lambda) - 1) h / lambda``. A layer designed for ``lambda_0`` therefore shows
light of another wavelength its design phases times

    s(lambda) = (n(lambda) - 1) lambda_0 / ((n(lambda_0) - 1) lambda)

(:func:`phase_scale`); with no material named the index is taken as constant and ``s = lambda_0 /
lambda`` (dispersion neglected, the model of a small detuning).

The indices are Sellmeier fits, ``n^2 - 1 = sum_i B_i lambda^2 / (lambda^2 - C_i)`` with ``lambda`` in
micrometres: fused silica from I. H. Malitson, J. Opt. Soc. Am. 55, 1205 (1965), valid 0.21-3.71 um;
N-BK7 from the Schott catalogue, valid 0.3-2.5 um.

Two wavelengths read the piston modulo their synthetic wavelength ``Lambda = l1 l2 / |l1 - l2|``
(:func:`synthetic_wavelength_m`): 600 and 640 nm give 9.6 um, sixteen waves at 600 nm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .checks import require_positive


@dataclass(frozen=True)
class Sellmeier:
    """A three-term Sellmeier fit of a material's refractive index.

    Attributes:
        b: The three oscillator strengths ``B_i``.
        c_um2: The three resonances ``C_i`` in square micrometres.
        valid_um: ``(low, high)`` range of wavelengths the fit was made over, micrometres.
        source: Where the coefficients come from.
    """

    b: tuple[float, float, float]
    c_um2: tuple[float, float, float]
    valid_um: tuple[float, float]
    source: str

    def index(self, wavelength_m: float) -> float:
        """Refractive index at ``wavelength_m``; ``ValueError`` outside the fit's range."""
        lam = require_positive("wavelength_m", wavelength_m, "m") * 1e6
        low, high = self.valid_um
        if not low <= lam <= high:
            raise ValueError(f"wavelength {lam * 1e3:.1f} nm is outside {low * 1e3:.0f}-{high * 1e3:.0f} nm, the range "
                             f"of the material's dispersion data ({self.source}); choose a wavelength inside it")
        l2 = lam * lam
        return math.sqrt(1 + sum(b * l2 / (l2 - c) for b, c in zip(self.b, self.c_um2, strict=True)))


#: The materials with dispersion data, by the name a network configuration gives.
MATERIALS: dict[str, Sellmeier] = {
    "fused_silica": Sellmeier(
        b=(0.6961663, 0.4079426, 0.8974794),
        c_um2=(0.0684043**2, 0.1162414**2, 9.896161**2),
        valid_um=(0.21, 3.71),
        source="Malitson, J. Opt. Soc. Am. 55, 1205 (1965)",
    ),
    "n-bk7": Sellmeier(
        b=(1.03961212, 0.231792344, 1.01046945),
        c_um2=(0.00600069867, 0.0200179144, 103.560653),
        valid_um=(0.3, 2.5),
        source="Schott optical glass data sheet, N-BK7",
    ),
}


def check_material(material: str | None) -> str | None:
    """``material`` if it is ``None`` (dispersion neglected) or has dispersion data; else ``ValueError``."""
    if material is not None and material not in MATERIALS:
        raise ValueError(f"material {material!r} has no dispersion data; use one of {', '.join(sorted(MATERIALS))}, "
                         "or None to neglect dispersion")
    return material


def refractive_index(material: str, wavelength_m: float) -> float:
    """Refractive index of a named material (:data:`MATERIALS`) at ``wavelength_m``."""
    if material is None:
        raise ValueError("refractive_index needs a material name; None means dispersion is neglected")
    return MATERIALS[check_material(material)].index(wavelength_m)


def phase_scale(material: str | None, wavelength_m: float, design_wavelength_m: float) -> float:
    """Phase an etched step shows light of ``wavelength_m``, over its design phase at
    ``design_wavelength_m``: ``(n(l) - 1) l0 / ((n(l0) - 1) l)``, or ``l0 / l`` without a material."""
    require_positive("wavelength_m", wavelength_m, "m")
    require_positive("design_wavelength_m", design_wavelength_m, "m")
    ratio = design_wavelength_m / wavelength_m
    if check_material(material) is None:
        return ratio
    n, n0 = refractive_index(material, wavelength_m), refractive_index(material, design_wavelength_m)
    return ratio * (n - 1) / (n0 - 1)


def synthetic_wavelength_m(first_m: float, second_m: float) -> float:
    """``Lambda = l1 l2 / |l1 - l2|``: the period over which two wavelengths' phases repeat together."""
    require_positive("first wavelength", first_m, "m")
    require_positive("second wavelength", second_m, "m")
    if first_m == second_m:
        raise ValueError(f"the two wavelengths are equal ({first_m} m): they see the same phase and no fringe "
                         "order; choose a second wavelength that differs from the first")
    return first_m * second_m / abs(first_m - second_m)


__all__ = ["MATERIALS", "Sellmeier", "check_material", "phase_scale", "refractive_index", "synthetic_wavelength_m"]
