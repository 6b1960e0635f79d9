"""Continuous piston readout from the ten region energies, and its photon-noise limit.

Any linear optical network reads piston like a phase-shifting interferometer: the energy on
region ``k`` is exactly ``E_k(phi) = a_k + b_k cos(phi) + c_k sin(phi)`` (see
:mod:`odnn.sensor`). Given measured energies ``e_k`` (any units: photons, volts), the model
``e_k ≈ s a_k + u b_k + v c_k`` is linear in ``(s, u, v) = s (1, cos phi, sin phi)``, so a
weighted least-squares solve gives ``phi = atan2(v, u)`` in closed form, with the flux scale
``s`` fitted too. Without noise the estimate is exact.

The brightest-region decision (the paper's readout) has one set of knobs of its own: the gains of the
photodiode channels. :func:`fit_region_gains` sets them so that each subrange edge falls where the
regions' weighted energies cross (:attr:`odnn.regions.RegionLayout.gains`).

Array layout: energies ``(B, K)``; a response with a batch of 1 is shared by all rows.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from scipy.optimize import minimize

from .checks import require_int
from .data import wrap_waves
from .dispersion import synthetic_wavelength_m
from .sensor import SensorResponse

#: Pistons per wave of the grid on which :func:`fit_region_gains` fits and scores the gains.
GAIN_GRID = 2000
#: Temperatures of the annealed smooth surrogate of the argmax accuracy (logits ``T (log E_k + log g_k)``).
GAIN_TEMPERATURES = (30.0, 100.0, 300.0, 1000.0)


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


def lock_bias_waves(realisations: SensorResponse, calibration: SensorResponse) -> torch.Tensor:
    """The zero-point error ``(R,)`` (waves) of each realisation: the continuous readout with
    ``calibration`` of its noise-free energies at zero piston, weighted by the inverse shot-noise
    variances of the calibration's mean levels (as the environment's readout, photon-limited).

    A loop that holds this readout at zero holds the true piston at minus this error: it is the
    floor of a closed loop's residual on a bench aberrated as the realisation and calibrated as
    ``calibration`` (in :func:`odnn.evaluation.evaluate`, the device's unaberrated response: the
    design's on the design's bench), until the bench is calibrated in place (tested against the
    environment's integrator on the fitted phase: ``tests/agents/test_loop_floor.py``; training
    weighs it with :func:`odnn.training.zero_point_loss`). A filter whose own model reads the same
    energies differently has its own zero: the EKF, which ties the fringe amplitude to the flux and
    weighs the readings at their current level, holds an aberrated bench a few mwaves away from this
    one (docs/PHYSICS.md, "Whose zero").
    """
    at_zero = realisations.a + realisations.b  # E(0) = a + b
    weights = 1.0 / calibration.a.clamp_min(1e-12).to(torch.float64)
    phi = fit_phase(at_zero, calibration, weights.expand_as(at_zero))
    return wrap_waves(phi / (2 * math.pi))


def poisson_weights(counts: torch.Tensor) -> torch.Tensor:
    """Inverse-variance weights ``1 / max(counts, 1)`` for Poisson counts."""
    return 1.0 / counts.to(torch.float64).clamp_min(1.0)


def fisher_information(response: SensorResponse, phi_rad: torch.Tensor, photons: float) -> torch.Tensor:
    """Fisher information on ``phi`` (1/rad^2) of Poisson counts with mean ``photons * E_k(phi)``.

    ``I(phi) = N sum_k E_k'(phi)^2 / E_k(phi)``, ``E_k' = -b_k sin(phi) + c_k cos(phi)``.
    Shapes: response batch 1, ``phi_rad`` ``(T,)`` -> ``(T,)``; response batch G, ``phi_rad`` ``(G, T)``
    -> ``(G, T)`` (each row's phases on its own response; differentiable, on the response's device).
    """
    phi = torch.as_tensor(phi_rad, dtype=response.a.dtype, device=response.a.device)
    e = response.energies(phi)
    # E_k' is itself a response (a, b, c) = (0, c, -b): its energies broadcast as the response's do
    de = SensorResponse(torch.zeros_like(response.a), response.c, -response.b).energies(phi)
    return photons * (de**2 / e.clamp_min(1e-300)).sum(-1)


def cramer_rao_rms_waves(response: SensorResponse, photons: float, n_phi: int = 720) -> float:
    """RMS over a uniform piston of the Cramer-Rao bound, in waves, for ``photons`` entering."""
    phi = torch.linspace(-math.pi, math.pi, n_phi + 1, dtype=torch.float64)[:-1]
    variance = 1.0 / fisher_information(response, phi, photons)
    return math.sqrt(variance.mean().item()) / (2 * math.pi)


def _gain_grid(response: SensorResponse, bias_waves: float | np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Energies ``(R, n, K)`` on a uniform grid of ``n`` pistons per wave for each row of a response (torch
    on any device, or numpy) and their labels ``(R, n)``: the subrange of the piston plus the row's bias."""
    r = response.numpy()
    a, b, c = (np.atleast_2d(x) for x in (r.a, r.b, r.c))
    bias = np.broadcast_to(np.asarray(bias_waves, dtype=np.float64), (a.shape[0],))
    k = a.shape[-1]
    waves = (np.arange(n) + 0.5) / n - 0.5
    phi = 2 * np.pi * waves
    energies = a[:, None] + b[:, None] * np.cos(phi)[None, :, None] + c[:, None] * np.sin(phi)[None, :, None]
    shifted = np.remainder(waves[None, :] + bias[:, None] + 0.5, 1.0)
    labels = np.clip(np.floor(shifted * k).astype(np.int64), 0, k - 1)
    return np.maximum(energies, 1e-300), labels


