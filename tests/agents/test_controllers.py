"""Every controller locks a static offset and tracks a slow drift, within stated tolerances.

Tolerances (waves, residual after the first 50 frames, two seeded episodes each) follow from
what each readout can do: the bin-centre controllers cannot resolve better than the 0.1-wave bins
(bang-bang stops anywhere in the two centre bins, so |r| < 0.1 + noise); the calibrated filters
reach the photon-noise limit (about 2e-3 waves per frame at the default flux); the policy sits
between. A controller that does nothing leaves the open-loop residual (0.23 waves RMS for the
static offsets, about 0.16 for the drift), far above every tolerance.
"""

from __future__ import annotations

import os

import gymnasium as gym
import numpy as np
import pytest

import agents
import phasing_env
from phasing_env.disturbances import PAPER_WAVELENGTH_M, DisturbanceConfig

SENSOR = os.environ.get("PISTON_TEST_SENSOR") or None  # None: the shipped sensor (CI)
SETTLE_FRAMES = 50

STATIC = DisturbanceConfig(static_offset_range_m=0.4 * PAPER_WAVELENGTH_M)
# A slow drift: a walk of 3e-3 waves per frame (0.07 waves RMS over an episode) from +-0.3 waves.
SLOW_DRIFT = DisturbanceConfig(drift_start_range_m=0.3 * PAPER_WAVELENGTH_M,
                               drift_rate_m_per_sqrt_s=3e-3 * PAPER_WAVELENGTH_M * np.sqrt(1000.0))

# name: (static RMS tolerance, drift RMS tolerance), waves after SETTLE_FRAMES.
TOLERANCES = {
    "bang-bang": (0.075, 0.075),
    "integrator": (0.06, 0.06),
    "kalman": (0.06, 0.06),
    "ekf": (0.004, 0.008),
    "ukf": (0.004, 0.008),
    "ekf-oracle": (0.004, 0.008),
    "ukf-oracle": (0.004, 0.008),
    "ppo": (0.015, 0.015),
}


@pytest.fixture(scope="module")
def envs() -> dict[str, gym.Env]:
    return {name: gym.make(phasing_env.ENV_ID, scenario=cfg, sensor=SENSOR)
            for name, cfg in (("static", STATIC), ("drift", SLOW_DRIFT))}


def _settled_rms(controller: agents.Controller, env: gym.Env, seed: int, episodes: int = 2
                 ) -> tuple[float, float, bool]:
    eps = agents.rollouts(controller, env, episodes=episodes, seed=seed)
    r = np.concatenate([e.residual_waves[SETTLE_FRAMES:] for e in eps])
    lost = any(e.loss_of_lock.any() for e in eps)
    return float(np.sqrt(np.mean(r**2))), float(np.abs(r).max()), lost


@pytest.mark.parametrize("name", list(TOLERANCES))
def test_controller_locks_a_static_offset(name: str, envs: dict[str, gym.Env]) -> None:
    env = envs["static"]
    rms, worst, lost = _settled_rms(agents.make(name, env), env, seed=11)
    assert not lost
    assert rms < TOLERANCES[name][0], f"{name}: settled residual RMS {rms:.4f} waves"
    if name == "bang-bang":
        assert worst < 0.1 + 0.03  # inside the dead band (two centre bins) up to noise at its edge


@pytest.mark.parametrize("name", list(TOLERANCES))
def test_controller_tracks_a_slow_drift(name: str, envs: dict[str, gym.Env]) -> None:
    env = envs["drift"]
    rms, _, lost = _settled_rms(agents.make(name, env), env, seed=21)
    assert not lost
    assert rms < TOLERANCES[name][1], f"{name}: settled residual RMS {rms:.4f} waves"


def test_a_controller_that_does_nothing_fails_the_tolerances(envs: dict[str, gym.Env]) -> None:
    """The tests above can fail: zero actions leave the open-loop residual."""

    class Idle:
        def predict(self, observation, state=None, episode_start=None, deterministic=True):
            return np.zeros(1, dtype=np.float32), state

    for key, column in (("static", 0), ("drift", 1)):
        rms, _, _ = _settled_rms(Idle(), envs[key], seed=11, episodes=8)
        assert rms > 1.5 * max(t[column] for t in TOLERANCES.values())


