"""Identification of the disturbance from telemetry, and the honest filters built on it: lines and
drift recovered from the loop's own measurements, a changed disturbance followed, bad telemetry
refused."""

from __future__ import annotations

import os

import gymnasium as gym
import numpy as np
import pytest

import agents
import phasing_env
from agents.identification import MIN_FRAMES, identify, pseudo_open_loop
from agents.kalman import IDENTIFY_AFTER
from phasing_env.disturbances import PAPER_WAVELENGTH_M, DisturbanceConfig

SENSOR = os.environ.get("PISTON_TEST_SENSOR") or None
FS = 1000.0


def _line(frequency_hz: float, amplitude_waves: float = 0.03) -> DisturbanceConfig:
    return DisturbanceConfig(vibration_amplitudes_m=(amplitude_waves * PAPER_WAVELENGTH_M,),
                             vibration_frequencies_hz=(frequency_hz,))


def _closed_loop_telemetry(scenario: DisturbanceConfig | str, frames: int, seed: int) -> np.ndarray:
    """What the honest EKF records over ``frames`` frames of one episode at 1e5 photons."""
    env = gym.make(phasing_env.ENV_ID, scenario=scenario, sensor=SENSOR, photon_flux=1e5)
    controller = agents.make("ekf", env, identify_after=10**6)  # record only
    obs, _ = env.reset(seed=seed)
    for _ in range(frames):
        obs = env.step(controller.predict(obs)[0])[0]
    return controller.telemetry_waves


def test_a_31_hz_line_from_200_frames_of_closed_loop_telemetry() -> None:
    """Within 1 Hz and 20 % of its amplitude, from the loop's own measurements (1e5 photons)."""
    for seed in (0, 1):
        ident = identify(_closed_loop_telemetry(_line(31.0), 201, seed)[-200:], FS)
        assert ident.lines, ident
        line = ident.lines[0]
        assert line.frequency_hz == pytest.approx(31.0, abs=1.0)
        assert line.amplitude_waves == pytest.approx(0.03, rel=0.2)
        assert line.frequency_error_hz < 1.0


def test_the_drift_rate_from_closed_loop_telemetry() -> None:
    """The drift preset's walk (0.005 waves per frame) within 30 %, no line where there is none."""
    for seed in (0, 1):
        ident = identify(_closed_loop_telemetry("drift", 1000, seed), FS)
        assert ident.walk_step_waves == pytest.approx(0.005, rel=0.3)
        assert not ident.lines


def test_walk_and_noise_are_told_apart_and_noise_holds_no_line() -> None:
    rng = np.random.default_rng(3)
    walk, noise = 0.004, 0.003
    x = np.cumsum(rng.normal(0, walk, 2000)) + rng.normal(0, noise, 2000)
    ident = identify(x, FS)
    assert ident.walk_step_waves == pytest.approx(walk, rel=0.15)
    assert ident.noise_waves == pytest.approx(noise, rel=0.15)
    assert identify(rng.normal(0, noise, 1000), FS).lines == ()  # no false line in white noise
    assert np.array_equal(pseudo_open_loop([0.1, -0.2], [0.3, 0.5]), [0.4, 0.3])


def test_two_lines_and_their_phase_at_the_last_frame() -> None:
    rng = np.random.default_rng(4)
    t = np.arange(300)
    x = 0.05 * np.sin(2 * np.pi * 17 * t / FS + 0.3) + 0.02 * np.sin(2 * np.pi * 53 * t / FS - 1.0)
    ident = identify(x + rng.normal(0, 0.002, t.size), FS)
    (a, b) = ident.lines
    assert (a.frequency_hz, b.frequency_hz) == (pytest.approx(17.0, abs=0.1), pytest.approx(53.0, abs=0.1))
    assert (a.amplitude_waves, b.amplitude_waves) == (pytest.approx(0.05, rel=0.03), pytest.approx(0.02, rel=0.05))
    expected = 2 * np.pi * 17 * t[-1] / FS + 0.3
    assert np.cos(a.phase_rad - expected) == pytest.approx(1.0, abs=1e-3)
    model = ident.model()  # the prior continues the telemetry: the lines' values at its last frame
    assert model.C @ model.x0 == pytest.approx(x[-1], abs=0.01)


