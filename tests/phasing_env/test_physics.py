"""The plant: disturbance statistics, actuator dynamics, photodiode noise and the exposure model."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from scipy import special, stats

import phasing_env
from phasing_env import ActuatorConfig, DisturbanceConfig, PhotodiodeConfig, PistonVectorEnv
from phasing_env.disturbances import config as dist_mod
from phasing_env.disturbances import state as dist_state
from phasing_env.photodiodes import (
    EXACT_POISSON_BELOW,
    box_muller,
    giles_terms,
    normal_cdf,
    poisson_by_inversion,
    poisson_counts,
    poisson_from_normal,
)

from . import SENSOR, open_loop_m

WAVE = 600e-9
STILL = DisturbanceConfig()  # nothing moves: the residual is what the actuator does


def open_loop(scenario: str | DisturbanceConfig, n_envs: int = 256, steps: int = 1000) -> np.ndarray:
    """Disturbance ``(steps + 1, n_envs)`` in waves with the actuator at rest."""
    return open_loop_m(scenario, n_envs, steps, 11)[0] / WAVE


def test_documented_open_loop_rms_of_each_preset() -> None:
    documented = {"static": 0.2309, "drift": 0.1607, "vibration": 0.0381, "turbulence": 0.1000, "mixed": 0.1020,
                  "seeing": 0.0820, "space": 0.0650}
    for name, waves in documented.items():
        assert phasing_env.PRESETS[name].open_loop_rms_m() / WAVE == pytest.approx(waves, abs=5e-5), name
        assert f"{waves:.4f} waves" in dist_mod.__doc__


@pytest.mark.parametrize("name", ["static", "drift", "vibration", "turbulence", "mixed", "seeing", "space"])
def test_simulated_open_loop_rms_matches_the_documented_value(name: str) -> None:
    d = open_loop(name)
    expected = phasing_env.PRESETS[name].open_loop_rms_m(n_frames=d.shape[0]) / WAVE
    assert np.sqrt(np.mean(d**2)) == pytest.approx(expected, rel=0.08)


def test_preset_details_static_drift_vibration() -> None:
    static = open_loop("static", n_envs=64, steps=100)
    assert np.all(static == static[0]) and np.abs(static).max() <= 0.4
    drift = open_loop("drift", n_envs=128, steps=400)
    assert np.abs(drift[0]).max() <= 0.2
    assert np.std(np.diff(drift, axis=0)) == pytest.approx(0.005, rel=0.03)
    vib = open_loop("vibration", n_envs=4, steps=999)
    spectrum = np.abs(np.fft.rfft(vib[:, 0]))  # 1000 frames at 1 kHz: 1 Hz bins
    assert set(np.argsort(spectrum)[-2:]) == {17, 53}
    assert spectrum[17] / spectrum[53] == pytest.approx(0.05 / 0.02, rel=0.02)


def test_turbulence_is_stationary_with_1_over_e_decorrelation_at_the_coherence_time() -> None:
    d = open_loop("turbulence")
    assert np.sqrt(np.mean(d[0] ** 2)) == pytest.approx(0.1, rel=0.12)  # stationary from the first frame
    lag = 50  # frames = 50 ms
    acf = np.mean(d[:-lag] * d[lag:]) / np.mean(d**2)
    assert acf == pytest.approx(math.exp(-1), abs=0.06)
    # Critically damped second order: lag-1 autocorrelation rho (1 + (1 - rho^2) / (1 + rho^2)), so
    # per-frame steps are smooth, about 5 times smaller than a first-order (f^-2) process of the same 1/e time.
    rho = dist_mod.frame_parameters(phasing_env.PRESETS["turbulence"], 1000.0, 64).turb_rho
    acf1 = rho * (1 + (1 - rho**2) / (1 + rho**2))
    step = np.std(np.diff(d, axis=0))
    assert step == pytest.approx(0.1 * math.sqrt(2 * (1 - acf1)), rel=0.05)
    assert step < 0.25 * 0.1 * math.sqrt(2 * (1 - math.exp(-1 / 50)))


def test_ar1_block_matches_the_recursion() -> None:
    rng = np.random.default_rng(0)
    rho, start, inputs = rng.uniform(0.05, 1.0, 3), rng.normal(size=3), rng.normal(size=(64, 3))
    s, expected = start.copy(), []
    for row in inputs:
        s = rho * s + row
        expected.append(s.copy())
    powers = np.cumprod(np.broadcast_to(rho, inputs.shape), axis=0)
    assert np.allclose(dist_state.ar1_block(start, powers, inputs), expected, rtol=1e-12, atol=1e-12)


def mirror_trace(actions: list[float], **actuator: object) -> tuple[np.ndarray, np.ndarray]:
    env = gym.make("Piston-v0", scenario=STILL, sensor=SENSOR, actuator=ActuatorConfig(**actuator),
                   aberration_rms_waves=0.0)
    env.reset(seed=0)
    mirror, command = [], []
    for a in actions:
        info = env.step(np.array([a], dtype=np.float32))[4]
        mirror.append(info["actuator_m"])
        command.append(info["command_m"])
    return np.array(mirror), np.array(command)


def test_actuator_latency_and_first_order_lag() -> None:
    mirror, command = mirror_trace([1, 0, 0, 0, 0], latency_frames=2, lag_time_constant_s=5e-4, dac_bits=None)
    assert np.allclose(command, 60e-9)
    decay = math.exp(-2)  # 1 ms frames, 0.5 ms lag
    expected = [0, 0, 60e-9 * (1 - decay), 60e-9 * (1 - decay**2), 60e-9 * (1 - decay**3)]
    assert np.allclose(mirror, expected, rtol=1e-12, atol=1e-20)
    instant, _ = mirror_trace([0.5, 0.5], latency_frames=0, lag_time_constant_s=0.0, dac_bits=None)
    assert np.allclose(instant, [30e-9, 60e-9], rtol=1e-12)


def test_queued_drives_reads_the_latency_ring_oldest_first() -> None:
    from phasing_env.actuator import queued_drives

    rng = np.random.default_rng(0)
    for shape in [(3,), (4, 5), (2, 1)]:
        queue = rng.normal(size=shape)
        for slot in range(shape[-1]):
            np.testing.assert_array_equal(queued_drives(queue, slot), np.roll(queue, -slot, axis=-1))


def test_actuator_stroke_limit_and_dac_quantisation() -> None:
    mirror, command = mirror_trace([1] * 6 + [-1], stroke_limit_m=100e-9, latency_frames=0,
                                   lag_time_constant_s=0.0, dac_bits=None)
    assert np.allclose(command, [60e-9, 100e-9, 100e-9, 100e-9, 100e-9, 100e-9, 40e-9])
    lsb = 2e-6 / 15  # 4 bits over +-1 um
    mirror, command = mirror_trace([0.5] * 8, stroke_limit_m=1e-6, dac_bits=4, latency_frames=0,
                                   lag_time_constant_s=0.0)
    assert np.allclose(mirror, np.round(command / lsb) * lsb, rtol=1e-12, atol=1e-20)
    assert len(set(np.round(mirror / lsb, 9))) < len(set(command))


def test_giles_poisson_inversion_matches_the_exact_quantile() -> None:
    w = np.random.default_rng(0).standard_normal(400_000)
    u = special.ndtr(w)
    terms = giles_terms(w)
    # Measured on 1e7 deviates: 8.3e-5 at 30, 3.8e-5 at 50, 1.3e-5 at 100, 5e-7 at 1000 (bounds: ~2x).
    for mu, bound in ((EXACT_POISSON_BELOW, 2e-4), (100.0, 3e-5), (1000.0, 5e-6), (1e5, 5e-6)):
        approx = poisson_from_normal(np.full_like(w, mu), w, *terms)
        exact = stats.poisson.ppf(u, mu)
        assert np.mean(approx != exact) < bound, mu


def test_exact_inversion_below_the_threshold_is_the_poisson_quantile() -> None:
    u = np.random.default_rng(1).random(200_000)
    for mu in (0.0, 0.3, 4.0, 17.0, np.nextafter(EXACT_POISSON_BELOW, 0)):
        counts = poisson_by_inversion(np.full_like(u, mu), u)
        assert np.mean(counts != stats.poisson.ppf(u, mu)) < 1e-5, mu
    mixed = np.array([0.0, 5.0, 29.0, 31.0, 1e4])
    w = np.array([0.0, 0.3, -1.2, 0.7, 2.0])
    counts = poisson_counts(mixed, w, *giles_terms(w))
    assert np.array_equal(counts[:3], stats.poisson.ppf(special.ndtr(w[:3]), mixed[:3]))
    assert np.array_equal(counts[3:], poisson_from_normal(mixed[3:], w[3:], *giles_terms(w[3:])))
    assert np.allclose(normal_cdf(w), special.ndtr(w), rtol=1e-15, atol=0)


def test_box_muller_deviates_are_standard_normal() -> None:
    uni = np.random.default_rng(3).random((200_000, 2), dtype=np.float32)
    z = np.concatenate(box_muller(uni))
    assert abs(z.mean()) < 0.01 and z.std() == pytest.approx(1.0, abs=0.01)
    assert stats.kstest(z.ravel(), "norm").pvalue > 1e-3
    assert np.abs(z).max() <= math.sqrt(-2 * math.log(2.0**-24)) + 1e-5


@pytest.mark.parametrize("flux", [3e5, 300.0])  # Giles's expansion, then exact inversion for means < 30
def test_photon_counts_are_poisson_with_the_expected_mean(flux: float) -> None:
    venv = PistonVectorEnv(num_envs=128, scenario=STILL, photon_flux=flux, aberration_rms_waves=0.0, sensor=SENSOR)
    venv.reset(seed=1)
    assert np.all(venv.kernel.residual_m == 0)  # nothing moves
    expected = 0.8 * flux * venv.calibration.energies(0.0)  # (K,): no aberration, no piston
    counts = []
    zeros = np.zeros((128, 1), dtype=np.float32)
    for _ in range(100):
        counts.append(venv.step(zeros)[4]["photon_counts"])
    counts = np.array(counts)  # (T, n, K)
    z = (counts.mean(axis=0) - expected) / np.sqrt(expected / counts.shape[0])
    assert np.abs(z.mean()) < 0.1 and np.std(z) == pytest.approx(1.0, abs=0.1)  # unbiased, Poisson variance
    ratio = counts.var(axis=0, ddof=1) / expected
    assert np.mean(ratio) == pytest.approx(1.0, abs=0.02)
    assert np.all(counts == np.round(counts)) and np.all(counts >= 0)


def test_noise_free_readings_follow_the_exposure_averaged_sinusoid_model() -> None:
    pd = PhotodiodeConfig(photon_noise=False, read_noise_e=0.0, adc_bits=32, gain_e_per_dn=1e-6)
    env = gym.make("Piston-v0", scenario="vibration", photodiodes=pd, sensor=SENSOR, aberration_rms_waves=0.0,
                   observe_command=False)
    _, info = env.reset(seed=2)
    cal = env.unwrapped.calibration
    r_prev = info["residual_m"]
    for a in np.random.default_rng(0).uniform(-1, 1, 40):
        obs, _, _, _, info = env.step(np.array([a], dtype=np.float32))
        r = info["residual_m"]
        ramp = np.linspace(r_prev, r, 2001)  # the residual moves linearly within the frame
        frame = cal.energies(2 * np.pi * ramp / WAVE)
        average = (frame[1:] + frame[:-1]).sum(axis=0) / (2 * (ramp.size - 1))  # trapezoid rule
        assert np.allclose(obs, average, rtol=1e-6, atol=1e-9)
        r_prev = r


def test_dark_current_and_read_noise_reach_the_observation() -> None:
    pd = PhotodiodeConfig(dark_current_e_per_s=2e6, read_noise_e=0.0)  # 2000 e- per frame
    env = gym.make("Piston-v0", scenario=STILL, photon_flux=1e5, photodiodes=pd, sensor=SENSOR,
                   aberration_rms_waves=0.0)
    env.reset(seed=0)
    assert env.unwrapped.dark_signal == pytest.approx(2000 / 8e4)
    obs = np.array([env.step(np.zeros(1, dtype=np.float32))[0][:10] for _ in range(200)])
    expected = env.unwrapped.calibration.energies(2 * np.pi * env.unwrapped.kernel.residual_m[0] / WAVE)
    assert np.mean(obs - expected) == pytest.approx(2000 / 8e4, rel=0.15)


def test_observation_variance_matches_the_readings() -> None:
    venv = PistonVectorEnv(num_envs=64, scenario=STILL, photon_flux=2e4, aberration_rms_waves=0.0, sensor=SENSOR,
                           photodiodes=PhotodiodeConfig(read_noise_e=3.0))
    venv.reset(seed=4)
    zeros = np.zeros((64, 1), dtype=np.float32)
    obs = np.array([venv.step(zeros)[0][:, :10] for _ in range(200)])  # (T, n, K)
    predicted = venv.observation_variance(obs.mean(axis=0))
    assert np.mean(obs.var(axis=0, ddof=1) / predicted) == pytest.approx(1.0, abs=0.03)


def test_space_lines_wander_as_their_group_and_keep_their_power() -> None:
    cfg = phasing_env.PRESETS["space"]
    lines_only = DisturbanceConfig(**{**{f: getattr(cfg, f) for f in DisturbanceConfig.__dataclass_fields__},
                                      "drift_start_range_m": 0.0, "drift_rate_m_per_sqrt_s": 0.0})
    n, blocks = 96, 40
    venv = PistonVectorEnv(num_envs=n, max_episode_steps=blocks * 64 + 1, scenario=lines_only, sensor=SENSOR,
                           aberration_rms_waves=0.0)
    _, info = venv.reset(seed=4)
    wandering = venv.kernel.disturbance.wandering
    rows, deltas, thetas = [info["disturbance_m"]], [], []
    zeros = np.zeros((n, 1), dtype=np.float32)
    for _ in range(blocks * 64):
        rows.append(venv.step(zeros)[4]["disturbance_m"])
        if venv.kernel.row == 63:  # the state at the end of a block
            deltas.append(wandering.delta[:, :2].copy())
            thetas.append(wandering.theta[:, :5].copy())
    d, delta, theta = np.array(rows), np.array(deltas), np.array(thetas)
    power = sum(a * a / 2 for a in cfg.vibration_amplitudes_m)
    assert np.mean(d**2) == pytest.approx(power, rel=0.03)  # a wandering line keeps its power
    # Each group's relative wander: stationary RMS 3 % and 0.5 %, 1/e time 0.5 s (64 frames: rho^64).
    assert np.sqrt(np.mean(delta[:, :, 0] ** 2)) == pytest.approx(0.03, rel=0.1)
    assert np.sqrt(np.mean(delta[:, :, 1] ** 2)) == pytest.approx(0.005, rel=0.1)
    lag = np.mean(delta[1:, :, 0] * delta[:-1, :, 0]) / np.mean(delta[:, :, 0] ** 2)
    assert lag == pytest.approx(math.exp(-0.064 / 0.5), abs=0.03)
    # Harmonics stay harmonics: the 74 Hz and 111 Hz lines advance at 2x and 3x the wheel's 37 Hz phase.
    for j, h in ((1, 2), (2, 3)):
        drift = np.angle(np.exp(1j * (theta[:, :, j] - h * theta[:, :, 0])))
        assert np.max(np.abs(np.angle(np.exp(1j * (drift - drift[0]))))) < 1e-6


FAST_LINE = DisturbanceConfig(vibration_amplitudes_m=(0.01 * WAVE,), vibration_frequencies_hz=(450.0,))
NOISE_FREE = PhotodiodeConfig(photon_noise=False, read_noise_e=0.0, adc_bits=32, gain_e_per_dn=1e-6)


def test_a_fast_line_is_integrated_within_the_frame() -> None:
    env = gym.make("Piston-v0", scenario=FAST_LINE, photodiodes=NOISE_FREE, aberration_rms_waves=0.0,
                   observe_command=False, sensor=SENSOR)
    env.reset(seed=0)
    u = env.unwrapped
    cal, dark, vib = u.plant.calibration, u.plant.dark_signal, u.kernel.disturbance.vibration
    s = (np.arange(4000) + 0.5) / 4000  # brute force in time: 4000 sub-frame samples of the line
    worst, sensed, times = 0.0, [], []
    for t in range(200):
        obs = env.step(np.zeros(1, dtype=np.float32))[0]
        row = u.kernel.row
        phi = 2 * np.pi / WAVE * vib.amp[0, 0] * np.sin(vib.theta0[0, 0] + vib.rate[0, 0] * (row - 1 + s))
        expected = cal.a + cal.b * np.mean(np.cos(phi)) + cal.c * np.mean(np.sin(phi)) + dark
        worst = max(worst, float(np.max(np.abs(obs - expected)) / obs.max()))
        (cos, sin), *_ = np.linalg.lstsq(np.stack([cal.b, cal.c], 1), obs - cal.a - dark, rcond=None)
        sensed.append(math.atan2(sin, cos) / (2 * np.pi))
        times.append(t)
    assert worst < 1e-6
    # What the sensor reads is the frame average: the line at A sinc(pi f T) (0.70 A at 450 Hz and 1 kHz),
    # not the 0.16 A that a linear path between the frame ends would give.
    w = 2 * np.pi * 0.45 * np.array(times)
    (p, q), *_ = np.linalg.lstsq(np.stack([np.sin(w), np.cos(w)], 1), np.array(sensed), rcond=None)
    x = np.pi * 0.45
    assert math.hypot(p, q) == pytest.approx(0.01 * math.sin(x) / x, rel=0.01)


@pytest.mark.slow
def test_a_fast_line_under_brute_force_propagation() -> None:
    kwargs = {"scenario": FAST_LINE, "photodiodes": NOISE_FREE, "aberration_rms_waves": 0.0, "sensor": SENSOR,
              "observe_command": False}
    fast, brute = gym.make("Piston-v0", **kwargs), gym.make("Piston-v0", brute_force=True, **kwargs)
    fast.reset(seed=3)
    brute.reset(seed=3)
    a = np.full(1, 0.4, dtype=np.float32)
    obs_f, obs_b = fast.step(a)[0], brute.step(a)[0]
    assert np.max(np.abs(obs_f - obs_b)) / obs_b.max() < 1e-5


def test_noise_free_single_and_vector_agree_bit_for_bit_with_a_fast_line() -> None:
    # Noise-free light shows every bit of the expected counts (photon noise would hide an ulp).
    from .test_determinism import run_single_and_vector

    cfg = DisturbanceConfig(vibration_amplitudes_m=(6e-9,), vibration_frequencies_hz=(200.0,))
    actions = np.random.default_rng(9).uniform(-1, 1, (120, 4, 1)).astype(np.float32)
    run_single_and_vector(4, 120, 60, 41, actions, reset_options={"scenario": cfg}, photodiodes=NOISE_FREE,
                          aberration_rms_waves=0.0)


@pytest.mark.parametrize(("fields", "message"), [
    ({"vibration_wander_time_s": 1e-5}, "vibration_wander_time_s must be >= 0.000107 s"),
    ({"vibration_frequencies_hz": (200.0,)}, r"must be <= 125 Hz for a wandering line"),
])
def test_wandering_lines_refuse_what_they_cannot_model(fields: dict, message: str) -> None:
    base = {"vibration_amplitudes_m": (1e-8,), "vibration_frequencies_hz": (50.0,),
            "vibration_wander_fraction": (0.03,)}
    with pytest.raises(ValueError, match=message):
        gym.make("Piston-v0", sensor=SENSOR, scenario=DisturbanceConfig(**{**base, **fields}))
