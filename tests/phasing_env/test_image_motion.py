"""Image motion in the loop: the fast path against brute-force propagation at the same image
positions, the motion's statistics against its configuration, batch independence, and bad input.

These run on a small random network (a 100-neuron telescope) so that the image-motion tables (2 Q
network passes per realisation) take a second; the physics is the same as the shipped sensor's."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from odnn.network import DiffractiveNetwork, NetworkConfig
from odnn.regions import RegionLayout
from odnn.telescope import TelescopeConfig
from phasing_env import DisturbanceConfig, PhotodiodeConfig, PistonEnv, PistonVectorEnv
from phasing_env.disturbances import ImageMotionConfig

SMALL_TEL = TelescopeConfig(grid_n=100)
MOTION = {"common_rms_neurons": 0.2, "differential_rms_neurons": 0.1, "time_s": 0.005}
SCENARIO = DisturbanceConfig(static_offset_range_m=0.1e-6, drift_rate_m_per_sqrt_s=1e-6, image_motion=MOTION)


@pytest.fixture(scope="module")
def network() -> DiffractiveNetwork:
    return DiffractiveNetwork(SMALL_TEL, NetworkConfig(pad_factor=4.0, regions=RegionLayout(size_px=6, radius_px=20),
                                                       pixels="point", subpixels=1), torch.Generator().manual_seed(1))


def _env(network: DiffractiveNetwork, **kwargs: object) -> PistonEnv:
    quiet = PhotodiodeConfig(photon_noise=False, read_noise_e=0.0, adc_bits=32, gain_e_per_dn=1e-6)
    kwargs = {"scenario": SCENARIO, "aberration_pool_size": 2, **kwargs}
    return gym.make("Piston-v0", sensor=network, telescope=SMALL_TEL, photodiodes=quiet, observe_command=False,
                    **kwargs).unwrapped


def test_fast_path_follows_the_moving_images_as_brute_force_does(network: DiffractiveNetwork) -> None:
    """Relative error of the readings below 1e-3 (measured: about 1e-6, float32 observations), while
    the motion itself changes them by far more."""
    fast, brute = _env(network), _env(network, brute_force=True)
    still = _env(network, scenario=DisturbanceConfig(static_offset_range_m=0.1e-6, drift_rate_m_per_sqrt_s=1e-6))
    worst = moved = 0.0
    for seed in (3, 4):
        obs = [e.reset(seed=seed)[0] for e in (fast, brute, still)]
        for a in (None, 1.0, -1.0, 0.4):
            if a is not None:
                obs = [e.step(np.array([a], dtype=np.float32))[0] for e in (fast, brute, still)]
            worst = max(worst, float(np.max(np.abs(obs[0] - obs[1])) / obs[1].max()))
            moved = max(moved, float(np.max(np.abs(obs[0] - obs[2])) / obs[2].max()))
        assert np.any(fast.kernel.image_positions_neurons != 0)
        assert np.array_equal(fast.kernel.image_positions_neurons, brute.kernel.image_positions_neurons)
    assert worst < 1e-3
    assert moved > 30 * worst


def test_image_motion_statistics_match_the_configuration(network: DiffractiveNetwork) -> None:
    """Common and differential parts: RMS within 5 %, autocorrelation exp(-1) at the 1/e time, and
    every image inside the calibrated square."""
    venv = PistonVectorEnv(num_envs=16, max_episode_steps=5000, sensor=network, telescope=SMALL_TEL,
                           scenario=SCENARIO, aberration_pool_size=1)
    venv.reset(seed=0)
    frames = []
    for _ in range(3000):
        venv.step(np.zeros((16, 1), dtype=np.float32))
        frames.append(venv.kernel.image_positions_neurons.copy())
    s = np.array(frames)  # (T, n, 2 sub-apertures, 2 axes)
    radius = SCENARIO.image_motion.radius_neurons
    assert np.abs(s).max() <= radius
    lag = round(MOTION["time_s"] * venv.config.frame_rate_hz)
    for part, rms in (((s[:, :, 0] + s[:, :, 1]) / 2, MOTION["common_rms_neurons"]),
                      (s[:, :, 1] - s[:, :, 0], MOTION["differential_rms_neurons"])):
        assert part.std() == pytest.approx(rms, rel=0.05)
        rho = np.mean(part[lag:] * part[:-lag]) / np.mean(part * part)
        assert rho == pytest.approx(np.exp(-1), abs=0.05)
    venv.close()


def test_a_batch_moves_its_images_as_single_environments_do(network: DiffractiveNetwork) -> None:
    venv = PistonVectorEnv(num_envs=3, sensor=network, telescope=SMALL_TEL, scenario=SCENARIO, aberration_pool_size=2)
    singles = [gym.make("Piston-v0", sensor=network, telescope=SMALL_TEL, scenario=SCENARIO,
                        aberration_pool_size=2).unwrapped for _ in range(3)]
    batch = venv.reset(seed=[5, 6, 7])[0]
    alone = np.stack([e.reset(seed=s)[0] for e, s in zip(singles, (5, 6, 7), strict=True)])
    assert np.array_equal(batch, alone)
    rng = np.random.default_rng(0)
    for _ in range(40):
        a = rng.uniform(-0.2, 0.2, (3, 1)).astype(np.float32)
        batch = venv.step(a)[0]
        alone = np.stack([e.step(a[i])[0] for i, e in enumerate(singles)])
        assert np.array_equal(batch, alone)
    venv.close()


def test_bad_image_motion_is_refused_at_construction(network: DiffractiveNetwork) -> None:
    with pytest.raises(ValueError, match="only 2 sigma"):
        ImageMotionConfig(common_rms_neurons=0.5, radius_neurons=1.0)
    with pytest.raises(ValueError, match="image_motion=None"):
        ImageMotionConfig()
    with pytest.raises(ValueError, match="time_s"):
        ImageMotionConfig(common_rms_neurons=0.1, time_s=0.0)
    with pytest.raises(TypeError, match="the fields of ImageMotionConfig"):
        DisturbanceConfig(image_motion={"rms": 0.1})
    with pytest.raises(ValueError, match="aberration_pool_size >= 1"):
        _env(network, aberration_pool_size=0)
    env = _env(network, scenario="static", aberration_pool_size=0)
    with pytest.raises(ValueError, match="aberration_pool_size >= 1"):
        env.reset(seed=0, options={"scenario": SCENARIO})


def test_rendering_shows_the_moved_images(network: DiffractiveNetwork) -> None:
    env = _env(network, render_mode="rgb_array")
    env.reset(seed=1)
    env.step(np.zeros(1, dtype=np.float32))
    bench = env.kernel.frame_bench(0)
    assert np.array_equal(np.array(bench.subaperture_tilts_neurons), env.kernel.image_positions_neurons[0])
    assert env.kernel.episode_bench(0) is None  # the episode's sensor is the design; only the images move
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3
