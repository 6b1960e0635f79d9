"""Bad input to Piston-v0 raises a clear exception naming the argument, its range and the fix."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import ResetNeeded

import phasing_env  # noqa: F401  (registers Piston-v0)
from odnn.network import DiffractiveNetwork, NetworkConfig
from odnn.regions import RegionLayout
from odnn.sensor_io import SensorFileError, save_network
from odnn.telescope import TelescopeConfig
from phasing_env import ActuatorConfig, DisturbanceConfig, PhotodiodeConfig, PistonEnv, PistonVectorEnv

from . import SENSOR


@pytest.mark.parametrize(
    ("action", "error", "match"),
    [
        (np.array([np.nan], dtype=np.float32), ValueError, "finite"),
        (np.array([np.inf]), ValueError, "finite"),
        (np.array([-np.inf]), ValueError, "finite"),
        (np.array([0.1, 0.2]), ValueError, r"shape \(1,\)"),
        (np.array([[0.1]]), ValueError, r"shape \(1,\)"),
        (0.1, ValueError, r"shape \(1,\)"),
        (np.array(["up"]), TypeError, "numeric"),
    ],
)
def test_bad_actions_raise(env: PistonEnv, action: object, error: type, match: str) -> None:
    with pytest.raises(error, match=match):
        env.step(action)


def test_unsupported_render_mode_raises() -> None:
    with pytest.raises(ValueError, match="render_mode = 'human' is not supported"):
        PistonEnv(sensor=SENSOR, render_mode="human")
    with pytest.raises(ValueError, match="render_mode = 'ansi' is not supported"):
        PistonVectorEnv(sensor=SENSOR, render_mode="ansi")


def test_step_before_reset_raises() -> None:
    with pytest.raises(ResetNeeded, match="reset"):
        PistonEnv(sensor=SENSOR).step(np.zeros(1, dtype=np.float32))
    with pytest.raises(ResetNeeded):
        gym.make("Piston-v0", sensor=SENSOR).step(np.zeros(1, dtype=np.float32))
    with pytest.raises(ResetNeeded, match="reset"):
        PistonVectorEnv(num_envs=2, sensor=SENSOR).step(np.zeros((2, 1), dtype=np.float32))


def test_bad_vector_actions_raise() -> None:
    venv = PistonVectorEnv(num_envs=3, sensor=SENSOR)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(3, 1\)"):
        venv.step(np.zeros(3))
    bad = np.zeros((3, 1))
    bad[1, 0] = np.nan
    with pytest.raises(ValueError, match=r"finite; sub-environments \[1\]"):
        venv.step(bad)
    with pytest.raises(ValueError, match="one seed per sub-environment"):
        venv.reset(seed=[1, 2])


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"scenario": "windy"}, ValueError, r"scenario = 'windy' is not a preset: allowed \['drift', 'mixed'"),
        ({"scenario": 3}, TypeError, "preset name"),
        ({"photon_flux": -1.0}, ValueError, "photon_flux must be >= 0 photons per frame, got -1.0"),
        ({"photon_flux": float("nan")}, ValueError, "photon_flux must be finite, got nan"),
        ({"frame_rate_hz": 0.0}, ValueError, "frame_rate_hz must be > 0 Hz, got 0.0"),
        ({"actuator": {"lag_time_constant_s": -1e-4}}, ValueError,
         "lag_time_constant_s must be >= 0 s, got -0.0001; pass the mirror's time constant"),
        ({"actuator": {"lag": 1.0}}, TypeError, "fields of ActuatorConfig"),
        ({"actuator": "fast"}, TypeError, "actuator must be a ActuatorConfig"),
        ({"photodiodes": {"quantum_efficiency": 1.5}}, ValueError,
         r"quantum_efficiency must lie in \(0.0, 1.0\], got 1.5"),
        ({"aberration_rms_waves": 0.7}, ValueError, r"aberration_rms_waves must lie in \[0.0, 0.5\] waves, got 0.7"),
        ({"aberration_pool_size": -1}, ValueError, r"aberration_pool_size must be an integer in \[0, 100000\], got -1"),
        ({"observe_command": "yes"}, TypeError, "observe_command must be True or False"),
        ({"telescope": "paper"}, TypeError, "TelescopeConfig"),
        ({"sensor": 42}, TypeError, "sensor must be a sensor file path"),
    ],
)
def test_bad_constructor_arguments_raise(kwargs: dict, error: type, match: str) -> None:
    kwargs = {"sensor": SENSOR} | kwargs
    with pytest.raises(error, match=match):
        gym.make("Piston-v0", **kwargs)


@pytest.mark.parametrize(
    ("options", "error", "match"),
    [
        ({"scenario": "windy"}, ValueError, "not a preset"),
        ({"photon_flux": -5}, ValueError, "photon_flux must be >= 0 photons per frame, got -5"),
        ({"flux": 1e3}, ValueError, r"unknown reset options \['flux'\]: allowed \['scenario', 'photon_flux'\]"),
    ],
)
def test_bad_reset_options_raise(env: PistonEnv, options: dict, error: type, match: str) -> None:
    with pytest.raises(error, match=match):
        env.reset(options=options)


@pytest.mark.parametrize(
    ("cls", "kwargs", "match"),
    [
        (ActuatorConfig, {"max_step_m": 0.0}, r"max_step_m must be > 0 m, got 0.0"),
        (ActuatorConfig, {"latency_frames": -1}, r"latency_frames must be an integer in \[0, 1000\], got -1"),
        (ActuatorConfig, {"stroke_limit_m": -1e-6}, "stroke_limit_m"),
        (ActuatorConfig, {"dac_bits": 1}, r"dac_bits must be an integer in \[2, 52\], got 1"),
        (PhotodiodeConfig, {"read_noise_e": -1.0}, "read_noise_e must be >= 0 e-, got -1.0"),
        (PhotodiodeConfig, {"dark_current_e_per_s": -3.0}, "dark_current_e_per_s"),
        (PhotodiodeConfig, {"adc_bits": 0}, r"adc_bits must be an integer in \[1, 32\], got 0"),
        (PhotodiodeConfig, {"gain_e_per_dn": 0.0}, "gain_e_per_dn"),
        (DisturbanceConfig, {"turbulence_rms_m": -1e-9}, "turbulence_rms_m"),
        (DisturbanceConfig, {"turbulence_coherence_time_s": 0.0}, "turbulence_coherence_time_s"),
        (DisturbanceConfig, {"vibration_amplitudes_m": (1e-8,)}, "one frequency per vibration line"),
        (DisturbanceConfig, {"vibration_amplitudes_m": (1e-8,), "vibration_frequencies_hz": (-5.0,)},
         r"vibration_frequencies_hz\[0\] must be > 0 Hz, got -5.0"),
        (DisturbanceConfig, {"static_offset_range_m": float("inf")}, "static_offset_range_m must be finite, got inf"),
    ],
)
def test_configs_validate_in_post_init(cls: type, kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        cls(**kwargs)


def test_turbulence_faster_than_the_loop_is_refused(env: PistonEnv) -> None:
    fast = DisturbanceConfig(turbulence_rms_m=1e-8, turbulence_coherence_time_s=1e-5)
    match = "turbulence_coherence_time_s must be >= 0.000229 s at frame_rate_hz = 1000.0, got 1e-05"
    with pytest.raises(ValueError, match=match):
        gym.make("Piston-v0", sensor=SENSOR, scenario=fast)
    with pytest.raises(ValueError, match=match):
        env.reset(options={"scenario": fast})


def other_geometry_network() -> DiffractiveNetwork:
    telescope = TelescopeConfig(grid_n=64, supersample=2)
    return DiffractiveNetwork(telescope, NetworkConfig(layer_spacing_m=0.005, regions=RegionLayout(4, 4, 20)))


def test_sensor_of_another_geometry_raises(tmp_path: Path) -> None:
    network = other_geometry_network()
    path = tmp_path / "other.pt"
    save_network(network, path)
    with pytest.raises(SensorFileError, match="another telescope geometry"):
        gym.make("Piston-v0", sensor=path)
    with pytest.raises(ValueError, match="another telescope geometry"):
        gym.make("Piston-v0", sensor=network)
    # With the matching telescope the same file works.
    env = gym.make("Piston-v0", sensor=path, telescope=network.telescope, aberration_rms_waves=0.0)
    assert env.reset(seed=0)[0].shape == (5,)


def test_missing_or_corrupt_sensor_file_raises(tmp_path: Path) -> None:
    with pytest.raises(SensorFileError, match="does not exist"):
        gym.make("Piston-v0", sensor=tmp_path / "missing.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a torch file")
    with pytest.raises(SensorFileError, match="corrupt"):
        gym.make("Piston-v0", sensor=bad)


def test_a_vibration_line_above_nyquist_is_refused_unless_aliasing_is_intended() -> None:
    fast = DisturbanceConfig(vibration_amplitudes_m=(3e-8,), vibration_frequencies_hz=(1010.0,))
    with pytest.raises(ValueError, match=r"must be < 500 Hz \(the Nyquist frequency at frame_rate_hz = 1000\), got "
                                         r"1010\.0; the frames would sample it at an alias of 10 Hz"):
        gym.make("Piston-v0", sensor=SENSOR, scenario=fast)
    # Intended: the frames see the 10 Hz alias, sample for sample.
    aliased = gym.make("Piston-v0", sensor=SENSOR, scenario=dataclasses.replace(fast, allow_aliasing=True))
    slow = gym.make("Piston-v0", sensor=SENSOR, scenario=dataclasses.replace(fast, vibration_frequencies_hz=(10.0,)))
    a = [aliased.reset(seed=3)[1]["disturbance_m"]] + [aliased.step(np.zeros(1, np.float32))[4]["disturbance_m"]
                                                       for _ in range(300)]
    b = [slow.reset(seed=3)[1]["disturbance_m"]] + [slow.step(np.zeros(1, np.float32))[4]["disturbance_m"]
                                                    for _ in range(300)]
    assert np.allclose(a, b, rtol=0, atol=1e-20) and np.ptp(a) > 3e-8
