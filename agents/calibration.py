"""In-situ calibration: measure the sensor's response on the telescope, as fringe trackers do.

GRAVITY and AMBER measure their pixel-to-visibility matrix by scanning the delay line; here
:func:`calibrate` scans the piston actuator with the loop open and fits, for every photodiode,
the response ``E_k(phi) = a_k + b_k cos(phi) + c_k sin(phi)`` that the linearity theorem
(``docs/PHYSICS.md``) guarantees for any fixed sensor, misaligned or not, with its telescope's
aberrations. A controller built with ``agents.make(name, env, calibration=...)`` then reads the
measured response instead of the design's.

What the scan uses is what a user has: the readings, the controller's own commands (the mirror
positions follow from them through :class:`~agents.plant.ActuatorReplica`, the actuator's data
sheet), and the science image for the zero of the piston. The photodiodes alone fix ``(b, c)``
only up to a common rotation (the unknown piston at the start of the scan shifts every fringe
alike); the reward (the Strehl proxy ``cos^2(pi r / lambda)``, what a science camera measures)
peaks at zero piston, so its fringe over the scan sets that rotation, as a bench sets its zero
on the science image.

The fit: the residual during the scan is ``r = d - m`` for the unknown static piston ``d`` and
the mirror position ``m``; every frame's reading is linear in ``(const_k, B_k, C_k)`` with the
frame-averaged ``cos`` and ``sin`` of ``-2 pi m / lambda`` as regressors
(:func:`phasing_env.exposure.fringe_average`, the motion within the frame included), weighted
by the photon-noise variance of each reading; then ``b + i c = (B + i C) exp(i 2 pi d / lambda)``.
The constant term holds the dark signal too; the calibration keeps ``a = const - dark_signal``
(the data sheet's), so the controllers' expected readings equal the fitted ones.

Two wavelengths: a two-wavelength sensor's second band is fitted from the same scan, its regressors at its
own phase (the mirror's phase times ``lambda_1 / lambda_2``) and its rotation the static piston's phase
times that factor. The reward's fringe fixes the piston only modulo a wave of the design band, so the scan
must start within half a wave of zero (the ``static`` preset's +-0.4 waves do): n waves further out would
turn the second band's response by ``2 pi n (lambda_1 / lambda_2 - 1)``.

Scope: the model is the fringe at the design wavelength; light detuned from it (``sensor_errors``
with a ``wavelength_offset_m``) makes the fringe ``lambda_design / lambda`` faster, which the fit
does not model (0.04 rad over a two-wave scan at 2 nm). The response belongs to one realisation of
the telescope's aberrations and the sensor's errors. An environment drawing a new realisation at
every episode (``aberration_pool_size`` > 1) gives the scan's realisation only; a bench with fixed
aberrations is ``aberration_pool_size=1``.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from odnn.checks import out_of_range, require_in_range, require_int
from odnn.sensor import SensorResponse
from phasing_env.disturbances import DisturbanceConfig
from phasing_env.exposure import fringe_average

from .plant import ActuatorReplica, PlantModel

#: Default scan: two waves over 500 frames (0.004 waves per frame, a contrast loss of 3e-5).
SCAN_WAVES = 2.0
SCAN_FRAMES = 500


def design_digest(calibration: SensorResponse) -> str:
    """A short fingerprint of a sensor design's nominal calibration (which sensor a measured
    calibration belongs to)."""
    parts = [np.asarray(getattr(calibration, k), dtype=np.float64).round(9).tobytes() for k in ("a", "b", "c")]
    return hashlib.sha256(b"".join(parts)).hexdigest()[:16]


@dataclass(frozen=True)
class InSituCalibration:
    """A response measured on the telescope by :func:`calibrate`.

    Attributes:
        response: The fitted ``a, b, c`` (numpy ``(K,)``), in the units of ``PlantSpec.calibration``.
        standard_error: Their standard errors from the fit (a :class:`~odnn.sensor.SensorResponse`
            of ``(K,)`` arrays).
        piston_zero_waves: The static piston found at the start of the scan (from the reward's fringe).
        frames: Frames of the scan.
        scan_waves: Its span.
        design: :func:`design_digest` of the sensor design it was measured on.
        second_band: For a two-wavelength sensor, the second band's fitted response (in its own piston
            phase, its light share included, as ``PlantSpec.bands[1].calibration``), else None.
        second_band_error: Its standard errors.
    """

    response: SensorResponse
    standard_error: SensorResponse
    piston_zero_waves: float
    frames: int
    scan_waves: float
    design: str
    second_band: SensorResponse | None = None
    second_band_error: SensorResponse | None = None

    @property
    def n_regions(self) -> int:
        """Number of photodiodes K."""
        return int(np.asarray(self.response.a).shape[0])

    def check_for(self, plant: PlantModel) -> None:
        """Raise ``ValueError`` unless this calibration was measured on ``plant``'s sensor design."""
        if self.n_regions != plant.n_regions:
            raise out_of_range("calibration", f"{self.n_regions} photodiodes", f"{plant.n_regions} photodiodes "
                               "(this environment's sensor)", "calibrate on this environment with agents.calibrate")
        if (self.second_band is not None) != (len(plant.bands) == 2):
            measured = "two bands" if self.second_band is not None else "one band"
            raise out_of_range("calibration", f"one measured on {measured}",
                               f"one of this environment's {len(plant.bands)} band(s)",
                               "calibrate on this environment with agents.calibrate")
        if self.design != design_digest(plant.calibration):
            raise out_of_range("calibration", f"one measured on sensor design {self.design}",
                               f"one measured on this environment's sensor ({design_digest(plant.calibration)})",
                               "calibrate on this environment with agents.calibrate")


