"""Reading piston from one frame of the ten photodiodes: the paper's bin centre, and the calibrated
least-squares phase.

Two estimates of the residual phase, both from one observation:

* bin centre (the paper's readout): the brightest region ``k`` names the subrange ``P_k`` and the
  estimate is its centre, ``-0.5 + (k + 0.5) / K`` waves (``odnn.data.bin_center_waves``);
* calibrated fit: with the calibration ``E_k(phi) = a_k + b_k cos(phi) + c_k sin(phi)`` the readings
  are linear in ``(s, u, v) = s (1, cos phi, sin phi)``, so weighted least squares gives
  ``(s, u, v) = M (e - dark)`` with one fixed ``(3, K)`` matrix ``M`` and ``phi = atan2(v, u)``.
  The matrix is :func:`odnn.readout.readout_matrix`, the one least-squares readout of the project
  (:func:`odnn.readout.fit_phase` applies it per sample in torch), computed once for the
  calibration; controllers call it every frame, so it is numpy.

Array layout: readings ``(K,)`` or ``(B, K)`` in observation units; phases in radians.
"""

from __future__ import annotations

import math

import numpy as np

from odnn.data import bin_center_waves
from odnn.readout import readout_matrix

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
        _, u, v = np.moveaxis(self.solve(readings), -1, 0)
        return np.arctan2(v, u)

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
