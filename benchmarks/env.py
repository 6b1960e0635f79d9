"""``Piston-v0`` against Gymnasium's CartPole, and the fast path against brute-force propagation.

Unwrapped environments at their defaults (``mixed`` scenario, photon and read noise, 16-bit ADC,
latency 1, observing the previous command):

* single env: time per ``PistonEnv.step`` against ``CartPoleEnv.step`` (the target: at most 2x,
  goal 1x);
* vector env: env-steps per second of ``PistonVectorEnv`` against ``CartPoleVectorEnv`` at the same
  number of sub-environments (the target at 1024: at least 2,000,000, goal half of CartPole's rate);
* the cost of the physical seeing (the ``seeing`` preset against the default, one env and 1024);
* the cost of the second band: the two-wavelength sensor (``sensor="dual"``, ``2 K`` photodiodes read)
  against the one-band sensor on the ``coarse`` scenario, one env and 1024 (target: at most 1.5x; not in
  ``--quick``, whose first run would calibrate the dual sensor's pool, about 40 s);
* the cost of image motion (:data:`IMAGE_MOTION`, a tip/tilt loop's residual, added to the default
  scenario; both with one aberration realisation): per step, one env and 1024, and once per
  realisation for its tables (``2 Q`` network passes against the two of a still image);
* fast path against ``brute_force=True`` (a full propagation at each of 4 quadrature nodes);
* the sensor's calibration when the first environment starts, in its own optical model, against the
  same layers in the paper's point model;
* the same in a new process that finds the calibrations on disk, against computing them.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
from gymnasium.envs.classic_control.cartpole import CartPoleEnv, CartPoleVectorEnv

from phasing_env import EnvConfig, PistonEnv, PistonVectorEnv
from phasing_env.disturbances import ImageMotionConfig

from .timing import Record, median_spread, paired

#: The image motion of the benchmark: an upstream tip/tilt loop's residual, 0.1 neuron RMS per axis
#: common and 0.05 differential, 10 ms time scale (a calibrated square of +-0.56 neurons).
IMAGE_MOTION = ImageMotionConfig(common_rms_neurons=0.1, differential_rms_neurons=0.05, time_s=0.01)


def single(sensor: Path | None, repeats: int, calls: int) -> Record:
    env = PistonEnv(sensor=sensor)
    env.reset(seed=0)
    action = np.zeros(1, dtype=np.float32)
    cart = CartPoleEnv()
    cart.reset(seed=0)

    def cart_step() -> None:
        if cart.step(1)[2]:
            cart.reset()

    tp, tc, ratios = paired(lambda: env.step(action), cart_step, calls, calls, repeats)
    med, spread = median_spread(tp, 1e6)
    rmed, rspread = median_spread(ratios)
    return Record("env", "Piston-v0 step (unwrapped)", med, "us/step", spread, baseline="CartPole-v1 step",
                  baseline_value=median_spread(tc, 1e6)[0], ratio=rmed, ratio_spread=rspread,
                  ratio_meaning="time / CartPole's time; target <= 2, goal 1")


def vector(sensor: Path | None, n: int, repeats: int, calls: int) -> Record:
    venv = PistonVectorEnv(num_envs=n, sensor=sensor)
    venv.reset(seed=0)
    actions = np.zeros((n, 1), dtype=np.float32)
    cart = CartPoleVectorEnv(num_envs=n)
    cart.reset(seed=0)
    cart_actions = np.ones(n, dtype=np.int64)
    tp, tc, ratios = paired(lambda: venv.step(actions), lambda: cart.step(cart_actions), calls, calls, repeats)
    rates = [n / t / 1e6 for t in tp]
    med, spread = median_spread(rates)
    rmed, rspread = median_spread([1 / r for r in ratios])
    target = "; target >= 2 M/s, goal 0.5" if n == 1024 else ""
    return Record("env", "PistonVectorEnv step", med, "M env-steps/s", spread, baseline="CartPoleVectorEnv step",
                  baseline_value=median_spread([n / t / 1e6 for t in tc])[0], ratio=rmed, ratio_spread=rspread,
                  ratio_meaning="rate / CartPoleVectorEnv's rate" + target, params={"envs": n})


def _stepper(config: EnvConfig, n: int) -> Callable[[], object]:
    """One step of an env of ``config`` (unwrapped for ``n = 1``, else a vector env of ``n``), reset."""
    if n == 1:
        env = PistonEnv(config)
        env.reset(seed=0)
        action = np.zeros(1, dtype=np.float32)
        return lambda: env.step(action)
    venv = PistonVectorEnv(num_envs=n, config=config)
    venv.reset(seed=0)
    actions = np.zeros((n, 1), dtype=np.float32)
    return lambda: venv.step(actions)


def _step_cost(name: str, config: EnvConfig, baseline: str, base: EnvConfig, meaning: str, n: int, repeats: int,
               calls: int) -> Record:
    """Step time per env of ``config`` against ``base``'s, ``n`` environments."""
    ta, tb, ratios = paired(_stepper(config, n), _stepper(base, n), calls, calls, repeats)
    med, spread = median_spread([t / n for t in ta], 1e6)
    rmed, rspread = median_spread(ratios)
    return Record("env", name + (" (unwrapped)" if n == 1 else ", vector"), med, "us/env-step", spread,
                  baseline=baseline, baseline_value=median_spread([t / n for t in tb], 1e6)[0], ratio=rmed,
                  ratio_spread=rspread, ratio_meaning=meaning, params={"envs": n})