def test_calibrated_filters_meet_their_targets_and_beat_the_bin_controllers() -> None:
    """The controllers' targets on the presets at the default flux (seeded, the episodes of a plain
    ``piston compare``). The oracle EKF (the simulator's disturbance settings) beats bang-bang and the
    integrator on every preset (by 25 %, by a few per cent on ``seeing``) and reaches a third of the
    bin floor (0.0289 / 3 waves) on vibration. On drift the target sits at the physical limit of a
    loop with one frame of latency (a 0.005-wave walk unpredictable over the 2.5 frames from
    mid-exposure to the mirror's arrival: 0.0079 waves, plus photon noise, plus the first frame before
    any correction can land), so the test allows 10 % over it. The honest EKF, which identifies its
    model from its own telemetry, stays within 1.5x of the oracle on every preset (steady state, after
    the first lock) and is at least twice as good as the integrator on vibration."""
    floor_third = 0.1 / np.sqrt(12) / 3
    for scenario in phasing_env.PRESETS:
        env = gym.make(phasing_env.ENV_ID, scenario=scenario, sensor=SENSOR)
        runs = {name: agents.evaluate(agents.make(name, env), env, episodes=8, seed=0)
                for name in ("bang-bang", "integrator", "ekf-oracle", "ekf")}
        rms = {name: r["residual_rms_waves"] for name, r in runs.items()}
        # "Beats", with a margin: on static the shared first frames of a 0.4-wave offset (the
        # actuator slews 0.1 wave per frame) dominate both, and the EKF's RMS is 0.56x here. The
        # seeing's 4 ms time scale is beyond a 1 kHz loop with a frame of latency: every controller
        # stays near the open loop's 0.082 waves, and the oracle EKF leads by a few per cent (0.94x).
        margin = 0.97 if scenario == "seeing" else 0.75
        assert rms["ekf-oracle"] < margin * min(rms["bang-bang"], rms["integrator"]), (scenario, rms)
        if scenario == "vibration":
            assert rms["ekf-oracle"] <= floor_third, (scenario, rms)
            assert rms["ekf"] <= 0.5 * rms["integrator"], (scenario, rms)
        if scenario == "drift":
            assert rms["ekf-oracle"] <= 1.1 * floor_third, (scenario, rms)
        assert runs["ekf"]["steady_rms_waves"] <= 1.5 * runs["ekf-oracle"]["steady_rms_waves"], (scenario, rms)


def test_linear_process_ukf_is_filterpys_unscented_filter() -> None:
    """The UKF's vectorised sigma-point filter against filterpy's stock ``UnscentedKalmanFilter``
    (a loop over the points) on the real measurement model, a vibration model and noisy readings."""
    from filterpy.kalman import UnscentedKalmanFilter

    from agents.kalman import LinearProcessUKF, UKFController, sigma_points

    env = gym.make("Piston-v0", scenario="vibration", sensor=SENSOR)
    model, response = (c := UKFController(env, disturbance="scenario")).model, c.response
    n, k = model.n, c.plant.n_regions

    fast = LinearProcessUKF(model.F, response.hx_points, dim_z=k, points=sigma_points(n))
    stock = UnscentedKalmanFilter(dim_x=n, dim_z=k, dt=1.0, hx=response.hx, fx=lambda x, dt: model.F @ x,
                                  points=sigma_points(n))
    rng = np.random.default_rng(7)
    truth = model.x0 + rng.normal(0.0, np.sqrt(np.diag(model.P0)))
    truth[model.previous_index] = float(model.disturbance_row @ truth)  # held during the first frame

    def read(expected: np.ndarray) -> np.ndarray:  # the environment's noise at the expected readings
        return expected + rng.normal(0.0, np.sqrt(c.plant.observation_variance(expected)))

    x, P = c._initial_state(read(response.hx(truth, 0.0, 0.0)))  # as the controller starts an episode
    for f in (fast, stock):
        f.x, f.P, f.Q = x.ravel().copy(), P.copy(), model.Q
    mirror = 0.0
    for frame in range(300):
        truth = model.F @ truth + rng.multivariate_normal(np.zeros(n), model.Q + 1e-18 * np.eye(n))
        m0, mirror = mirror, 0.9 * mirror + 0.1 * float(model.disturbance_row @ truth)
        z = read(response.hx(truth, m0, mirror))
        for f in (fast, stock):
            f.predict()
            f.R = np.diag(c.plant.observation_variance(response.hx(f.x, m0, mirror)))
            f.update(z, m0=m0, m1=mirror)
        np.testing.assert_allclose(fast.x, stock.x, rtol=1e-9, atol=1e-12, err_msg=f"frame {frame}")
        np.testing.assert_allclose(fast.P, stock.P, rtol=1e-7, atol=1e-15, err_msg=f"frame {frame}")
    np.testing.assert_allclose(response.hx_points(stock.sigmas_f, m0, mirror), stock.sigmas_h, rtol=1e-12)
    assert abs(float(model.disturbance_row @ (fast.x - truth))) < 0.05  # it tracked the vibrating piston
