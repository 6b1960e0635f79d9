"""The environment's configuration: one validated record behind both environments and gymnasium.make."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

import phasing_env
from phasing_env import EnvConfig, PistonEnv, PistonVectorEnv, PlantSpec

from . import SENSOR


def test_config_resolves_and_validates_its_fields() -> None:
    cfg = EnvConfig(scenario="static", actuator={"latency_frames": 2}, sensor=SENSOR)
    assert cfg.scenario == phasing_env.PRESETS["static"]
    assert cfg.actuator.latency_frames == 2 and cfg.photodiodes == phasing_env.PhotodiodeConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.photon_flux = 1.0  # type: ignore[misc]
    with pytest.raises(ValueError, match=r"photon_flux must be >= 0 photons per frame, got -1\.0"):
        cfg.replace(photon_flux=-1.0)
    assert cfg.replace(photon_flux=10.0).photon_flux == 10.0 and cfg.photon_flux == 1e5


def test_a_config_and_the_same_keywords_give_the_same_trajectory() -> None:
    cfg = EnvConfig(scenario="drift", photon_flux=2e4, sensor=SENSOR)
    envs = [PistonEnv(cfg), gym.make("Piston-v0", scenario="drift", photon_flux=2e4, sensor=SENSOR).unwrapped,
            PistonEnv(EnvConfig(sensor=SENSOR), scenario="drift", photon_flux=2e4)]
    actions = np.random.default_rng(1).uniform(-1, 1, (200, 1)).astype(np.float32)
    runs = []
    for env in envs:
        assert env.config == cfg
        env.reset(seed=5)
        runs.append(np.array([env.step(a)[0] for a in actions]))
    assert np.array_equal(runs[0], runs[1]) and np.array_equal(runs[0], runs[2])
    venv = PistonVectorEnv(2, config=cfg)
    assert venv.config == cfg


def test_unknown_keywords_and_a_wrong_config_are_refused() -> None:
    with pytest.raises(TypeError, match=r"unknown environment arguments \['colour'\]: the fields are"):
        PistonEnv(colour="red", sensor=SENSOR)
    with pytest.raises(TypeError, match="config must be an EnvConfig or None, got str"):
        PistonEnv("static")  # type: ignore[arg-type]


def test_the_plant_record_is_published_frozen_and_mirrored_by_the_env() -> None:
    env = gym.make("Piston-v0", sensor=SENSOR, frame_rate_hz=500.0).unwrapped
    spec = env.plant
    assert isinstance(spec, PlantSpec) and spec.frame_rate_hz == 500.0 and spec.frame_period_s == 2e-3
    with pytest.raises(dataclasses.FrozenInstanceError):
        spec.photon_flux = 1.0  # type: ignore[misc]
    for name in ("wavelength_m", "max_step_m", "latency_frames", "n_regions", "command_index", "dark_signal"):
        assert getattr(env, name) == getattr(spec, name), name
    assert env.calibration is spec.calibration and spec.calibration.a.shape == (spec.n_regions,)
    with pytest.raises(AttributeError, match="no attribute 'nonsense'"):
        env.nonsense  # noqa: B018


def test_a_photon_rate_gives_fewer_photons_per_frame_at_a_faster_loop() -> None:
    slow = EnvConfig(photon_rate_per_s=1e8, sensor=SENSOR)
    assert slow.photon_flux == 1e5 and slow.photon_rate_per_s == 1e8
    fast = slow.replace(frame_rate_hz=4000.0)  # the rate is kept, the flux per frame follows
    assert fast.photon_flux == 2.5e4 and fast.photon_rate_per_s == 1e8
    per_frame = slow.replace(photon_flux=3e4)  # a flux per frame replaces the rate
    assert per_frame.photon_flux == 3e4 and per_frame.photon_rate_per_s is None
    assert EnvConfig(photon_flux=3e4).replace(photon_rate_per_s=2e7).photon_flux == 2e4
    env = gym.make("Piston-v0", sensor=SENSOR, photon_rate_per_s=1e8, frame_rate_hz=2000.0).unwrapped
    assert env.photon_flux == env.plant.photon_flux == 5e4
    both = r"photon_flux and photon_rate_per_s must not both be given, got 1000\.0 and 1000000\.0"
    with pytest.raises(ValueError, match=both):
        EnvConfig(photon_flux=1e3, photon_rate_per_s=1e6)
    with pytest.raises(ValueError, match=r"photon_rate_per_s must be >= 0 photons per second, got -1\.0"):
        EnvConfig(photon_rate_per_s=-1.0)
