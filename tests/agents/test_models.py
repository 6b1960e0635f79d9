"""What the controllers know of the plant agrees with the plant: the actuator replica, the
calibrated readout, the measurement model and the disturbance models; and the SB3 surface."""

from __future__ import annotations

import math
import os

import gymnasium as gym
import numpy as np
import pytest
import torch

import agents
import phasing_env
from agents.disturbance_model import loop_model, scenario_model
from agents.kalman import EKFController
from agents.plant import ActuatorReplica, PlantModel
from agents.readout import PhaseReadout
from odnn.data import bin_center_waves
from odnn.readout import fit_phase
from odnn.sensor import SensorResponse

SENSOR = os.environ.get("PISTON_TEST_SENSOR") or None  # None: the shipped sensor (CI)


@pytest.fixture(scope="module")
def env() -> gym.Env:
    return gym.make(phasing_env.ENV_ID, scenario="mixed", sensor=SENSOR)


def test_actuator_replica_reproduces_the_environment_exactly(env: gym.Env) -> None:
    """Random actions with clipping at +-1: command and mirror agree with the env to rounding."""
    replica = ActuatorReplica(PlantModel.from_env(env))
    rng = np.random.default_rng(0)
    env.reset(seed=3)
    w = env.unwrapped.wavelength_m
    for _ in range(300):
        a = float(np.float32(np.clip(rng.normal(0, 0.8), -1, 1)))
        replica.step(a)
        _, _, _, _, info = env.step(np.array([a], dtype=np.float32))
        assert replica.command_waves == pytest.approx(info["command_m"] / w, abs=1e-12)
        assert replica.mirror_waves == pytest.approx(info["actuator_m"] / w, abs=1e-12)


def test_action_for_puts_the_mirror_on_target(env: gym.Env) -> None:
    replica = ActuatorReplica(PlantModel.from_env(env))
    for a in (0.3, -0.2, 0.5):
        replica.step(a)
    target = replica.command_waves + 0.05
    replica.step(replica.action_for(target))
    ahead = replica.mirror_ahead(env.unwrapped.latency_frames)
    dac = env.unwrapped.actuator.dac_step_m / env.unwrapped.wavelength_m
    assert ahead[-1] == pytest.approx(target, abs=dac)


def test_phase_readout_matches_odnn_fit_phase(env: gym.Env) -> None:
    plant = PlantModel.from_env(env)
    readout = PhaseReadout(plant)
    cal = plant.calibration
    rng = np.random.default_rng(1)
    phi = rng.uniform(-math.pi, math.pi, 64)
    readings = plant.expected_readings(phi[:, None]) + rng.normal(0, 1e-4, (64, plant.n_regions))
    ours = readout.phase_rad(readings)
    response = SensorResponse(*(torch.tensor(x)[None] for x in (cal.a, cal.b, cal.c)))
    weights = torch.as_tensor(np.broadcast_to(readout.weights, readings.shape).copy())
    reference = fit_phase(torch.as_tensor(readings - plant.dark_signal), response, weights).numpy()
    np.testing.assert_allclose(ours, reference, atol=1e-9)
    clean = readout.phase_rad(plant.expected_readings(phi[:, None]))
    np.testing.assert_allclose(clean, phi, atol=1e-9)  # exact without noise


def test_bin_centre_is_the_same_for_numpy_and_torch_labels() -> None:
    k = np.arange(10)
    from_numpy = bin_center_waves(k, 10)
    assert isinstance(from_numpy, np.ndarray) and from_numpy.dtype == np.float64
    np.testing.assert_array_equal(from_numpy, bin_center_waves(torch.as_tensor(k)).numpy())
    assert float(bin_center_waves(9)) == pytest.approx(0.45) and float(bin_center_waves(0)) == pytest.approx(-0.45)


def test_ekf_jacobian_matches_finite_differences(env: gym.Env) -> None:
    ekf = EKFController(env)
    x = np.zeros(ekf.model.n)
    x[0], x[ekf.model.previous_index] = 0.13, 0.11
    if ekf.model.scale_index is not None:
        x[ekf.model.scale_index] = 0.97
    ends = (0.02, 0.03)
    H = ekf.response.jacobian(x, *ends)
    eps = 1e-7
    for j in (0, ekf.model.previous_index, ekf.model.scale_index):
        dx = np.zeros_like(x)
        dx[j] = eps
        numeric = (ekf.response.hx(x + dx, *ends) - ekf.response.hx(x - dx, *ends)) / (2 * eps)
        np.testing.assert_allclose(H[:, j], numeric, rtol=1e-6, atol=1e-12)


def test_scenario_model_follows_the_environments_vibration() -> None:
    """The oscillators propagate a line exactly as the env draws it (no noise, no actions)."""
    env = gym.make(phasing_env.ENV_ID, scenario="vibration", sensor=SENSOR)
    u = env.unwrapped
    model = scenario_model(u.scenario, u.frame_rate_hz, u.wavelength_m)
    _, info = env.reset(seed=5)
    d = [info["disturbance_m"] / u.wavelength_m]
    for _ in range(40):
        d.append(env.step(np.zeros(1, dtype=np.float32))[4]["disturbance_m"] / u.wavelength_m)
    d = np.array(d)
    # Fit the oscillator states to the first 10 samples, then predict the next 30 with F.
    rows = np.array([model.C @ np.linalg.matrix_power(model.F, t) for t in range(41)])
    x0, *_ = np.linalg.lstsq(rows[:10], d[:10], rcond=None)
    np.testing.assert_allclose(rows[10:] @ x0, d[10:], atol=1e-9)


def test_loop_model_delay_state_holds_the_previous_disturbance() -> None:
    base = scenario_model(phasing_env.PRESETS["mixed"], 1000.0, 600e-9)
    m = loop_model(base, scale_sigma=0.05)
    x = np.random.default_rng(0).normal(size=m.n)
    nxt = m.F @ x
    assert nxt[m.previous_index] == pytest.approx(base.C @ x[:base.n])
    assert nxt[m.scale_index] == pytest.approx(x[m.scale_index])
    np.testing.assert_allclose(m.mid_frame_row @ nxt, 0.5 * (m.disturbance_row @ nxt + base.C @ x[:base.n]))


@pytest.mark.parametrize("name", agents.CLASSICAL_NAMES)
def test_sb3_predict_surface(name: str, env: gym.Env) -> None:
    c = agents.make(name, env)
    obs, _ = env.reset(seed=0)
    action, state = c.predict(obs, state="kept", episode_start=np.array([True]), deterministic=True)
    assert action.shape == (1,) and action.dtype == np.float32 and state == "kept"
    assert env.action_space.contains(action)
    batched, _ = c.predict(obs[None], episode_start=np.array([False]))
    assert batched.shape == (1, 1)
    with pytest.raises(ValueError, match="observation must have shape"):
        c.predict(np.zeros((2, obs.size)))


def test_episode_start_resets_the_controller(env: gym.Env) -> None:
    c = agents.make("ekf", env)
    obs, _ = env.reset(seed=1)
    first, _ = c.predict(obs, episode_start=np.array([True]))
    for _ in range(5):
        c.predict(obs)
    again, _ = c.predict(obs, episode_start=np.array([True]))
    assert again == first


def test_make_rejects_unknown_names_and_bad_arguments(env: gym.Env) -> None:
    with pytest.raises(ValueError, match="unknown controller"):
        agents.make("pid-deluxe", env)
    with pytest.raises(ValueError, match="ki"):
        agents.make("integrator", env, ki=5.0)
    with pytest.raises(TypeError, match="Piston-v0"):
        agents.make("ekf", gym.make("CartPole-v1"))
