"""One evaluation loop for every controller (and any stable-baselines3 model), and the metrics.

Episodes are seeded ``seed, seed + 1, ...``: the disturbance does not depend on the actions, so
every controller evaluated with the same seed meets the same disturbances and noise draws
(common random numbers make differences between controllers meaningful with few episodes).

Metrics, over all frames of all episodes (the residual ``r`` after each step, in waves of the
environment's wavelength). A frame is *locked* when the residual is within ``lambda / 20`` of a
fringe, ``|r - k| < 0.05`` with ``k`` the nearest integer (the fringe order): a loop settled one
fringe off is locked on fringe ``k``, which a single-wavelength sensor cannot tell from fringe 0.
An episode *acquires* at the first of ``SETTLE_FRAMES`` (3) consecutive frames locked on one fringe
(a loop slewing across fringes at 0.1 waves per frame passes each in a single locked frame).

* ``residual_rms_waves`` / ``residual_rms_nm``: root mean square of the true residual, never
  wrapped (a loop that slips by a wave keeps a residual near one wave and is not hidden);
* ``steady_rms_waves``: RMS of ``r - k`` over the frames from each episode's acquisition on (the
  loop's performance once acquired; None when no episode acquired);
* ``phase_rms_waves``: RMS of ``r - k`` over all frames (the residual to the nearest fringe);
* ``strehl_mean``: mean of the two-aperture Strehl proxy ``cos^2(pi r / lambda)`` (the reward);
* ``acquisition_s``: mean over episodes of the time of acquisition; an episode that never acquires
  counts as its full duration;
* ``locked_fraction``: fraction of locked frames;
* ``fringe_jumps``: changes of the fringe order between consecutive locked frames from each
  episode's acquisition on, summed over episodes;
* ``order_zero_fraction``: fraction of episodes whose last frame is nearest fringe 0 (a loop that
  ends a wave off ends on the wrong fringe, whatever its phase);
* ``loss_of_lock_events``: number of times ``|r|`` went above ``lambda / 2`` (rising edges of the
  environment's ``loss_of_lock`` flag, the first frame included), summed over episodes;
* ``saturated_frames`` / ``stroke_limited_frames``: frames in which a photodiode reached the ADC's
  full scale / the command was clipped at the stroke limit (the environment's ``info``), summed;
* ``compute_us_per_step``: mean wall time of ``predict`` per step, microseconds.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from odnn.checks import require_int

from .base import PolicyPredictor

#: A frame counts as locked when the residual is within ``LOCK_THRESHOLD_WAVES`` (lambda / 20) of a fringe.
LOCK_THRESHOLD_WAVES = 0.05
#: Consecutive frames locked on one fringe that make an acquisition.
SETTLE_FRAMES = 3
#: The metric keys of :func:`evaluate`, in the order the report tables them.
METRIC_KEYS = ("residual_rms_waves", "residual_rms_nm", "steady_rms_waves", "phase_rms_waves", "strehl_mean",
               "acquisition_s", "locked_fraction", "fringe_jumps", "order_zero_fraction", "loss_of_lock_events",
               "saturated_frames",
               "stroke_limited_frames", "compute_us_per_step")


@dataclass(frozen=True)
class Episode:
    """One rollout; arrays ``(T,)`` over the steps (the first observation's frame excluded).

    Attributes:
        residual_waves: True residual at the end of each frame.
        disturbance_waves: Disturbance (the true piston to cancel).
        command_waves: Commanded mirror position.
        estimate_waves: The controller's residual estimate behind each action (NaN if it has none).
        reward: Reward (Strehl proxy).
        loss_of_lock: Whether ``|residual| > lambda / 2``.
        saturated: Whether a photodiode reached the ADC's full scale.
        stroke_limited: Whether the command was clipped at the stroke limit.
        compute_s: Wall time of each ``predict``.
        env_step_s: Wall time of each ``env.step`` it drove.
        initial_residual_waves: Residual of the first observation's frame.
        initial_loss_of_lock: Whether it had lost lock already.
        frame_period_s: Duration of a frame.
        wavelength_m: Wavelength.
    """

    residual_waves: np.ndarray
    disturbance_waves: np.ndarray
    command_waves: np.ndarray
    estimate_waves: np.ndarray
    reward: np.ndarray
    loss_of_lock: np.ndarray
    saturated: np.ndarray
    stroke_limited: np.ndarray
    compute_s: np.ndarray
    env_step_s: np.ndarray
    initial_residual_waves: float
    initial_loss_of_lock: bool
    frame_period_s: float
    wavelength_m: float

    @property
    def time_s(self) -> np.ndarray:
        """Simulated time at the end of each frame."""
        return self.frame_period_s * np.arange(1, self.residual_waves.size + 1)


def _reset_controller(controller: PolicyPredictor) -> None:
    reset = getattr(controller, "reset", None)
    if callable(reset):
        reset()


def rollout(controller: PolicyPredictor, env: gym.Env, seed: int | None = None, options: dict | None = None) -> Episode:
    """Run one episode of ``controller`` (anything with SB3's ``predict``) on ``env``."""
    u = env.unwrapped
    wavelength = float(u.wavelength_m)
    obs, info = env.reset(seed=seed, options=options)
    _reset_controller(controller)
    initial = float(info["residual_waves"])
    initial_lost = bool(info["loss_of_lock"])
    rows: dict[str, list[float]] = {k: [] for k in ("residual", "disturbance", "command", "estimate", "reward",
                                                     "lost", "saturated", "stroke", "compute", "env_step")}
    state = None
    start = np.ones((1,), dtype=bool)
    clock = time.perf_counter
    while True:
        t0 = clock()
        action, state = controller.predict(obs, state=state, episode_start=start, deterministic=True)
        rows["compute"].append(clock() - t0)
        rows["estimate"].append(float(getattr(controller, "estimate_waves", math.nan)))
        start = np.zeros((1,), dtype=bool)
        t1 = clock()
        obs, reward, terminated, truncated, info = env.step(np.asarray(action, dtype=np.float32).reshape(1))
        rows["env_step"].append(clock() - t1)
        rows["residual"].append(info["residual_waves"])
        rows["disturbance"].append(info["disturbance_m"] / wavelength)
        rows["command"].append(info["command_m"] / wavelength)
        rows["reward"].append(reward)
        rows["lost"].append(info["loss_of_lock"])
        rows["saturated"].append(info["saturated"])
        rows["stroke"].append(info["stroke_limited"])
        if terminated or truncated:
            break
    flags = ("lost", "saturated", "stroke")
    arr = {k: np.asarray(v, dtype=bool if k in flags else np.float64) for k, v in rows.items()}
    return Episode(arr["residual"], arr["disturbance"], arr["command"], arr["estimate"], arr["reward"], arr["lost"],
                   arr["saturated"], arr["stroke"], arr["compute"], arr["env_step"], initial, initial_lost,
                   float(u.frame_period_s), wavelength)


def rollouts(controller: PolicyPredictor, env: gym.Env, episodes: int, seed: int = 0, options: dict | None = None
             ) -> list[Episode]:
    """``episodes`` rollouts seeded ``seed, seed + 1, ...``."""
    require_int("episodes", episodes, 1)
    return [rollout(controller, env, seed + i, options) for i in range(int(episodes))]


def _rms(x: np.ndarray) -> float | None:
    return float(np.sqrt(np.mean(x**2))) if x.size else None


def acquisition_frame(residual_waves: np.ndarray) -> int | None:
    """Index of the frame an episode acquires at (the first of :data:`SETTLE_FRAMES` consecutive frames
    locked on one fringe), or None."""
    order = np.rint(residual_waves)
    locked = np.abs(residual_waves - order) < LOCK_THRESHOLD_WAVES
    starts = residual_waves.size - SETTLE_FRAMES + 1  # frames a run can start at
    if starts <= 0:
        return None
    run = locked[:starts].copy()
    for j in range(1, SETTLE_FRAMES):  # frame j of the run: locked, on the run's first fringe
        run &= locked[j:starts + j] & (order[j:starts + j] == order[:starts])
    hits = np.flatnonzero(run)
    return int(hits[0]) if hits.size else None


def metrics(episodes: list[Episode]) -> dict[str, float | int | None]:
    """The metrics of the module docstring over ``episodes``."""
    if not episodes:
        raise ValueError("metrics need at least one episode")
    residual = np.concatenate([e.residual_waves for e in episodes])
    phase = residual - np.rint(residual)  # to the nearest fringe
    lock_times, steady, jumps, events, order_zero = [], [], 0, 0, 0
    for e in episodes:
        order = np.rint(e.residual_waves)
        locked = np.abs(e.residual_waves - order) < LOCK_THRESHOLD_WAVES
        first = acquisition_frame(e.residual_waves)
        lock_times.append(e.time_s[first] if first is not None else e.time_s[-1])
        if first is not None:
            steady.append(e.residual_waves[first:] - order[first:])
            hits = first + np.flatnonzero(locked[first:])
            jumps += int(np.count_nonzero(np.diff(order[hits]) != 0))
        order_zero += int(order[-1] == 0)
        lost = np.concatenate([[e.initial_loss_of_lock], e.loss_of_lock])
        events += int(lost[0]) + int(np.count_nonzero(lost[1:] & ~lost[:-1]))
    rms = _rms(residual)
    return {
        "residual_rms_waves": rms,
        "residual_rms_nm": rms * episodes[0].wavelength_m * 1e9,
        "steady_rms_waves": _rms(np.concatenate(steady)) if steady else None,
        "phase_rms_waves": _rms(phase),
        "strehl_mean": float(np.concatenate([e.reward for e in episodes]).mean()),
        "acquisition_s": float(np.mean(lock_times)),
        "locked_fraction": float((np.abs(phase) < LOCK_THRESHOLD_WAVES).mean()),
        "fringe_jumps": jumps,
        "order_zero_fraction": order_zero / len(episodes),
        "loss_of_lock_events": events,
        "saturated_frames": int(sum(np.count_nonzero(e.saturated) for e in episodes)),
        "stroke_limited_frames": int(sum(np.count_nonzero(e.stroke_limited) for e in episodes)),
        "compute_us_per_step": float(np.concatenate([e.compute_s for e in episodes]).mean() * 1e6),
    }


def evaluate(controller: PolicyPredictor, env: gym.Env, episodes: int = 5, seed: int = 0, options: dict | None = None
             ) -> dict[str, float | int | None]:
    """Metrics of ``controller`` on ``env`` over ``episodes`` seeded episodes (see the module docstring).

    Args:
        controller: An :mod:`agents` controller or any object with SB3's ``predict`` (and
            optionally ``reset``).
        env: A ``Piston-v0`` environment (wrapped or not).
        episodes: Number of episodes.
        seed: Seed of the first episode.
        options: Reset options (``scenario``, ``photon_flux``).

    Returns:
        ``{key: value}`` for the keys :data:`METRIC_KEYS`.
    """
    return metrics(rollouts(controller, env, episodes, seed, options))