def gain_accuracy(response: SensorResponse, gains: np.ndarray | tuple[float, ...] | None = None,
                  bias_waves: float | np.ndarray = 0.0, n: int = GAIN_GRID) -> float:
    """Argmax accuracy of ``argmax_k g_k E_k`` over a uniform grid of ``n`` pistons per wave, averaged over
    the response's rows (each read against the piston plus its ``bias_waves``); ``None``: equal gains."""
    energies, labels = _gain_grid(response, bias_waves, n)
    g = np.ones(energies.shape[-1]) if gains is None else np.asarray(gains, dtype=np.float64)
    return float(((energies * g).argmax(-1) == labels).mean())


def fit_region_gains(response: SensorResponse, bias_waves: float | np.ndarray = 0.0,
                     n: int = GAIN_GRID) -> tuple[float, ...]:
    """Photodiode gains that maximise the brightest-region accuracy of a noise-free response.

    The accuracy of ``argmax_k g_k E_k(phi)`` over a uniform piston grid is a step function of the
    gains; its surrogate, the cross-entropy of the logits ``T (log E_k + log g_k)``, is minimised for
    rising temperatures ``T`` (:data:`GAIN_TEMPERATURES`), each from the last, and the best gains on the
    grid are kept (equal gains when nothing beats them). On the built sensor the response is what a
    piston scan measures (``agents.calibrate`` in the environment); fitted on the design's response
    they are the sensor's own (``piston fit-gains``).

    Args:
        response: ``(K,)`` or ``(R, K)`` rows (bench states or aberration realisations, equally weighted).
        bias_waves: Zero point of each row (scalar or ``(R,)``): the labels are those of the piston plus
            it (a re-zeroed bench).
        n: Grid pistons per wave.

    Returns:
        ``K`` gains with geometric mean 1.
    """
    n = require_int("n", n, minimum=10)
    energies, labels = _gain_grid(response, bias_waves, n)
    log_e = np.log(energies).reshape(-1, energies.shape[-1])
    labels = labels.reshape(-1)
    k = log_e.shape[-1]
    onehot = np.eye(k)[labels]

    def surrogate(log_g: np.ndarray, temperature: float) -> tuple[float, np.ndarray]:
        z = temperature * (log_e + log_g)
        z -= z.max(-1, keepdims=True)
        p = np.exp(z)
        total = p.sum(-1, keepdims=True)
        loss = float(np.mean(np.log(total[:, 0]) - z[np.arange(z.shape[0]), labels]))
        return loss, temperature * (p / total - onehot).mean(0)

    def accuracy(log_g: np.ndarray) -> float:
        return float(((log_e + log_g).argmax(-1) == labels).mean())

    best, best_accuracy = np.zeros(k), accuracy(np.zeros(k))
    log_g = np.zeros(k)
    for temperature in GAIN_TEMPERATURES:
        log_g = minimize(surrogate, log_g, args=(temperature,), jac=True, method="L-BFGS-B").x
        log_g = log_g - log_g.mean()
        if accuracy(log_g) > best_accuracy:
            best, best_accuracy = log_g, accuracy(log_g)
    return tuple(float(g) for g in np.exp(best))


