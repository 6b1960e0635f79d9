"""Crash safety and soak: SIGKILL during training, then --resume; 10 million vector-env steps."""

from __future__ import annotations

import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

import phasing_env
from odnn.sensor_io import load_network
from odnn.training import load_checkpoint
from phasing_env import PistonVectorEnv

TRAIN = ["-m", "agents.cli", "train-odnn", "--grid", "64", "--epochs", "4", "--samples-per-subrange", "100",
         "--batch-size", "16", "--eval-samples", "0", "--no-progress", "--device", "cpu", "--seed", "3",
         "--pixels", "square", "--subpixels", "1"]  # physical pixels on the cheapest grid: this is about checkpoints


@pytest.mark.slow
def test_sigkill_mid_epoch_then_resume_loses_at_most_one_epoch(tmp_path: Path) -> None:
    ref = tmp_path / "ref.pt"
    subprocess.run([sys.executable, *TRAIN, "--out", str(ref)], check=True, capture_output=True)
    out, ckpt = tmp_path / "run.pt", tmp_path / "run.ckpt"
    proc = subprocess.Popen([sys.executable, *TRAIN, "--out", str(out), "--checkpoint", str(ckpt)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    # Wait for the first epoch's checkpoint, then kill during the second epoch.
    deadline = time.monotonic() + 300
    while not ckpt.exists():
        assert proc.poll() is None, "training ended before writing a checkpoint"
        assert time.monotonic() < deadline
        time.sleep(0.05)
    time.sleep(0.3)
    assert proc.poll() is None, "training finished before it could be killed; lengthen the run"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not out.exists()
    state = load_checkpoint(ckpt)  # not corrupt: the checkpoint is replaced atomically
    done = state["epoch"] + 1
    assert 1 <= done <= 4
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")], "temporary files left behind"
    resumed = subprocess.run([sys.executable, *TRAIN, "--out", str(out), "--checkpoint", str(ckpt), "--resume"],
                             check=True, capture_output=True, text=True)
    assert resumed.returncode == 0
    # Resuming from the last checkpoint reproduces the uninterrupted run exactly: at most the
    # killed epoch was lost, and it was redone identically.
    assert torch.equal(load_network(out).level_maps(), load_network(ref).level_maps())
    assert load_checkpoint(ckpt)["epoch"] == 3


def _rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        pages = int(fh.read().split()[1])
    return pages * resource.getpagesize() / 2**20


@pytest.mark.slow
def test_soak_ten_million_vector_env_steps_across_presets() -> None:
    """10 M env-steps (2048 envs x 1000 steps x 5 presets): never NaN or inf, memory growth < 10 MB."""
    n, steps = 2048, 1000
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1.2, 1.2, size=(64, n, 1)).astype(np.float32)
    grown = []
    for k, scenario in enumerate(sorted(phasing_env.PRESETS)):
        env = PistonVectorEnv(num_envs=n, scenario=scenario, max_episode_steps=250)
        obs, _ = env.reset(seed=k)
        for t in range(20):  # warm-up: allocate every buffer once before measuring
            env.step(actions[t % 64])
        start = _rss_mb()
        for t in range(steps - 20):
            obs, reward, _, _, info = env.step(actions[t % 64])  # the vector env autoresets
            if t % 97 == 0:
                assert np.isfinite(obs).all() and np.isfinite(reward).all()
                assert np.isfinite(info["residual_m"]).all() and np.isfinite(info["photon_counts"]).all()
                assert ((reward >= 0) & (reward <= 1)).all()
        assert np.isfinite(obs).all()
        grown.append(_rss_mb() - start)
        env.close()
    assert max(grown) < 10.0, grown
    assert len(grown) * n * steps >= 10_000_000