def calibrate(env: gym.Env, scan_waves: float = SCAN_WAVES, frames: int = SCAN_FRAMES, seed: int | None = None,
              scenario: str | DisturbanceConfig = "static") -> InSituCalibration:
    """Scan the actuator with the loop open and fit the response of every photodiode.

    Runs one episode of ``env`` (reset with ``seed`` and the disturbance ``scenario``: the quiet
    telescope, or an internal source, that calibration wants) whose actions move the mirror at
    a constant rate over ``scan_waves``.

    Args:
        env: A ``Piston-v0`` environment (wrapped or not); its episode is consumed.
        scan_waves: Span of the scan, waves (at least one fringe; at most 20).
        frames: Frames of the scan (at least 50).
        seed: Seed of the episode's reset.
        scenario: Disturbance during the scan (a reset option: a preset name or a configuration,
            e.g. the static one with the bench's image motion).

    Returns:
        The measured calibration, for ``agents.make(name, env, calibration=...)``.
    """
    plant = PlantModel.from_env(env)
    span = require_in_range("scan_waves", scan_waves, 1.0, 20.0, "waves", "scan at least one fringe")
    n = require_int("frames", frames, 50, 10**7, "scan for at least 50 frames")
    rate = span / n  # waves per frame
    if rate > plant.max_step_waves:
        raise out_of_range("scan_waves / frames", rate, f"<= {plant.max_step_waves:g} waves per frame (the actuator's "
                           "full step)", f"scan over at least {math.ceil(span / plant.max_step_waves)} frames")
    if span * plant.wavelength_m > plant.actuator.stroke_limit_m:
        raise out_of_range("scan_waves", span, f"within the actuator's stroke ({plant.actuator.stroke_limit_m:g} m)",
                           "scan fewer waves")
    replica = ActuatorReplica(plant)
    action = rate / plant.max_step_waves
    obs, _ = env.reset(seed=seed, options={"scenario": scenario})
    k = plant.n_regions
    readings, rewards, ends = [], [], []
    for _ in range(n):
        before = replica.mirror_waves
        replica.step(action)
        obs, reward, _, _, _ = env.step(np.array([action], dtype=np.float32))
        readings.append(np.asarray(obs[:plant.n_readings], dtype=np.float64))
        rewards.append(float(reward))
        ends.append((before, replica.mirror_waves))
    y = np.array(readings)  # (n, B K)
    m0, m1 = np.array(ends).T
    # The zero of the piston: reward = (1 + cos(2 pi (d - m1))) / 2 at the end of each frame.
    xr = np.stack([np.ones(n), np.cos(-2 * math.pi * m1), np.sin(-2 * math.pi * m1)], axis=1)
    _, p, q = np.linalg.lstsq(xr, np.array(rewards), rcond=None)[0]
    phi_d = math.atan2(-q, p)  # cos(phi_d + t) = cos(phi_d) cos(t) - sin(phi_d) sin(t)
    fits = [_fit_band(y[:, band.first_reading:band.first_reading + k], m0, m1, band.phase_scale, phi_d, plant)
            for band in plant.bands]
    response, standard_error = fits[0]
    zero = ((phi_d / (2 * math.pi)) + 0.5) % 1.0 - 0.5
    second, second_error = fits[1] if len(fits) > 1 else (None, None)
    return InSituCalibration(response, standard_error, float(zero), n, span, design_digest(plant.calibration),
                             second, second_error)


def _fit_band(y: np.ndarray, m0: np.ndarray, m1: np.ndarray, phase_scale: float, phi_d: float,
              plant: PlantModel) -> tuple[SensorResponse, SensorResponse]:
    """One band's response and its standard errors from the scan's readings ``(n, K)``: the band sees the
    mirror's phase times ``phase_scale``, and the static piston's phase ``phi_d`` (the design band's) so."""
    n, k = y.shape
    # Regressors: frame averages of cos, sin of the phase the mirror alone would give (d = 0).
    fr, fi = fringe_average(-math.pi * phase_scale * m0, -math.pi * phase_scale * m1)
    x = np.stack([np.ones(n), fr, fi], axis=1)
    # Weighted least squares per photodiode (weights from a first, unweighted fit's prediction).
    coef = np.linalg.lstsq(x, y, rcond=None)[0]  # (3, K)
    variance = plant.observation_variance(np.maximum(x @ coef, 0.0))  # (n, K)
    fitted, errors = np.empty((3, k)), np.empty((3, k))
    for j in range(k):
        w = 1.0 / np.maximum(variance[:, j], 1e-30)
        normal = x.T @ (x * w[:, None])
        fitted[:, j] = np.linalg.solve(normal, x.T @ (w * y[:, j]))
        errors[:, j] = np.sqrt(np.diag(np.linalg.inv(normal)))
    const, big_b, big_c = fitted
    rotated = (big_b + 1j * big_c) * np.exp(1j * phase_scale * phi_d)
    # The rotation mixes the errors of B and C; a rotation keeps their root-sum-square.
    mixed = np.hypot(errors[1], errors[2]) / math.sqrt(2.0)
    response = SensorResponse(const - plant.dark_signal, rotated.real, rotated.imag)
    return response, SensorResponse(errors[0], mixed, mixed)
