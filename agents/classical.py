"""Model-free baselines on the paper's bin-centre readout: bang-bang and the integrator (PI); and the
integrator on a two-wavelength sensor's unwrapped piston (``unwrap``).

Both read the residual as the centre of the brightest region's subrange (0.1-wave bins), as the
paper's sensor is meant to be used; the integrator can also run on the calibrated
least-squares phase (``readout="fit"``) to show what the continuous readout alone buys.

Sign convention: the residual is ``disturbance - mirror``, so a positive residual asks for a
positive increment of the mirror.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from odnn.checks import require_in_range, require_non_negative, require_positive

from .base import Controller
from .calibration import InSituCalibration
from .readout import FringeTracker, PhaseReadout, TwoWavelengthReadout, bin_estimate_waves


class BangBang(Controller):
    """Step the mirror by a fixed amount toward zero unless the brightest region is a centre bin.

    Args:
        env: The environment.
        step_waves: The fixed correction per frame, waves (default 0.02: a fifth of a bin, so
            that the two frames in flight cannot carry the residual across the dead band).
        dead_band_waves: No correction while the bin-centre estimate is within this of zero
            (default 0.05: the two bins next to zero, ``P_4`` and ``P_5``).
    """

    name = "bang-bang"

    def __init__(self, env: gym.Env, step_waves: float = 0.02, dead_band_waves: float = 0.05,
                 calibration: InSituCalibration | None = None) -> None:
        require_positive("step_waves", step_waves, "waves")
        require_non_negative("dead_band_waves", dead_band_waves, "waves")
        self.step_waves = float(step_waves)
        self.dead_band_waves = float(dead_band_waves)
        super().__init__(env, calibration)

    def _act(self, readings: np.ndarray) -> float:
        est = bin_estimate_waves(readings, self.plant)
        self.estimate_waves = est
        if abs(est) <= self.dead_band_waves + 1e-12:
            return 0.0
        return float(np.sign(est)) * self.step_waves / self.plant.max_step_waves

    def __repr__(self) -> str:
        return f"BangBang(step_waves={self.step_waves}, dead_band_waves={self.dead_band_waves})"


class Integrator(Controller):
    """The adaptive-optics integrator with an optional proportional term, on the bin centre.

    The mirror command follows ``c += ki e_t + kp (e_t - e_{t-1})`` (a PI controller on the
    position, in the increment form the actuator takes), ``e`` the residual estimate.

    Args:
        env: The environment.
        ki: Integral gain per frame (default 0.2, the best of 0.1 to 0.5 on the presets with the
            bin-centre readout; with two frames of delay the loop rings above about 0.4).
        kp: Proportional gain (default 0: the classic pure integrator).
        readout: ``"bins"`` (the paper's bin centre) or ``"fit"`` (calibrated least squares).
    """

    name = "integrator"

    def __init__(self, env: gym.Env, ki: float = 0.2, kp: float = 0.0, readout: str = "bins",
                 calibration: InSituCalibration | None = None) -> None:
        if readout not in ("bins", "fit"):
            raise ValueError(f"readout = {readout!r} is not supported: allowed 'bins' or 'fit'")
        require_in_range("ki", ki, 0.0, 2.0, "", "the loop is unstable above 2", low_open=True)
        self.ki, self.kp, self.readout = float(ki), float(kp), readout
        super().__init__(env, calibration)

    def _setup(self) -> None:
        self._fit = PhaseReadout(self.plant) if self.readout == "fit" else None

    def reset(self) -> None:
        super().reset()
        self._previous = 0.0

    def _estimate(self, readings: np.ndarray) -> float:
        if self._fit is not None:
            return float(self._fit.phase_waves(readings))
        return bin_estimate_waves(readings, self.plant)

    def _start(self, readings: np.ndarray) -> float:
        self._previous = self._estimate(readings)
        return self._act_on(self._previous)

    def _act(self, readings: np.ndarray) -> float:
        return self._act_on(self._estimate(readings))

    def _act_on(self, est: float) -> float:
        self.estimate_waves = est
        increment = self.ki * est + self.kp * (est - self._previous)
        self._previous = est
        return increment / self.plant.max_step_waves

    def __repr__(self) -> str:
        return f"Integrator(ki={self.ki}, kp={self.kp}, readout={self.readout!r})"


class UnwrappingIntegrator(Integrator):
    """The integrator on the piston of a two-wavelength sensor, over many waves.

    The residual estimate is the :class:`~agents.readout.FringeTracker`'s: the first frame's unwrapped
    two-wavelength reading, then the design band's fine phase followed through the mirror's motion,
    its fringe order corrected by the coarse readings' vote. The loop therefore closes on fringe 0
    from several waves out, where a one-band controller locks on the nearest fringe. Needs an
    environment with a two-wavelength sensor (``sensor="dual"``).

    Args:
        env: The environment.
        ki: Integral gain per frame.
        kp: Proportional gain.
        vote_frames: Frames of the longest vote window on the fringe order.
        calibration: Both bands' response measured on the telescope (:func:`agents.calibrate`), or None
            (the design's).
    """

    name = "unwrap"
    reads_all_bands = True

    def __init__(self, env: gym.Env, ki: float = 0.2, kp: float = 0.0, vote_frames: int = 32,
                 calibration: InSituCalibration | None = None) -> None:
        self.vote_frames = vote_frames
        super().__init__(env, ki, kp, "fit", calibration)

    def _setup(self) -> None:
        self._fit = None
        self.tracker = FringeTracker(TwoWavelengthReadout(self.plant), self.vote_frames)

    def _start(self, readings: np.ndarray) -> float:
        self._previous = self.tracker.start(readings)
        return self._act_on(self._previous)

    def _act(self, readings: np.ndarray) -> float:
        step = self.actuator.mirror_waves - self.actuator.previous_mirror_waves
        return self._act_on(self.tracker.update(readings, step))

    def __repr__(self) -> str:
        return f"UnwrappingIntegrator(ki={self.ki}, kp={self.kp}, vote_frames={self.vote_frames})"
