"""The evaluation metrics on made-up episodes whose answers are known."""

from __future__ import annotations

import numpy as np
import pytest

from agents.evaluation import METRIC_KEYS, Episode, metrics


def _episode(residual: list[float], saturated: int = 0, stroke: int = 0) -> Episode:
    r = np.asarray(residual, dtype=np.float64)
    t = r.size
    flags = np.zeros(t, dtype=bool)
    sat, lim = flags.copy(), flags.copy()
    sat[:saturated], lim[:stroke] = True, True
    return Episode(r, r, np.zeros(t), np.full(t, np.nan), np.cos(np.pi * r) ** 2, np.abs(r) > 0.5, sat, lim,
                   np.full(t, 1e-6), np.full(t, 1e-6), float(r[0]), False, 1e-3, 600e-9)


def test_a_loop_settled_one_fringe_off_is_locked_on_that_fringe() -> None:
    m = metrics([_episode([0.9, 0.96, 1.01, 0.99, 1.02])])
    assert tuple(m) == METRIC_KEYS
    assert m["locked_fraction"] == pytest.approx(4 / 5)  # 0.9 is 0.1 from fringe 1
    assert m["acquisition_s"] == pytest.approx(2e-3)  # the second frame, 0.96, is within 0.05
    assert m["steady_rms_waves"] == pytest.approx(np.sqrt(np.mean(np.square([-0.04, 0.01, -0.01, 0.02]))))
    assert m["phase_rms_waves"] == pytest.approx(np.sqrt(np.mean(np.square([-0.1, -0.04, 0.01, -0.01, 0.02]))))
    assert m["residual_rms_waves"] == pytest.approx(np.sqrt(np.mean(np.square([0.9, 0.96, 1.01, 0.99, 1.02]))))
    assert m["fringe_jumps"] == 0 and m["loss_of_lock_events"] == 1
    assert m["order_zero_fraction"] == 0.0  # it ends on fringe 1


def test_fringe_jumps_limits_and_an_episode_that_never_locks() -> None:
    jumpy = _episode([0.0, 0.01, 0.02, 0.3, 0.98, 1.0, 0.02], saturated=2, stroke=3)
    never = _episode([0.2, 0.3, 0.25])
    m = metrics([jumpy, never])
    assert m["fringe_jumps"] == 2  # locked on 0, then 1, then 0 again
    assert m["saturated_frames"] == 2 and m["stroke_limited_frames"] == 3
    assert m["acquisition_s"] == pytest.approx((1e-3 + 3e-3) / 2)  # never locked: its full duration
    assert m["order_zero_fraction"] == 1.0  # both end nearest fringe 0, the second unlocked
    assert metrics([never])["steady_rms_waves"] is None


def test_a_slew_across_fringes_is_no_acquisition_and_no_jump() -> None:
    # 0.1 waves per frame from 2.5 waves: each fringe passed in one locked frame, then held on 0
    slew = _episode([*np.arange(2.5, 0.0, -0.1), 0.01, -0.01, 0.0, 0.02])
    m = metrics([slew])
    first = int(np.flatnonzero(np.isclose(slew.residual_waves, 0.01))[0])
    assert m["acquisition_s"] == pytest.approx((first + 1) * 1e-3)
    assert m["fringe_jumps"] == 0 and m["order_zero_fraction"] == 1.0
    assert m["steady_rms_waves"] == pytest.approx(np.sqrt(np.mean(np.square(slew.residual_waves[first:]))))
