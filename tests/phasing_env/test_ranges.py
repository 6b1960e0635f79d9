"""Parameters drawn per episode (``DisturbanceConfig.ranges``, domain randomisation)."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

import phasing_env
from phasing_env import DisturbanceConfig, PistonVectorEnv
from phasing_env.disturbances.seeing import seeing_statistics

from . import SENSOR, open_loop_m

MIXED = dataclasses.replace(phasing_env.PRESETS["mixed"], ranges={
    "turbulence_rms_m": (1e-8, 6e-8), "vibration_frequency_scale": (0.8, 1.2), "step_rate_hz": (0.0, 5.0)})


def test_each_episode_draws_its_parameters_from_its_generator() -> None:
    venv = PistonVectorEnv(num_envs=6, max_episode_steps=30, scenario=MIXED, sensor=SENSOR, aberration_rms_waves=0.0)
    venv.reset(seed=0)
    first = [venv.kernel.episode_scenario(i) for i in range(6)]
    for c in first:
        assert 1e-8 <= c.turbulence_rms_m <= 6e-8 and c.ranges == ()
        assert 0.8 * 17 <= c.vibration_frequencies_hz[0] <= 1.2 * 17
        assert c.vibration_frequencies_hz[1] / c.vibration_frequencies_hz[0] == pytest.approx(53 / 17)
    assert len({c.turbulence_rms_m for c in first}) == 6
    zeros = np.zeros((6, 1), dtype=np.float32)
    for _ in range(31):  # every env truncates at step 30 and resets at the next: new draws
        venv.step(zeros)
    assert all(venv.kernel.episode_scenario(i) != first[i] for i in range(6))
    again = PistonVectorEnv(num_envs=6, scenario=MIXED, sensor=SENSOR, aberration_rms_waves=0.0)
    again.reset(seed=0)
    assert [again.kernel.episode_scenario(i) for i in range(6)] == first


def test_single_and_vector_agree_with_ranges() -> None:
    from .test_determinism import run_single_and_vector

    actions = np.random.default_rng(8).uniform(-1, 1, (120, 3, 1)).astype(np.float32)
    run_single_and_vector(3, 120, 40, 31, actions, reset_options={"scenario": MIXED})


def test_a_drawn_r0_scales_the_seeing() -> None:
    cfg = dataclasses.replace(phasing_env.PRESETS["seeing"], ranges={"seeing_r0_m": (0.05, 0.2)})
    n, steps = 128, 600
    d, venv = open_loop_m(cfg, n, steps, 2, aberration_rms_waves=0.0)  # one episode: its draws stay in the kernel
    expected = np.array([seeing_statistics(venv.kernel.episode_scenario(i).seeing)[0] for i in range(n)])
    assert np.mean(d**2) == pytest.approx(np.mean(expected**2), rel=0.05)
    # each env at its own r0: the envs with the smallest r0 (strongest seeing) move the most
    order = np.argsort(expected)
    assert np.mean(d[:, order[-32:]] ** 2) > 4 * np.mean(d[:, order[:32]] ** 2)
    r0 = 0.05
    assert seeing_statistics(dataclasses.replace(cfg.seeing, r0_m=r0))[0] == pytest.approx(
        seeing_statistics(cfg.seeing)[0] * (r0 / 0.1) ** (-5 / 6), rel=1e-12)


@pytest.mark.parametrize(("ranges", "message"), [
    ({"turbulence": (0, 1)}, "ranges names must be in"),
    ({"turbulence_rms_m": (6e-8, 1e-8)}, r"must have low <= high"),
    ({"turbulence_rms_m": (-1e-8, 1e-8)}, "ranges: a draw is invalid: turbulence_rms_m must lie in"),
    ({"seeing_r0_m": (0.05, 0.2)}, "must come with seeing="),
    ({"turbulence_rms_m": 1e-8}, "must be a \\(low, high\\) pair"),
])
def test_bad_ranges(ranges: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        DisturbanceConfig(ranges=ranges)


def test_a_range_beyond_nyquist_is_refused_at_construction() -> None:
    cfg = DisturbanceConfig(vibration_amplitudes_m=(1e-8,), vibration_frequencies_hz=(100.0,),
                            ranges={"vibration_frequency_scale": (0.5, 6.0)})
    with pytest.raises(ValueError, match=r"ranges: at the high end .* must be < 500 Hz"):
        gym.make("Piston-v0", sensor=SENSOR, scenario=cfg)


def test_each_episode_draws_its_photon_flux_log_uniformly() -> None:
    """``photon_flux_range``: every episode its own flux, log-uniform over the range; the
    readings are normalised by it, so their mean does not move with it while their noise does."""
    venv = PistonVectorEnv(num_envs=400, max_episode_steps=5, scenario="static", sensor=SENSOR,
                           photon_flux_range=(1e3, 1e7))
    assert venv.photon_flux == pytest.approx(1e5) and venv.config.photon_flux_range == (1e3, 1e7)
    venv.reset(seed=0)
    flux = venv.kernel.photon_flux.copy()
    assert flux.min() >= 1e3 and flux.max() <= 1e7
    decades = np.log10(flux) - 3
    assert np.histogram(decades, bins=4, range=(0, 4))[0].min() > 70  # 100 expected per decade
    for _ in range(6):  # every env truncates at step 5 and resets at the next: new fluxes
        venv.step(np.zeros((400, 1), dtype=np.float32))
    assert not np.any(venv.kernel.photon_flux == flux)
    fixed = PistonVectorEnv(num_envs=3, sensor=SENSOR, scenario="static", photon_flux_range=(1e3, 1e7))
    fixed.reset(seed=0, options={"photon_flux": 2e4})  # a reset option fixes it
    assert np.all(fixed.kernel.photon_flux == 2e4)


def test_single_and_vector_agree_with_a_flux_range() -> None:
    from .test_determinism import run_single_and_vector

    actions = np.random.default_rng(9).uniform(-1, 1, (100, 3, 1)).astype(np.float32)
    run_single_and_vector(3, 100, 30, 41, actions, scenario="drift", photon_flux_range=(3e2, 1e6))


def test_a_flux_range_comes_alone_and_replace_swaps_it() -> None:
    from phasing_env.config import EnvConfig

    cfg = EnvConfig(sensor=SENSOR, photon_flux_range=(1e4, 1e6))
    assert cfg.photon_flux == pytest.approx(1e5)
    assert cfg.replace(frame_rate_hz=2000.0).photon_flux_range == (1e4, 1e6)
    fixed = cfg.replace(photon_flux=3e3)
    assert fixed.photon_flux == 3e3 and fixed.photon_flux_range is None
    assert cfg.replace(photon_rate_per_s=1e7).photon_flux == 1e4
    assert EnvConfig(photon_flux=2e3).replace(photon_flux_range=(1e2, 1e4)).photon_flux == pytest.approx(1e3)
    with pytest.raises(ValueError, match="photon_flux_range must come alone"):
        EnvConfig(photon_flux=1e3, photon_flux_range=(1e2, 1e4))
    with pytest.raises(ValueError, match=r"photon_flux_range must have low <= high, got \(10000\.0, 100\.0\)"):
        EnvConfig(photon_flux_range=(1e4, 1e2))
    with pytest.raises(ValueError, match=r"photon_flux_range\[0\] must be > 0 photons per frame"):
        EnvConfig(photon_flux_range=(0.0, 1e2))
    with pytest.raises(ValueError, match="photon_flux_range must be a \\(low, high\\) pair"):
        EnvConfig(photon_flux_range=1e3)


@pytest.mark.parametrize("name", [*phasing_env.PRESETS, "randomised"])
def test_a_scaled_disturbance_scales_every_part(name: str) -> None:
    base = phasing_env.resolve_scenario(name)
    double = base.scaled(2.0)
    assert double.open_loop_rms_m() == pytest.approx(2 * base.open_loop_rms_m(), rel=1e-12)
    assert double.vibration_frequencies_hz == base.vibration_frequencies_hz
    assert base.scaled(1.0) is base
    for (n, (lo, hi)), (n2, (lo2, hi2)) in zip(base.ranges, double.ranges, strict=True):
        factor = 2.0 ** (-6 / 5) if n == "seeing_r0_m" else 2.0 if n.endswith(("_m", "_sqrt_s")) else 1.0
        assert n == n2 and (lo2, hi2) == pytest.approx((lo * factor, hi * factor))
    with pytest.raises(ValueError, match="factor must be > 0"):
        base.scaled(0.0)