def seeing_cost(sensor: Path | None, n: int, repeats: int, calls: int) -> Record:
    """Step time with the ``seeing`` preset against the default scenario, ``n`` environments."""
    return _step_cost("seeing preset step", EnvConfig(sensor=sensor, scenario="seeing"), "default (mixed) step",
                      EnvConfig(sensor=sensor, scenario="mixed"), "time / the default scenario's time", n, repeats,
                      calls)


def two_band_cost(sensor: Path | None, n: int, repeats: int, calls: int) -> Record:
    """Step time with the two-wavelength sensor against the one-band ``sensor``, on ``coarse``."""
    return _step_cost("two-wavelength sensor step (dual, coarse)", EnvConfig(sensor="dual", scenario="coarse"),
                      "one-band sensor step", EnvConfig(sensor=sensor, scenario="coarse"),
                      "time / the one-band sensor's time; target <= 1.5", n, repeats, calls)


def image_motion_cost(sensor: Path | None, n: int, repeats: int, calls: int) -> Record:
    """Step time with :data:`IMAGE_MOTION` added to the default scenario, against without it."""
    from dataclasses import replace

    base = EnvConfig(sensor=sensor, aberration_pool_size=1)
    moving = base.replace(scenario=replace(base.scenario, image_motion=IMAGE_MOTION))
    return _step_cost("image motion step", moving, "still images", base, "time / the same scenario's time without it",
                      n, repeats, calls)


def image_motion_tables(sensor: Path | None, repeats: int) -> Record:
    """What image motion costs once per realisation: its tables (``2 Q`` passes) against the still
    image's calibration (two passes), for :data:`IMAGE_MOTION`'s square on the sensor."""
    from odnn.image_motion import tilt_series
    from odnn.sensor import PistonSensor
    from odnn.sensor_io import load_network

    from .timing import block_seconds

    piston = PistonSensor(load_network(sensor))
    series = tilt_series(IMAGE_MOTION.radius_neurons, piston.telescope)
    tables, still = [], []
    for _ in range(repeats):
        tables.append(block_seconds(lambda: piston.image_motion_response(series), 1))
        still.append(block_seconds(piston.calibrate, 1))
    med, spread = median_spread(tables)
    rmed, rspread = median_spread([a / b for a, b in zip(tables, still, strict=True)])
    return Record("env", f"image-motion tables per realisation (+-{series.radius_neurons:g} neurons, degree "
                  f"{series.degree}: {2 * series.size} passes)", med, "s", spread,
                  baseline="a still image's calibration (2 passes)", baseline_value=median_spread(still)[0],
                  ratio=rmed, ratio_spread=rspread, ratio_meaning="time / still calibration's time",
                  params={"terms": series.size})


def brute_force(sensor: Path | None, repeats: int) -> Record:
    fast = PistonEnv(sensor=sensor)
    brute = PistonEnv(sensor=sensor, brute_force=True)
    fast.reset(seed=0)
    brute.reset(seed=0)
    action = np.full(1, 0.3, dtype=np.float32)
    tb, tf, ratios = paired(lambda: brute.step(action), lambda: fast.step(action), 1, 2000, repeats)
    med, spread = median_spread(tb, 1e3)
    rmed, rspread = median_spread(ratios)
    return Record("env", "Piston-v0 step, brute_force=True", med, "ms/step", spread, baseline="fast path step",
                  baseline_value=median_spread(tf, 1e3)[0], ratio=rmed, ratio_spread=rspread,
                  ratio_meaning="brute-force time / fast-path time")


