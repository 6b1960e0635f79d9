"""The piston sensor: telescope + diffractive network + photodiode regions, and its exact
fast path from the linearity theorem.

Linearity theorem (PHYSICS.md): with sub-aperture focal fields ``U0`` and ``U1`` and the
differential piston phase ``phi = 2 pi (p1 - p0) / lambda``, the network's output is exactly
``O(phi) = O0 + exp(i phi) O1`` up to a global phase, so the energy on region ``k`` is

    E_k(phi) = a_k + b_k cos(phi) + c_k sin(phi),
    a_k = sum_k |O0|^2 + |O1|^2,  b_k = 2 sum_k Re(conj(O0) O1),  c_k = -2 sum_k Im(conj(O0) O1).

Two network passes per aberration realisation therefore give the response to every piston.

Array layout: responses are ``(batch, n_regions)`` float64, one row per aberration
realisation; pistons are ``(batch,)`` or ``(batch, T)`` phases in radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from .network import DiffractiveNetwork
from .telescope import Telescope


@dataclass(frozen=True)
class SensorResponse:
    """Calibrated response ``E_k(phi) = a_k + b_k cos(phi) + c_k sin(phi)`` of each region.

    Energies are fractions of the light entering the telescope (the focal field has unit
    energy). Rows are aberration realisations.

    Attributes:
        a: ``(batch, n_regions)`` mean energy of each region.
        b: ``(batch, n_regions)`` cosine coefficient.
        c: ``(batch, n_regions)`` sine coefficient.
    """

    a: torch.Tensor
    b: torch.Tensor
    c: torch.Tensor

    def energies(self, phi_rad: torch.Tensor) -> torch.Tensor:
        """Region energies for piston phases ``(batch,)`` -> ``(batch, K)``, or ``(batch, T)`` ->
        ``(batch, T, K)``; a batch of 1 broadcasts against any batch of phases."""
        phi = torch.as_tensor(phi_rad, dtype=self.a.dtype, device=self.a.device)
        if phi.ndim == 1:
            return self.a + self.b * torch.cos(phi)[:, None] + self.c * torch.sin(phi)[:, None]
        return (self.a[:, None] + self.b[:, None] * torch.cos(phi)[..., None]
                + self.c[:, None] * torch.sin(phi)[..., None])

    @property
    def modulation(self) -> torch.Tensor:
        """Fringe visibility ``m_k = sqrt(b^2 + c^2) / a`` of each region (<= 1)."""
        return torch.sqrt(self.b**2 + self.c**2) / self.a.clamp_min(1e-300)

    @property
    def phase_offset_rad(self) -> torch.Tensor:
        """Piston phase ``theta_k`` at which region ``k`` is brightest."""
        return torch.atan2(self.c, self.b)



class PistonSensor:
    """A two-aperture telescope feeding a diffractive network, read out by its regions.

    Args:
        network: The trained (or untrained) network; its telescope config defines the optics.
        device: Torch device for the optics (defaults to the network's device).
        dtype: Complex dtype of the fields.
    """

    def __init__(
        self,
        network: DiffractiveNetwork,
        device: torch.device | str | None = None,
        dtype: torch.dtype = torch.complex64,
    ) -> None:
        if network.telescope.n_apertures != 2:
            raise ValueError(
                f"PistonSensor reads the differential piston of two sub-apertures; the network's "
                f"telescope has {network.telescope.n_apertures}"
            )
        self.device = torch.device(device) if device is not None else network.phase.device
        self.network = network.to(self.device)
        self.telescope = Telescope(network.telescope, dtype=dtype, device=self.device)
        self.dtype = dtype

    @property
    def n_regions(self) -> int:
        """Number of photodiode regions."""
        return self.network.config.regions.n_regions

    @property
    def wavelength_m(self) -> float:
        """Wavelength in metres."""
        return self.network.telescope.wavelength_m

    def phase_rad(self, differential_piston_m: torch.Tensor) -> torch.Tensor:
        """Piston phase ``2 pi p / lambda`` (float64) of a differential piston in metres."""
        return torch.as_tensor(differential_piston_m, dtype=torch.float64) * (2 * math.pi / self.wavelength_m)

    def subaperture_outputs(self, aberrations_m: torch.Tensor | None = None) -> torch.Tensor:
        """Output fields ``(batch, 2, N, N)`` of each sub-aperture alone (two network passes each)."""
        return self.network(self.telescope.subaperture_fields(aberrations_m))

    def response_from_outputs(self, outputs: torch.Tensor) -> SensorResponse:
        """Calibrated :class:`SensorResponse` from sub-aperture outputs ``(batch, 2, N, N)``."""
        masks = self.network.region_masks.to(torch.float64)
        o0 = outputs[:, 0].to(torch.complex128)
        o1 = outputs[:, 1].to(torch.complex128)
        cross = o0.conj() * o1
        a = torch.einsum("byx,kyx->bk", o0.abs() ** 2 + o1.abs() ** 2, masks)
        b = 2 * torch.einsum("byx,kyx->bk", cross.real, masks)
        c = -2 * torch.einsum("byx,kyx->bk", cross.imag, masks)
        return SensorResponse(a, b, c)

    @torch.no_grad()
    def calibrate(self, aberrations_m: torch.Tensor | None = None) -> SensorResponse:
        """Exact response to every piston for each aberration realisation (or none)."""
        return self.response_from_outputs(self.subaperture_outputs(aberrations_m))

    def output_field(self, differential_piston_m: torch.Tensor, aberrations_m: torch.Tensor | None = None
                     ) -> torch.Tensor:
        """Brute force: propagate the combined focal field, ``(batch, N, N)`` output field."""
        p = torch.as_tensor(differential_piston_m, dtype=torch.float64).reshape(-1)
        pistons = torch.stack([torch.zeros_like(p), p], dim=1)
        return self.network(self.telescope.focal_field(pistons, aberrations_m))

    def region_energies(self, differential_piston_m: torch.Tensor, aberrations_m: torch.Tensor | None = None
                        ) -> torch.Tensor:
        """Brute force region energies ``(batch, n_regions)`` (one network pass per sample)."""
        return self.network.region_energies(self.output_field(differential_piston_m, aberrations_m))
