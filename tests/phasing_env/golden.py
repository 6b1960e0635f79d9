"""Golden trajectories: digests of a few thousand seeded steps of every preset, single and vector.

They pin the environment's behaviour across refactors: the same seeds and actions must give the
same trajectories bit for bit. ``python -m tests.phasing_env.golden`` rewrites
``golden_trajectories.json`` beside this file (do that only for a deliberate change of behaviour,
and say so in the commit).

A digest hashes the exact bytes of every observation, reward, termination, truncation, residual and
photon count. The nominal calibration of the sensor comes from FFTs whose last bits depend on the
machine's FFT and vector units, so the file also records a fingerprint of that calibration and of
numpy's vectorised functions: on a machine with the same fingerprint the digests must match
exactly; on another, the trajectories' sums must agree to ``SUM_RTOL`` (one photoelectron's flip
of a floor over the whole run stays far inside it, a behaviour change does not).
"""

from __future__ import annotations

import hashlib
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import phasing_env
from phasing_env import PistonVectorEnv

PATH = Path(__file__).with_name("golden_trajectories.json")
#: Relative agreement of the trajectories' sums on a machine whose calibration differs in its last bits.
SUM_RTOL = 1e-6
SINGLE_STEPS = 2500  # crosses two truncations at 1000 steps
VECTOR_STEPS = 1200
ACTION_SEED = 2026

#: name -> (vector envs or 0 for a single env, keyword arguments of the environment).
CASES: dict[str, tuple[int, dict[str, Any]]] = {
    **{f"single-{p}": (0, {"scenario": p}) for p in phasing_env.PRESETS},
    **{f"vector3-{p}": (3, {"scenario": p}) for p in phasing_env.PRESETS},
    "vector20-mixed": (20, {"scenario": "mixed"}),  # above the precomputed-block size
    "single-dim-light": (0, {"scenario": "mixed", "photon_flux": 40.0}),  # exact Poisson draws
    "vector3-dim-light": (3, {"scenario": "turbulence", "photon_flux": 40.0}),
    "single-hardware": (0, {"scenario": "drift", "observe_command": False, "terminate_on_loss_of_lock": True,
                            "actuator": {"latency_frames": 2, "lag_time_constant_s": 4e-4, "dac_bits": 12},
                            "photodiodes": {"gain_e_per_dn": 2.5, "read_noise_e": 1.5}}),
    "vector3-hardware": (3, {"scenario": "static", "observe_command": False, "terminate_on_loss_of_lock": True,
                             "actuator": {"latency_frames": 1, "lag_time_constant_s": 1e-3, "dac_bits": 10},
                             "photodiodes": {"photon_noise": False, "read_noise_e": 0.0}}),
    "single-fresh-aberrations": (0, {"scenario": "vibration", "aberration_pool_size": 0}),
}


def _actions(shape: tuple[int, ...]) -> np.ndarray:
    """Bounded pseudo-random actions (a few outside [-1, 1] to exercise the clip)."""
    return np.random.default_rng(ACTION_SEED).uniform(-1.1, 1.1, shape).astype(np.float32)


class _Digest:
    def __init__(self) -> None:
        self.hash = hashlib.sha256()
        self.sums: dict[str, float] = {}

    def add(self, **arrays: Any) -> None:
        for name, value in arrays.items():
            arr = np.ascontiguousarray(np.asarray(value))
            self.hash.update(name.encode())
            self.hash.update(arr.tobytes())
            self.sums[name] = self.sums.get(name, 0.0) + float(np.abs(arr.astype(np.float64)).sum())


def _single(kwargs: dict[str, Any], seed: int) -> _Digest:
    env = gym.make("Piston-v0", **kwargs)
    d = _Digest()
    obs, info = env.reset(seed=seed)
    d.add(obs=obs, residual=info["residual_m"], counts=info["photon_counts"])
    for a in _actions((SINGLE_STEPS, 1)):
        obs, reward, term, trunc, info = env.step(a)
        d.add(obs=obs, reward=reward, term=term, trunc=trunc, residual=info["residual_m"],
              counts=info["photon_counts"], actuator=info["actuator_m"])
        if term or trunc:
            obs, info = env.reset()
            d.add(obs=obs, residual=info["residual_m"])
    return d


def _vector(n: int, kwargs: dict[str, Any], seed: int) -> _Digest:
    env = PistonVectorEnv(num_envs=n, max_episode_steps=500, **kwargs)
    d = _Digest()
    obs, info = env.reset(seed=seed)
    d.add(obs=obs, residual=info["residual_m"], counts=info["photon_counts"])
    for a in _actions((VECTOR_STEPS, n, 1)):
        obs, reward, term, trunc, info = env.step(a)
        d.add(obs=obs, reward=reward, term=term, trunc=trunc, residual=info["residual_m"],
              counts=info["photon_counts"], actuator=info["actuator_m"])
    return d


def run_case(name: str) -> dict[str, Any]:
    """Digest and sums of one case."""
    n, kwargs = CASES[name]
    d = _single(kwargs, 11) if n == 0 else _vector(n, kwargs, 11)
    return {"sha256": d.hash.hexdigest(), "sums": d.sums}


def calibration_fingerprint() -> str:
    """Hash of what decides the last bits of a trajectory on this machine: the default sensor's
    nominal calibration (torch FFTs) and numpy's vectorised transcendental functions in float64 and
    float32 (their SIMD paths differ between CPUs), with the library versions."""
    cal = gym.make("Piston-v0").unwrapped.calibration
    h = hashlib.sha256(f"numpy {np.__version__}".encode())
    for arr in (cal.a, cal.b, cal.c):
        h.update(np.ascontiguousarray(arr, dtype=np.float64).tobytes())
    x = np.random.default_rng(0).uniform(-20.0, 20.0, 4099)
    for dtype in (np.float64, np.float32):
        v = x.astype(dtype)
        for f in (np.sin, np.cos, np.exp, np.log1p, np.sqrt):
            h.update(f(np.abs(v) if f in (np.log1p, np.sqrt) else v / 4).tobytes())
    return h.hexdigest()


def record(path: Path = PATH, log: Callable[[str], None] = print) -> None:
    """Write every case's digest (atomically)."""
    out = {"calibration_fingerprint": calibration_fingerprint(), "cases": {}}
    for name in CASES:
        out["cases"][name] = run_case(name)
        log(f"{name}: {out['cases'][name]['sha256'][:16]}")
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(out, indent=1, sort_keys=True) + "\n")
    tmp.replace(path)


if __name__ == "__main__":
    record()
    sys.exit(0)
