"""The environment's trajectories are pinned: every preset, single and vector, dim light, actuator
and photodiode hardware, fresh aberrations (see :mod:`tests.phasing_env.golden`)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from .golden import CASES, PATH, SUM_RTOL, calibration_fingerprint, run_case

RECORDED = json.loads(PATH.read_text())


@pytest.fixture(scope="module")
def same_machine() -> bool:
    """Whether this machine computes the recorded calibration bit for bit."""
    return calibration_fingerprint() == RECORDED["calibration_fingerprint"]


def test_every_case_is_recorded() -> None:
    assert sorted(RECORDED["cases"]) == sorted(CASES)


@pytest.mark.parametrize("name", sorted(CASES))
def test_trajectory_matches_the_recording(name: str, same_machine: bool) -> None:
    got, want = run_case(name), RECORDED["cases"][name]
    if same_machine:
        assert got["sha256"] == want["sha256"], f"{name}: the trajectory changed bit for bit"
    assert sorted(got["sums"]) == sorted(want["sums"])
    for key, value in want["sums"].items():
        assert np.isclose(got["sums"][key], value, rtol=SUM_RTOL, atol=0.0), (name, key, got["sums"][key], value)