def test_honest_ekf_follows_a_disturbance_the_configuration_does_not_name() -> None:
    """Built on an environment configured as static and run on a 31 Hz line through reset options, the
    honest filter identifies the line and, in this, its first episode, is more than twice as good as the
    integrator (the target for a line no preset names) and within 3x of an oracle built for that line
    (measured from frame 200 on: 2.5x with the shipped robust sensor, 1.6x with the one before it; the
    presets' 8 episodes: 1.17x), while the static
    oracle refuses the episode; when the line then jumps to 45 Hz, it is found again within the
    new episode."""
    env = gym.make(phasing_env.ENV_ID, scenario="static", sensor=SENSOR)
    honest, wrong = agents.make("ekf", env), agents.make("ekf-oracle", env)
    with pytest.raises(ValueError, match="ekf-oracle's model is the environment's configured scenario"):
        agents.rollout(wrong, env, seed=2, options={"scenario": _line(31.0)})
    line_env = gym.make(phasing_env.ENV_ID, scenario=_line(31.0), sensor=SENSOR)
    oracle = agents.make("ekf-oracle", line_env)
    late = slice(2 * IDENTIFY_AFTER, None)
    e = agents.rollout(honest, env, seed=2, options={"scenario": _line(31.0)})
    r_honest = float(np.sqrt(np.mean(e.residual_waves[late] ** 2)))
    e = agents.rollout(oracle, line_env, seed=2)
    r_oracle = float(np.sqrt(np.mean(e.residual_waves[late] ** 2)))
    e = agents.rollout(agents.make("integrator", line_env), line_env, seed=2)
    r_integrator = float(np.sqrt(np.mean(e.residual_waves[late] ** 2)))
    assert honest.identified.lines[0].frequency_hz == pytest.approx(31.0, abs=0.2)
    assert r_honest < 0.5 * r_integrator and r_honest < 3 * r_oracle, (r_honest, r_integrator, r_oracle)
    e = agents.rollout(honest, env, seed=3, options={"scenario": _line(45.0)})
    assert honest.identified.lines[0].frequency_hz == pytest.approx(45.0, abs=0.2)
    assert float(np.sqrt(np.mean(e.residual_waves[late] ** 2))) < 1.5 * r_honest


@pytest.mark.parametrize(("telemetry", "message"), [
    (np.zeros(MIN_FRAMES - 1), f"at least {MIN_FRAMES} frames"),
    (np.r_[np.zeros(100), np.nan], "1 NaN or inf"),
    (np.zeros((100, 2)), "one sample per frame"),
])
def test_bad_telemetry_is_refused(telemetry: np.ndarray, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        identify(telemetry, FS)


def test_bad_identification_settings_are_refused() -> None:
    env = gym.make(phasing_env.ENV_ID, scenario="static", sensor=SENSOR)
    with pytest.raises(ValueError, match="identify on at least"):
        agents.make("ekf", env, identify_after=10)
    with pytest.raises(ValueError, match="disturbance = 'oracle' is not supported"):
        agents.make("ekf", env, disturbance="oracle")
    with pytest.raises(ValueError, match="frame_rate_hz"):
        identify(np.zeros(100), 0.0)


def test_the_running_median_is_the_median_of_each_mirrored_window() -> None:
    from agents.identification import _local_median

    p = np.random.default_rng(1).exponential(size=701)
    half = 20
    padded = np.pad(p, half, mode="reflect")  # the ends mirrored without repeating the edge
    direct = np.median(np.lib.stride_tricks.sliding_window_view(padded, 2 * half + 1), axis=1)
    assert np.array_equal(_local_median(p, half), direct)


def test_the_line_cost_in_closed_form_is_the_least_squares_residual() -> None:
    from agents.identification import _design, _line_cost

    rng = np.random.default_rng(4)
    t = np.arange(600, dtype=np.float64)
    x = 0.05 * np.sin(0.11 * t + 0.3) + np.cumsum(rng.normal(0.0, 2e-3, t.size)) + rng.normal(0.0, 0.01, t.size)
    cost = _line_cost(x, t)
    # from below the lowest frequency searched (1.5 bins of 600 frames: 0.0157 rad per frame) to Nyquist
    for omega in (2e-3, 0.0157, 0.1, 0.11, 0.7, 2.0, np.pi - 1e-6):
        a = _design(t, omega)
        direct = float(np.sum((x - a @ np.linalg.lstsq(a, x, rcond=None)[0]) ** 2))
        assert cost(omega) == pytest.approx(direct, rel=1e-9, abs=1e-14), omega


def test_the_walk_fit_jacobian_is_the_finite_difference_one() -> None:
    from agents.identification import _increment_autocovariance

    for p in (np.array([0.3, 2e-5, 1e-4]), np.array([0.9, 1e-6, 3e-6]), np.array([0.0, 1e-5, 0.0])):
        _, jac = _increment_autocovariance(p, 8)
        h = np.array([1e-6, 1e-11, 1e-11])
        for i in range(3):
            step = np.eye(3)[i] * h[i]
            up, down = _increment_autocovariance(p + step, 8)[0], _increment_autocovariance(p - step, 8)[0]
            numeric = (up - down) / (2 * h[i])
            np.testing.assert_allclose(jac[:, i], numeric, rtol=1e-6, atol=1e-12, err_msg=f"parameter {i} at {p}")
