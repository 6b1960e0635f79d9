"""Continuous piston readout from the ten region energies, and its photon-noise limit.

Any linear optical network reads piston like a phase-shifting interferometer: the energy on
region ``k`` is exactly ``E_k(phi) = a_k + b_k cos(phi) + c_k sin(phi)`` (see
:mod:`odnn.sensor`). Given measured energies ``e_k`` (any units: photons, volts), the model
``e_k ≈ s a_k + u b_k + v c_k`` is linear in ``(s, u, v) = s (1, cos phi, sin phi)``, so a
weighted least-squares solve gives ``phi = atan2(v, u)`` in closed form, with the flux scale
``s`` fitted too. Without noise the estimate is exact.

Array layout: energies ``(B, K)``; a response with a batch of 1 is shared by all rows.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from .sensor import SensorResponse


def readout_matrix(response: SensorResponse, weights: torch.Tensor | np.ndarray | None = None
                   ) -> torch.Tensor | np.ndarray:
    """The weighted least-squares readout ``(s, u, v) = M e`` of energies ``e`` under the model
    ``e_k = s a_k + u b_k + v c_k``: ``M = (B^T W B)^-1 B^T W`` with ``B = [a b c]`` and ``W`` the
    diagonal of the inverse variances, in the response's array type (torch or numpy).

    Args:
        response: ``(K,)`` or ``(1 | B, K)`` rows.
        weights: ``(K,)`` or ``(B, K)`` inverse variances (None: unweighted).

    Returns:
        ``(3, K)`` or ``(B, 3, K)``; the phase is ``atan2(v, u)``.
    """
    xp = torch if isinstance(response.a, torch.Tensor) else np
    basis = xp.stack([response.a, response.b, response.c], -1)  # (..., K, 3)
    w = xp.ones_like(response.a) if weights is None else weights
    basis_t = basis.swapaxes(-1, -2) if xp is np else basis.transpose(-1, -2)
    gram = basis_t @ (w[..., None] * basis)  # (..., 3, 3) normal equations, well conditioned for a sensor
    return xp.linalg.solve(gram, basis_t * w[..., None, :])


def fit_phase(
    energies: torch.Tensor,
    response: SensorResponse,
    weights: torch.Tensor | None = None,
) -> torch.Tensor:
    """Least-squares piston phase (radians, in (-pi, pi]) from region energies
    (:func:`readout_matrix`, one per sample when the weights are per sample).

    Args:
        energies: ``(B, K)`` measured energies or counts.
        response: The sensor's response with batch 1 (shared) or B.
        weights: ``(B, K)`` inverse variances; ``None`` for unweighted. For Poisson counts use
            ``1 / max(counts, 1)``.

    Returns:
        ``(B,)`` float64 phases.
    """
    e = energies.to(torch.float64)
    r = SensorResponse(*(x.to(device=e.device, dtype=torch.float64) for x in (response.a, response.b, response.c)))
    w = None if weights is None else weights.to(device=e.device, dtype=torch.float64)
    sol = (readout_matrix(r, w) @ e[..., None])[..., 0]  # (B, 3)
    return torch.atan2(sol[:, 2], sol[:, 1])


def poisson_weights(counts: torch.Tensor) -> torch.Tensor:
    """Inverse-variance weights ``1 / max(counts, 1)`` for Poisson counts."""
    return 1.0 / counts.to(torch.float64).clamp_min(1.0)


def fisher_information(response: SensorResponse, phi_rad: torch.Tensor, photons: float) -> torch.Tensor:
    """Fisher information on ``phi`` (1/rad^2) of Poisson counts with mean ``photons * E_k(phi)``.

    ``I(phi) = N sum_k E_k'(phi)^2 / E_k(phi)``, ``E_k' = -b_k sin(phi) + c_k cos(phi)``.
    Shapes: response batch 1, ``phi_rad`` ``(T,)`` -> ``(T,)``.
    """
    phi = torch.as_tensor(phi_rad, dtype=torch.float64)
    e = response.energies(phi)
    de = -response.b * torch.sin(phi)[:, None] + response.c * torch.cos(phi)[:, None]
    return photons * (de**2 / e.clamp_min(1e-300)).sum(-1)


def cramer_rao_rms_waves(response: SensorResponse, photons: float, n_phi: int = 720) -> float:
    """RMS over a uniform piston of the Cramer-Rao bound, in waves, for ``photons`` entering."""
    phi = torch.linspace(-math.pi, math.pi, n_phi + 1, dtype=torch.float64)[:-1]
    variance = 1.0 / fisher_information(response, phi, photons)
    return math.sqrt(variance.mean().item()) / (2 * math.pi)
