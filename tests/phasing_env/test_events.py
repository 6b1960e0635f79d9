"""Events of the disturbance: piston steps, gusts and flux drop-outs (a cloud, a blocked sub-aperture)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from phasing_env import DisturbanceConfig, PhotodiodeConfig

from . import SENSOR, open_loop_m

QUIET = PhotodiodeConfig(photon_noise=False, read_noise_e=0.0, adc_bits=32, gain_e_per_dn=1e-6)


def _disturbance(cfg: DisturbanceConfig, n: int = 64, steps: int = 2000) -> np.ndarray:
    return open_loop_m(cfg, n, steps, 8, aberration_rms_waves=0.0)[0]


def test_steps_come_at_their_rate_with_their_size() -> None:
    d = _disturbance(DisturbanceConfig(step_rate_hz=5.0, step_rms_m=50e-9))
    jumps = np.diff(d, axis=0)
    moved = jumps[jumps != 0]
    assert moved.size / jumps.size == pytest.approx(5.0 / 1000, rel=0.1)  # 640 expected
    assert np.sqrt(np.mean(moved**2)) == pytest.approx(50e-9, rel=0.1)


def test_a_gust_is_a_raised_cosine_of_its_amplitude_and_duration() -> None:
    d = _disturbance(DisturbanceConfig(gust_rate_hz=1.0, gust_amplitude_m=100e-9, gust_duration_s=0.04), n=32)
    assert np.abs(d).max() <= 100e-9 * (1 + 1e-12)
    profile = 100e-9 * 0.5 * (1 - np.cos(2 * np.pi * np.arange(1, 40) / 40))
    starts = [(t + 1, c) for c in range(d.shape[1]) for t in np.flatnonzero((d[:-40, c] == 0) & (d[1:-39, c] != 0))]
    whole = [np.allclose(np.abs(d[t:t + 39, c]), profile, rtol=1e-9) and d[t + 39, c] == 0 for t, c in starts]
    assert len(starts) > 40 and np.mean(whole) > 0.9  # 4 % of gusts meet another within 40 ms
    assert np.mean(d != 0) == pytest.approx(1.0 * 0.039, rel=0.25)  # the time inside a gust


@pytest.mark.parametrize("aperture", ["both", "one"])
def test_a_drop_out_dims_the_light_as_a_cloud_or_a_blocked_sub_aperture(aperture: str) -> None:
    cfg = DisturbanceConfig(dropout_rate_hz=20.0, dropout_duration_s=0.01, dropout_aperture=aperture)
    env = gym.make("Piston-v0", scenario=cfg, photodiodes=QUIET, aberration_rms_waves=0.0, sensor=SENSOR,
                   observe_command=False)
    env.reset(seed=1)
    u = env.unwrapped
    cal, model = u.plant.calibration, u.sensor_model
    dark = u.plant.dark_signal
    dim = bright = 0
    floor = cal.a.sum() - np.hypot(cal.b.sum(), cal.c.sum())  # the least total light with both sub-apertures
    assert (cal.a - model.nominal_second).sum() < 0.6 * floor  # so a blocked one is told apart
    for _ in range(3000):  # about 55 drop-outs: the dim fraction scatters by 0.02
        obs = env.step(np.zeros(1, dtype=np.float32))[0]
        if obs.sum() > 0.8 * floor:
            bright += 1
            continue
        dim += 1
        if aperture == "both":  # all the light gone: the dark signal alone
            assert np.allclose(obs, dark, rtol=1e-5, atol=1e-9)
        else:  # the first sub-aperture alone: no fringe, whatever the piston
            assert np.allclose(obs, cal.a - model.nominal_second + dark, rtol=1e-5)
    assert dim / (dim + bright) == pytest.approx(1 - np.exp(-20 * 0.01), abs=0.06)


def test_a_half_blocked_sub_aperture_against_its_fields() -> None:
    # The second sub-aperture at 30 % intensity: |o0 + sqrt(0.3) exp(i phi) o1|^2 over each region,
    # from the sub-aperture output fields themselves.
    cfg = DisturbanceConfig(static_offset_range_m=1e-7, dropout_rate_hz=50.0, dropout_duration_s=0.01,
                            dropout_transmission=0.3, dropout_aperture="one")
    env = gym.make("Piston-v0", scenario=cfg, photodiodes=QUIET, aberration_rms_waves=0.0, sensor=SENSOR,
                   observe_command=False)
    env.reset(seed=2)
    u = env.unwrapped
    sensor = u.sensor_model.sensor
    import torch

    with torch.no_grad():
        o0, o1 = (x.to(torch.complex128) for x in sensor.subaperture_outputs()[0])
    masks = sensor.network.region_masks.to(torch.float64)
    seen = 0
    for _ in range(400):
        obs, _, _, _, info = env.step(np.zeros(1, dtype=np.float32))
        if u.kernel.disturbance.events.second[u.kernel.row, 0] < 1:
            phi = 2 * np.pi * info["residual_m"] / u.wavelength_m  # static: the piston holds within the frame
            field = o0 + np.sqrt(0.3) * np.exp(1j * phi) * o1
            expected = torch.einsum("yx,kyx->k", field.abs() ** 2, masks).numpy() + u.plant.dark_signal
            assert np.allclose(obs, expected, rtol=1e-5), (obs, expected)
            seen += 1
    assert seen > 50


def test_single_and_vector_agree_with_events() -> None:
    from .test_determinism import run_single_and_vector

    cfg = DisturbanceConfig(step_rate_hz=20.0, step_rms_m=30e-9, gust_rate_hz=10.0, gust_amplitude_m=60e-9,
                            dropout_rate_hz=20.0, dropout_duration_s=0.01, dropout_transmission=0.3,
                            dropout_aperture="one")
    actions = np.random.default_rng(7).uniform(-1, 1, (150, 3, 1)).astype(np.float32)
    run_single_and_vector(3, 150, 50, 23, actions * 3, reset_options={"scenario": cfg}, terminate_on_loss_of_lock=True)


@pytest.mark.parametrize(("fields", "message"), [
    ({"step_rate_hz": 200.0, "step_rms_m": 1e-8}, "step_rate_hz must be <= 100 per second"),
    ({"dropout_aperture": "left"}, "dropout_aperture must be 'both'"),
    ({"dropout_transmission": 1.5}, "dropout_transmission must lie in"),
    ({"gust_duration_s": 0.0}, "gust_duration_s must be > 0"),
])
def test_bad_events(fields: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        gym.make("Piston-v0", sensor=SENSOR, scenario=DisturbanceConfig(**fields))


def test_brute_force_refuses_a_blocked_sub_aperture() -> None:
    cfg = DisturbanceConfig(dropout_rate_hz=1.0, dropout_aperture="one")
    env = gym.make("Piston-v0", sensor=SENSOR, scenario=cfg, brute_force=True, aberration_rms_waves=0.0)
    with pytest.raises(ValueError, match="brute_force=True does not model a blocked sub-aperture"):
        env.reset(seed=0)
