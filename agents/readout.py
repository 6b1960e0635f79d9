"""Reading piston from one frame of the ten photodiodes: the paper's bin centre, and the calibrated
least-squares phase; over many waves, from a two-wavelength sensor's two bands.

Two estimates of the residual phase, both from one observation:

* bin centre (the paper's readout): the brightest region ``k`` names the subrange ``P_k`` and the
  estimate is its centre, ``-0.5 + (k + 0.5) / K`` waves (``odnn.data.bin_center_waves``);
* calibrated fit: with the calibration ``E_k(phi) = a_k + b_k cos(phi) + c_k sin(phi)`` the readings
  are linear in ``(s, u, v) = s (1, cos phi, sin phi)``, so weighted least squares gives
  ``(s, u, v) = M (e - dark)`` with one fixed ``(3, K)`` matrix ``M`` and ``phi = atan2(v, u)``.
  The matrix is :func:`odnn.readout.readout_matrix`, the one least-squares readout of the project
  (:func:`odnn.readout.fit_phase` applies it per sample in torch), computed once for the
  calibration; controllers call it every frame, so it is numpy.

A two-wavelength sensor (``sensor="dual"``) reads each band's phase so (:class:`TwoWavelengthReadout`) and
unwraps the piston over the synthetic wavelength; :class:`FringeTracker` follows it frame after frame.

Array layout: readings ``(K,)`` or ``(B, K)`` in observation units (``(..., 2 K)`` for both bands);
phases in radians.
"""

from __future__ import annotations

import math

import numpy as np

from odnn.checks import require_in_range, require_int
from odnn.data import bin_center_waves
from odnn.dispersion import synthetic_wavelength_m
from odnn.readout import readout_matrix, unwrap_two_wavelength

from .plant import PlantModel


def bin_index(readings: np.ndarray, gains: np.ndarray | None = None, dark: float = 0.0) -> np.ndarray | int:
    """Index of the brightest region (the paper's subrange label) of readings ``(..., K)``: the largest
    ``g_k (e_k - dark)`` with the photodiode gains ``g`` (``PlantSpec.region_gains``; None: equal gains)."""
    if gains is None:
        return np.argmax(readings, axis=-1)
    return np.argmax((np.asarray(readings, dtype=np.float64) - dark) * gains, axis=-1)


def bin_estimate_waves(readings: np.ndarray, plant: PlantModel) -> float:
    """The paper's estimate of one frame: the centre of the subrange of its brightest region, read
    through the plant's photodiode gains above its dark signal (:func:`bin_index`), in waves."""
    return float(bin_center_waves(bin_index(readings, plant.region_gains, plant.dark_signal), plant.n_regions))


class PhaseReadout:
    """The calibrated least-squares readout of one frame.

    The weights are the inverse variances of the readings at their mean level ``a_k + dark``
    (the environment's noise model), fixed so that ``M`` is computed once.

    Args:
        plant: The plant (calibration, dark signal, noise model).
        weighted: Inverse-variance weights (False: unweighted least squares).
    """

    def __init__(self, plant: PlantModel, weighted: bool = True) -> None:
        cal = plant.calibration
        self._dark = plant.dark_signal
        if weighted:
            self.weights = 1.0 / np.maximum(plant.observation_variance(cal.a + plant.dark_signal), 1e-300)
        else:
            self.weights = np.ones(plant.n_regions)
        self.matrix = readout_matrix(cal, self.weights)  # (3, K), odnn's readout
        self._plant = plant

    def solve(self, readings: np.ndarray) -> np.ndarray:
        """``(s, u, v)`` ``(..., 3)`` of readings ``(..., K)``."""
        return (np.asarray(readings, dtype=np.float64) - self._dark) @ self.matrix.T

    def phase_rad(self, readings: np.ndarray) -> np.ndarray | float:
        """Residual phase in (-pi, pi] of readings ``(..., K)``."""
        suv = self.solve(readings)
        return np.arctan2(suv[..., 2], suv[..., 1])

    def phase_waves(self, readings: np.ndarray) -> np.ndarray | float:
        """Residual in waves, in (-0.5, 0.5]."""
        return self.phase_rad(readings) / (2 * math.pi)

    def phase_variance_waves2(self, phi_rad: float, scale: float = 1.0) -> float:
        """Variance (waves^2) of the phase estimate at ``phi_rad``: the inverse Fisher information
        ``1 / sum_k E_k'(phi)^2 / var_k`` of Gaussian readings with the environment's noise."""
        cal = self._plant.calibration
        slope = scale * (-cal.b * math.sin(phi_rad) + cal.c * math.cos(phi_rad))
        var = self._plant.observation_variance(self._plant.expected_readings(phi_rad, scale=scale))
        info = float(np.sum(slope * slope / np.maximum(var, 1e-300)))
        return 1.0 / max(info, 1e-300) / (2 * math.pi) ** 2


