"""Compute time per step of every controller, against the environment step it drives; the UKF's
vectorised filter against filterpy's stock one; ``piston compare`` in worker processes against one."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import gymnasium as gym

import phasing_env
from agents.evaluation import rollout
from agents.registry import CONTROLLER_NAMES, make

from .timing import Record, median_spread, paired


def run(sensor: Path | None, steps: int, repeats: int, log: Callable[[Record], None], compare_episodes: int = 0,
        compare_repeats: int = 1) -> list[Record]:
    """:func:`predict_times`, :func:`ukf_filter` and (``compare_episodes > 0``) :func:`compare_workers`."""
    records = predict_times(sensor, steps, repeats, log)
    records.append(ukf_filter(sensor, repeats))
    log(records[-1])
    if compare_episodes:
        records.append(compare_workers(sensor, compare_episodes, compare_repeats))
        log(records[-1])
    return records


def predict_times(sensor: Path | None, steps: int, repeats: int, log: Callable[[Record], None]) -> list[Record]:
    """``predict`` time of each controller on the ``mixed`` preset (single-threaded torch for the policy)."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        env = gym.make(phasing_env.ENV_ID, scenario="mixed", sensor=sensor, max_episode_steps=steps)
        records = []
        for name in CONTROLLER_NAMES:
            controller = make(name, env)
            episodes = [rollout(controller, env, seed=r) for r in range(repeats)]
            rows = [(float(ep.compute_s.mean()), float(ep.env_step_s.mean())) for ep in episodes]
            med, spread = median_spread([r[0] for r in rows], 1e6)
            ratios = [p / s for p, s in rows]
            rmed, rspread = median_spread(ratios)
            rec = Record("controllers", f"{name} predict", med, "us/step", spread, baseline="Piston-v0 step",
                         baseline_value=median_spread([r[1] for r in rows], 1e6)[0], ratio=rmed,
                         ratio_spread=rspread, ratio_meaning="predict time / env step time",
                         params={"steps": steps})
            records.append(rec)
            log(rec)
        return records
    finally:
        torch.set_num_threads(threads)


def ukf_filter(sensor: Path | None, repeats: int, calls: int = 300) -> Record:
    """One UKF frame (predict, then update with ten readings) on the ``mixed`` preset's oracle model:
    :class:`agents.kalman.LinearProcessUKF` (sigma points as arrays) against filterpy's
    ``UnscentedKalmanFilter`` (a Python loop over them), the same filter (tested), alternating blocks."""
    import numpy as np
    from filterpy.kalman import UnscentedKalmanFilter

    from agents.kalman import LinearProcessUKF, UKFController, sigma_points

    env = gym.make(phasing_env.ENV_ID, scenario="mixed", sensor=sensor)
    controller = UKFController(env, disturbance="scenario")
    model, response = controller.model, controller.response
    obs, _ = env.reset(seed=0)
    x0, p0 = controller._initial_state(obs[:controller.plant.n_regions])
    k = controller.plant.n_regions

    fast = LinearProcessUKF(model.F, response.hx_points, dim_z=k, points=sigma_points(model.n))
    stock = UnscentedKalmanFilter(dim_x=model.n, dim_z=k, dt=1.0, hx=response.hx, fx=lambda x, dt: model.F @ x,
                                  points=sigma_points(model.n))
    readings = np.asarray(obs[:k], dtype=np.float64)

    def frame(f: UnscentedKalmanFilter) -> None:  # the same frame again from the same state
        f.x, f.P = x0.ravel().copy(), p0.copy()
        f.predict()
        f.R = np.diag(controller.plant.observation_variance(response.hx(f.x, 0.0, 0.0)))
        f.update(readings, m0=0.0, m1=0.0)

    for f in (fast, stock):
        f.Q = model.Q
    fast_s, stock_s, ratios = paired(lambda: frame(fast), lambda: frame(stock), calls, calls, repeats)
    med, spread = median_spread(fast_s, 1e6)
    rmed, rspread = median_spread([1 / r for r in ratios])
    env.close()
    return Record("controllers", "ukf filter frame, vectorised sigma points", med, "us/frame", spread,
                  baseline="filterpy UnscentedKalmanFilter", baseline_value=median_spread(stock_s, 1e6)[0],
                  ratio=rmed, ratio_spread=rspread, ratio_meaning="filterpy's time / the vectorised filter's",
                  params={"states": model.n, "readings": k, "calls": calls})


def compare_workers(sensor: Path | None, episodes: int, repeats: int) -> Record:
    """``agents.compare`` with its default controllers and scenarios (``episodes`` each) in worker processes
    (every CPU this process may use) against one process, alternating, each run from the start (the workers'
    start-up included). The results are the same (tested); only the wall time differs."""
    from agents.comparison import available_cpus, compare

    workers = available_cpus()

    def run_with(n: int) -> None:
        compare(episodes=episodes, seed=0, sensor=sensor, workers=n)

    parallel_s, serial_s, ratios = paired(lambda: run_with(workers), lambda: run_with(1), 1, 1, repeats)
    med, spread = median_spread(parallel_s)
    rmed, rspread = median_spread([1 / r for r in ratios])
    return Record("controllers", f"piston compare, {workers} worker processes", med, "s", spread,
                  baseline="one process", baseline_value=median_spread(serial_s)[0], ratio=rmed, ratio_spread=rspread,
                  ratio_meaning="one process's time / the workers' (speed-up)",
                  params={"episodes": episodes, "workers": workers})
