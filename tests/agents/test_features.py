"""The policy's features: the autoregressive predictor fitted online to the pseudo-open-loop piston
(recursive least squares with forgetting) against sequences whose predictions are known exactly."""

from __future__ import annotations

import math
import os
from functools import cache

import gymnasium as gym
import numpy as np
import pytest

import phasing_env  # noqa: F401 (registers Piston-v0)
from agents.features import FeatureConfig, PolicyFeatures
from agents.plant import PlantModel

SENSOR = os.environ.get("PISTON_TEST_SENSOR") or None  # None: the shipped sensor (CI)


@cache
def _plant() -> PlantModel:
    env = gym.make("Piston-v0", sensor=SENSOR)
    env.reset(seed=0)
    return PlantModel.from_env(env)


def _features(order: int, n: int, frames: int = 200) -> PolicyFeatures:
    config = FeatureConfig(history_frames=4, predictor_order=order, predictor_frames=frames)
    return PolicyFeatures(_plant(), config, n)


def _run(features: PolicyFeatures, pistons: np.ndarray) -> np.ndarray:
    """Predictions ``(T, n, 2)`` after each frame of ``pistons`` ``(T, n)`` (the first sets the origin)."""
    features._origin[:] = pistons[0]
    return np.array([features._predict(p) for p in pistons])


def test_predicts_two_lines_and_a_drift_one_and_two_frames_ahead() -> None:
    """Two sinusoids and a linear drift obey an exact linear recurrence of order 5 with a constant
    (the roots exp(+-i w1), exp(+-i w2) and 1; the constant takes the drift): once the fit has seen
    a few hundred frames, both predictions are within 1 % of what holding the last piston misses
    (the remainder: the weak prior, in the directions that such smooth sequences hardly excite)."""
    t = np.arange(600.0)
    y = 0.03 * np.sin(2 * math.pi * 17e-3 * t + 0.4) + 0.01 * np.sin(2 * math.pi * 53e-3 * t) + 2e-5 * t
    got = _run(_features(5, 1, frames=10**6), y[:, None])
    one, two = got[400:-2, 0, 0] - y[401:-1], got[400:-2, 0, 1] - y[402:]
    hold_one, hold_two = y[401:-1] - y[400:-2], y[402:] - y[400:-2]
    assert np.abs(one).max() < 0.01 * np.abs(hold_one).max() and np.abs(two).max() < 0.01 * np.abs(hold_two).max()


def test_holds_the_piston_until_it_has_fitted_and_forgets_on_reset() -> None:
    f = _features(3, 2)
    y = np.stack([np.linspace(0, 0.1, 40), np.full(40, 0.2)], axis=1)
    got = _run(f, y)
    np.testing.assert_array_equal(got[:5], np.repeat(y[:5, :, None], 2, axis=2))  # 2 p = 6 frames: hold
    assert abs(got[-1, 0, 0] - (0.1 + 0.1 / 39)) < 1e-6  # a ramp (2.6e-3 waves a frame): right after the fit
    assert abs(got[-1, 1, 1] - 0.2) < 1e-9  # a constant
    f.reset(np.array([0]))
    assert f._ar_frames[0] == 0 and f._ar_frames[1] == 40 and not f._ar_theta[0].any()


def test_a_non_finite_piston_is_skipped_not_learned() -> None:
    f = _features(2, 1)
    y = 0.01 * np.sin(0.3 * np.arange(100.0))
    y_nan = y.copy()
    y_nan[50] = math.nan
    f._origin[:] = y[0]
    out = [f._predict(np.array([v])) for v in y_nan]
    assert np.isnan(out[50]).all() and np.isfinite(np.array(out[51:])).all()
    assert np.isfinite(f._ar_theta).all() and np.isfinite(f._ar_cov).all() and f._ar_frames[0] == 99


def test_a_loop_does_not_depend_on_its_batch() -> None:
    rng = np.random.default_rng(0)
    y = np.cumsum(rng.normal(0, 0.003, (300, 5)), axis=0)
    batch = _run(_features(8, 5), y)
    for i in range(5):
        alone = _run(_features(8, 1), y[:, i:i + 1])
        np.testing.assert_array_equal(alone[:, 0], batch[:, i])


def test_layout_and_bad_input() -> None:
    assert FeatureConfig(predictor_order=8).size == FeatureConfig().size + 2
    with pytest.raises(ValueError, match="predictor_order"):
        FeatureConfig(predictor_order=65)
    with pytest.raises(ValueError, match="predictor_frames"):
        FeatureConfig(predictor_order=4, predictor_frames=1)