class TwoWavelengthReadout:
    """The piston over many waves from one frame of a two-wavelength sensor's photodiodes.

    Each band's phase comes from its own :class:`PhaseReadout` (its calibration, in its own piston phase
    ``2 pi r / lambda_b``); their difference reads the piston modulo the synthetic wavelength
    ``Lambda = l1 l2 / |l1 - l2|`` and picks the design band's fringe order
    (:func:`odnn.readout.unwrap_two_wavelength`): unambiguous over ``|r| < Lambda / 2`` (+-7 waves at
    600 and 560 nm), right while the phase difference errs by less than ``l1 / (2 Lambda)`` waves.

    Args:
        plant: The plant of a two-wavelength sensor (``plant.bands`` holds two bands).
        weighted: Inverse-variance weights in each band's fit.
    """

    def __init__(self, plant: PlantModel, weighted: bool = True) -> None:
        if len(plant.bands) != 2:
            raise ValueError(f"a two-wavelength readout needs a sensor that reads two bands; this plant reads "
                             f"{max(len(plant.bands), 1)}: make the environment with sensor='dual'")
        k = plant.n_regions
        self.fits = tuple(PhaseReadout(plant.band(b), weighted) for b in range(2))
        self._parts = tuple(slice(b.first_reading, b.first_reading + k) for b in plant.bands)
        self.wavelengths_m = (plant.bands[0].wavelength_m, plant.bands[1].wavelength_m)
        #: The synthetic wavelength over the design band's, ``Lambda / l1``: a coarse reading's error in
        #: waves of the design band per cycle of error in the phase difference.
        self.synthetic_waves = synthetic_wavelength_m(*self.wavelengths_m) / self.wavelengths_m[0]

    def phases_rad(self, readings: np.ndarray) -> tuple[np.ndarray | float, np.ndarray | float]:
        """Each band's wrapped phase of readings ``(..., 2 K)``."""
        readings = np.asarray(readings, dtype=np.float64)
        return tuple(fit.phase_rad(readings[..., part]) for fit, part in zip(self.fits, self._parts, strict=True))

    def piston_waves(self, readings: np.ndarray) -> tuple[np.ndarray | float, np.ndarray | float, np.ndarray | float]:
        """``(piston, order, coarse)`` of readings ``(..., 2 K)``, in waves of the design band: the
        unwrapped piston, its fringe order and the coarse (synthetic-wavelength) reading."""
        first, second = self.wavelengths_m
        piston_m, order, coarse_m = unwrap_two_wavelength(*self.phases_rad(readings), first, second)
        return piston_m / first, order, coarse_m / first

    def coarse_std_waves(self, phi_rad: float) -> float:
        """Standard deviation of the coarse reading (waves of the design band) at the design band's phase
        ``phi_rad``, from each band's inverse Fisher information: ``(Lambda / l1) sqrt(v1 + v2)``."""
        scale = self.wavelengths_m[0] / self.wavelengths_m[1]
        variance = (self.fits[0].phase_variance_waves2(phi_rad)
                    + self.fits[1].phase_variance_waves2(phi_rad * scale))
        return self.synthetic_waves * math.sqrt(variance)