def edge_crossings_waves(response: SensorResponse, gains: np.ndarray | tuple[float, ...] | None = None
                         ) -> np.ndarray:
    """Where each subrange edge of the brightest-region decision falls: ``(R, K)`` piston (waves, in
    [-0.5, 0.5)) at which the weighted energies of regions ``k`` and ``k + 1`` cross, region ``k``
    giving way to ``k + 1`` (edge ``k``; the design puts it at ``-0.5 + (k + 1) / K``), for each row
    of a noise-free response (``(K,)`` counts as one row); ``None``: equal gains.

    ``g_k E_k - g_{k+1} E_{k+1} = da + R cos(phi - theta)`` falls through zero at exactly one phase,
    ``phi = theta + arccos(-da / R)``; where the two regions never cross (``|da| > R``, one always the
    brighter) the entry is NaN. This is the crossing that the training's edge term
    (:func:`odnn.training.edge_offset_loss`) pulls onto the design edge; with a third region brighter
    there it is not a decision edge, which on a working sensor it always is.
    """
    r = response.numpy()
    a, b, c = (np.atleast_2d(x) for x in (r.a, r.b, r.c))
    k = a.shape[-1]
    g = np.ones(k) if gains is None else np.asarray(gains, dtype=np.float64)
    if g.shape != (k,) or not np.all(np.isfinite(g) & (g > 0)):
        raise ValueError(f"gains must be {k} positive finite numbers (one per region), got {g!r}")
    nxt = (np.arange(k) + 1) % k
    da, db, dc = (g * x - g[nxt] * x[:, nxt] for x in (a, b, c))
    radius = np.hypot(db, dc)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = -da / radius
    phi = np.arctan2(dc, db) + np.arccos(np.where(np.abs(ratio) <= 1, ratio, np.nan))
    return wrap_waves(phi / (2 * np.pi))


def unwrap_two_wavelength(phi_first: torch.Tensor | np.ndarray, phi_second: torch.Tensor | np.ndarray,
                          first_m: float, second_m: float
                          ) -> tuple[torch.Tensor | np.ndarray, torch.Tensor | np.ndarray, torch.Tensor | np.ndarray]:
    """Piston from the wrapped phases of two bands (two-wavelength interferometry).

    The phases ``phi_i = 2 pi p / lambda_i`` (mod 2 pi) differ by ``2 pi p / Lambda`` with the signed
    synthetic wavelength ``Lambda = l1 l2 / (l2 - l1)``: their wrapped difference gives a coarse piston,
    unambiguous over ``|p| < |Lambda| / 2``; it picks the fringe order ``n`` of the first band, whose fine
    phase gives the piston ``l1 (phi_1 / 2 pi + n)``. The order is right while the error of the phase
    difference stays below half a wave over ``|Lambda| / l1`` (``l1 / (2 |Lambda|)`` waves: 0.036 for 600
    and 560 nm).

    Args:
        phi_first: Phases (radians, any shape) of the first band (``first_m``).
        phi_second: Phases of the second band, the same shape.
        first_m: Wavelength of the first band, metres.
        second_m: Wavelength of the second band, metres (different from the first).

    Returns:
        ``(piston_m, order, coarse_m)``: the unwrapped piston, the first band's fringe order (integers,
        ``p`` in ``l1 (order + [-0.5, 0.5))``) and the coarse piston, in the input's array type.
    """
    signed = synthetic_wavelength_m(first_m, second_m) * (1.0 if second_m > first_m else -1.0)
    xp = torch if isinstance(phi_first, torch.Tensor) else np
    difference = xp.remainder(phi_first - phi_second + math.pi, 2 * math.pi) - math.pi
    coarse = signed * difference / (2 * math.pi)
    fine = first_m * (xp.remainder(phi_first + math.pi, 2 * math.pi) - math.pi) / (2 * math.pi)
    order = xp.round((coarse - fine) / first_m)
    return fine + order * first_m, order, coarse