def run(sensor: Path | None, env_counts: tuple[int, ...], repeats: int, quick: bool,
        log: Callable[[Record], None]) -> list[Record]:
    """Every env figure; each record is logged as soon as it is measured."""
    records = [single(sensor, repeats, 5_000 if quick else 20_000)]
    log(records[-1])
    for n in env_counts:
        # About 0.1-1 s per block whatever n (a step of 8192 envs takes a few ms).
        calls = max(8, min(2_000, (100_000 if quick else 400_000) // n))
        records.append(vector(sensor, n, repeats, calls))
        log(records[-1])
    for n in (1, 1024):
        records.append(seeing_cost(sensor, n, repeats, (5_000 if quick else 20_000) if n == 1 else 100))
        log(records[-1])
    for n in () if quick else (1, 1024):
        records.append(two_band_cost(sensor, n, repeats, 20_000 if n == 1 else 100))
        log(records[-1])
    for n in (1, 1024):
        records.append(image_motion_cost(sensor, n, repeats, (2_000 if quick else 10_000) if n == 1 else 50))
        log(records[-1])
    records.append(image_motion_tables(sensor, 1))
    log(records[-1])
    records.append(brute_force(sensor, 2 if quick else 5))
    log(records[-1])
    records.append(calibration(sensor, 1 if quick else 3))
    log(records[-1])
    records.append(calibration_cache(sensor, 1 if quick else 3))
    log(records[-1])
    return records


def calibration_cache(sensor: Path | None, repeats: int) -> Record:
    """What a new process pays for the sensor of its first environment (loading the file, the nominal
    calibration, the default pool) when an earlier process left the calibrations on disk
    (:mod:`phasing_env.calibration_cache`), against computing them with the cache off."""
    import os
    import tempfile

    from phasing_env import calibration_cache as cache
    from phasing_env.sensor_model import clear_cache, get_sensor_model

    from .timing import block_seconds

    d = EnvConfig()
    size, rms, seed = d.aberration_pool_size, d.aberration_rms_waves, d.aberration_pool_seed
    before = os.environ.get(cache.ENV_VAR)

    def first_env(directory: str) -> None:
        os.environ[cache.ENV_VAR] = directory
        clear_cache()  # a new process: nothing in memory
        get_sensor_model(sensor, d.telescope).pool(rms, size, seed)

    warm, cold = [], []
    try:
        with tempfile.TemporaryDirectory(prefix="piston-bench-cache-") as directory:
            first_env(directory)  # the earlier process
            for _ in range(repeats):  # alternating, so that both see the same load
                warm.append(block_seconds(lambda: first_env(directory), 1))
                cold.append(block_seconds(lambda: first_env("off"), 1))
    finally:
        clear_cache()
        if before is None:
            os.environ.pop(cache.ENV_VAR, None)
        else:
            os.environ[cache.ENV_VAR] = before
    med, spread = median_spread(warm)
    rmed, rspread = median_spread([a / b for a, b in zip(warm, cold, strict=True)])
    return Record("env", f"sensor of a new process's first env, calibrations on disk (nominal + {size} "
                  "aberration realisations)", med, "s", spread, baseline="computing them (cache off)",
                  baseline_value=median_spread(cold)[0], ratio=rmed, ratio_spread=rspread,
                  ratio_meaning="time / the time without the cache", params={"pool": size})


def calibration(sensor: Path | None, repeats: int) -> Record:
    """What an environment pays once per process for its sensor: the nominal calibration and the default
    pool of aberration realisations (two network passes each), in the sensor's own optical model,
    against the same layers in the paper's point model."""
    from dataclasses import replace

    from odnn.sensor import PistonSensor
    from odnn.sensor_io import load_network
    from phasing_env.sensor_model import SensorModel

    from .timing import block_seconds

    network = load_network(sensor)
    point = network.clone(replace(network.config, pixels="point", subpixels=1))
    d = EnvConfig()  # the environment's own defaults
    size, rms, seed = d.aberration_pool_size, d.aberration_rms_waves, d.aberration_pool_seed

    def calibrate(net: object) -> None:
        SensorModel(PistonSensor(net)).pool(rms, size, seed)

    own, paper = [], []
    for _ in range(repeats):  # alternating, so that both see the same load
        own.append(block_seconds(lambda: calibrate(network), 1))
        paper.append(block_seconds(lambda: calibrate(point), 1))
    med, spread = median_spread(own)
    rmed, rspread = median_spread([a / b for a, b in zip(own, paper, strict=True)])
    return Record("env", f"sensor calibration at reset of the first env ({network.config.describe()}, "
                  f"nominal + {size} aberration realisations)", med, "s", spread,
                  baseline="the same layers in the point model", baseline_value=median_spread(paper)[0],
                  ratio=rmed, ratio_spread=rspread, ratio_meaning="time / point model's time",
                  params={"pool": size})