class FringeTracker:
    """The piston of a two-wavelength sensor followed over many waves, frame after frame.

    One frame's coarse reading picks the wrong fringe order now and then (noise, and the aberrations
    that bias the two bands' phases apart); trusting every frame would throw the loop a wave off at
    each. The tracker follows the fine phase instead: it predicts the residual from its last estimate
    and the mirror's motion (the controller's actuator replica) and adds the wrapped difference to the
    design band's measured phase (temporal unwrapping, exact while the residual moves by less than
    half a wave per frame beyond the prediction). The coarse readings only vote: their mean offset from
    the tracked piston over a window of frames moves the estimate by whole waves once it exceeds
    ``vote_threshold_waves``, as LBTI's PHASECam catches fringe jumps by comparing two bands. The
    windows start short, so that a wrong first order is caught before the loop settles on it (4, 4,
    8, 16 frames, ..., doubling up to ``vote_frames``), then repeat at ``vote_frames``.

    Args:
        readout: The one-frame readout.
        vote_frames: Frames of the longest vote window (the coarse noise falls as its square root).
        vote_threshold_waves: Mean offset (waves) beyond which the order moves (> 0.5: a margin
            against a bias of the coarse reading just under half a wave).

    Attributes:
        piston_waves: The tracked residual (waves of the design band, unwrapped).
        corrections: Whole waves corrected by votes since the start.
    """

    #: Frames of the first vote window.
    FIRST_VOTE_FRAMES = 4

    def __init__(self, readout: TwoWavelengthReadout, vote_frames: int = 32, vote_threshold_waves: float = 0.6) -> None:
        self.readout = readout
        self.vote_frames = require_int("vote_frames", vote_frames, 1)
        self.vote_threshold_waves = require_in_range("vote_threshold_waves", vote_threshold_waves, 0.5, 1.0, "waves",
                                                     low_open=True)
        self._restart(math.nan)

    def _restart(self, piston_waves: float) -> None:
        self.piston_waves = piston_waves
        self._offsets: list[float] = []
        self._window = min(self.FIRST_VOTE_FRAMES, self.vote_frames)
        self._voted = 0  # frames voted on so far
        self.corrections = 0

    def start(self, readings: np.ndarray) -> float:
        """The first frame: the one-frame unwrapped reading (the votes start afresh)."""
        piston, _, _ = self.readout.piston_waves(readings)
        self._restart(float(piston))
        return self.piston_waves

    def update(self, readings: np.ndarray, mirror_step_waves: float) -> float:
        """The next frame, the mirror having moved by ``mirror_step_waves`` since the last (the residual
        moves the other way); returns the tracked residual."""
        phi_first, phi_second = self.readout.phases_rad(readings)
        predicted = self.piston_waves - mirror_step_waves
        tracked = predicted + _wrap_waves(phi_first / (2 * math.pi) - predicted)
        first, second = self.readout.wavelengths_m
        _, _, coarse_m = unwrap_two_wavelength(phi_first, phi_second, first, second)
        self.piston_waves = tracked + self.vote(float(coarse_m / first), tracked)
        return self.piston_waves

    def vote(self, coarse_waves: float, tracked_waves: float) -> int:
        """Count one frame's coarse reading against the piston tracked for it (by :meth:`update`, or by
        a filter that follows the fine phase itself); returns the whole waves to move the tracked
        piston by: 0 until a window closes whose mean offset is beyond the threshold."""
        self._offsets.append(coarse_waves - tracked_waves)
        if len(self._offsets) < self._window:
            return 0
        mean = sum(self._offsets) / len(self._offsets)
        self._voted += len(self._offsets)
        self._offsets.clear()
        self._window = min(max(self._voted, self._window), self.vote_frames)  # 4, 4, 8, 16, ... frames
        if abs(mean) <= self.vote_threshold_waves:
            return 0
        jump = round(mean)
        self.corrections += abs(jump)
        return jump


def _wrap_waves(x: float) -> float:
    """``x`` wrapped into [-0.5, 0.5)."""
    return (x + 0.5) % 1.0 - 0.5
