"""Where a closed loop holds the piston on an aberrated bench: a loop on the calibrated least-squares
phase holds it at minus the bench's zero-point error (:func:`odnn.readout.lock_bias_waves`), and
``scripts/loop_floor.py`` reports each episode's offset as the loop makes it, beside that floor."""

from __future__ import annotations

import importlib.util
import os
import re
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import phasing_env  # noqa: F401  (registers Piston-v0)
from agents import registry
from agents.evaluation import rollout

SENSOR = os.environ.get("PISTON_TEST_SENSOR") or None  # None: the shipped sensor (CI)
SKIP = 200  # frames of acquisition left out, as the script's default


def _script():
    path = Path(__file__).resolve().parents[2] / "scripts" / "loop_floor.py"
    spec = importlib.util.spec_from_file_location("loop_floor", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_a_loop_on_the_fitted_phase_holds_minus_the_zero_point_error_of_its_bench() -> None:
    env = gym.make("Piston-v0", sensor=SENSOR, scenario="static")
    errors = _script().zero_point_errors(env)
    controller = registry.make("integrator", env, readout="fit")
    seen = []
    for seed in range(3):
        residual = rollout(controller, env, seed=seed).residual_waves[SKIP:]
        k = env.unwrapped.kernel.aberration_index.item(0)
        seen.append(k)
        # photon noise averages to ~0.1 mwaves over 800 frames; the offsets are mwaves
        assert residual.mean() == pytest.approx(-errors[k], abs=5e-4)
    assert np.abs(errors[seen]).max() > 1e-3  # the benches met do hold the piston off zero


def test_the_script_reports_each_episode_as_the_loop_makes_it(capsys: pytest.CaptureFixture[str]) -> None:
    script = _script()
    sensor = SENSOR or "robust"
    assert script.main(["--sensors", sensor, "--controllers", "integrator", "--scenario", "static",
                        "--episodes", "2"]) == 0
    out = capsys.readouterr().out
    pool = [int(v) for v in re.search(r"pool realisation \[([^\]]*)\]", out).group(1).split(",")]
    offsets = [float(v) for v in re.search(r"offset \(mwaves\) +\[([^\]]*)\]", out).group(1).split(",")]
    floors = [float(v) for v in re.search(r"zero-point error \(mwaves\) \[([^\]]*)\]", out).group(1).split(",")]
    env = gym.make("Piston-v0", sensor=SENSOR, scenario="static")
    controller = registry.make("integrator", env)
    for seed in range(2):
        residual = rollout(controller, env, seed=seed).residual_waves[SKIP:]
        assert env.unwrapped.kernel.aberration_index.item(0) == pool[seed]
        assert residual.mean() * 1e3 == pytest.approx(offsets[seed], abs=0.006)  # printed to 0.01
    errors = script.zero_point_errors(env)
    assert floors == pytest.approx([round(-errors[k] * 1e3, 2) for k in pool])


@pytest.mark.parametrize("argv", [["--episodes", "0"], ["--skip", "1000"], ["--controller-options", "{readout}"],
                                  ["--controller-options", '{"integrator": 1}'],
                                  ["--controller-options", '{"integratr": {}}']])
def test_the_script_refuses_bad_arguments(argv: list[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        _script().main(argv)
    assert exc.value.code == 2
