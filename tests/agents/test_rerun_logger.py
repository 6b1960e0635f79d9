"""The rerun wrapper writes an .rrd headlessly that rerun's own reader reads back with every
entity and the right number of frames."""

from __future__ import annotations

import os
from pathlib import Path

import gymnasium as gym
import pytest
from rerun.chunk import RrdReader

import agents
import phasing_env
from agents.rerun_logger import RerunLogger, read_recording

SENSOR = os.environ.get("PISTON_TEST_SENSOR") or None  # None: the shipped sensor (CI)


def test_recording_round_trips(tmp_path: Path) -> None:
    path = tmp_path / "loop.rrd"
    steps, episodes, image_every = 60, 2, 25
    env = gym.make(phasing_env.ENV_ID, scenario="drift", sensor=SENSOR, max_episode_steps=steps)
    controller = agents.make("ekf", env)
    logger = RerunLogger(env, path=path, prefix="ekf/drift", image_every=image_every, controller=controller)
    for ep in agents.rollouts(controller, logger, episodes=episodes, seed=0):
        assert ep.residual_waves.size == steps
    assert not path.exists()  # written to a temporary sibling until closed
    logger.close()
    assert path.is_file()
    assert not list(tmp_path.glob(".*.tmp"))

    reader = RrdReader(path)
    assert len(reader.recordings()) == 1 and len(reader.blueprints()) == 1
    counts = read_recording(path)
    frames = episodes * (steps + 1)  # reset frames included
    root = "/ekf/drift"
    for name in ("piston/disturbance", "piston/command", "piston/residual", "readings"):
        assert counts[f"{root}/{name}"] == frames, name
    assert counts[f"{root}/reward"] == episodes * steps
    assert counts[f"{root}/piston/estimate"] == episodes * steps  # one estimate behind every action
    assert counts[f"{root}/output_plane/intensity"] == episodes * (steps // image_every + 1)
    assert f"{root}/output_plane/regions" in counts  # static boxes
    assert counts[f"{root}/episode"] == 2 * episodes  # a start and an end line per episode
    # Every frame is stamped on both timelines, the step numbers run on across episodes.
    steps_seen = set()
    for chunk in reader.stream():
        if chunk.entity_path == f"{root}/piston/residual":
            assert {"step", "sim_time"} <= set(chunk.timeline_names)
            steps_seen.update(chunk.to_record_batch().column("step").to_pylist())
    assert steps_seen == set(range(frames))


def test_logger_needs_a_destination() -> None:
    env = gym.make(phasing_env.ENV_ID, scenario="static", sensor=SENSOR)
    with pytest.raises(ValueError, match="path="):
        RerunLogger(env)
    with pytest.raises(ValueError, match="image_every"):
        RerunLogger(env, path="x.rrd", image_every=-1)
