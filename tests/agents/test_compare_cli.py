"""``piston compare`` end to end on a small setting: table, JSON of the documented shape, plot, rerun."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from agents.cli import main
from agents.evaluation import METRIC_KEYS
from agents.rerun_logger import read_recording

SENSOR = os.environ.get("PISTON_TEST_SENSOR")  # unset: the shipped sensor (CI)
SENSOR_ARGS = ["--sensor", SENSOR] if SENSOR else []


def test_compare_end_to_end(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out_json, out_png, out_rrd = tmp_path / "c.json", tmp_path / "c.png", tmp_path / "c.rrd"
    controllers, scenarios = ["bang-bang", "ekf", "ppo"], ["static", "vibration"]
    status = main(["compare", "--controllers", ",".join(controllers), "--scenarios", ",".join(scenarios),
                   "--episodes", "1", "--seed", "3", "--flux", "5e4", "--json", str(out_json), "--plot", str(out_png),
                   "--rerun", str(out_rrd), "--rerun-image-every", "500", *SENSOR_ARGS])
    assert status == 0
    printed = capsys.readouterr().out
    assert "scenario static" in printed and "scenario vibration" in printed and "ekf" in printed
    doc = json.loads(out_json.read_text())
    assert set(doc["results"]) == set(controllers)
    for c in controllers:
        assert set(doc["results"][c]) == set(scenarios)
        for s in scenarios:
            cell = doc["results"][c][s]
            assert tuple(cell) == METRIC_KEYS
            assert cell["residual_rms_nm"] == pytest.approx(cell["residual_rms_waves"] * 600.0)
            assert 0 <= cell["strehl_mean"] <= 1 and 0 <= cell["locked_fraction"] <= 1
            assert isinstance(cell["loss_of_lock_events"], int)
    assert doc["settings"]["photon_flux"] == 5e4 and doc["settings"]["seed"] == 3
    assert doc["results"]["ekf"]["static"]["residual_rms_waves"] < doc["results"]["bang-bang"]["static"][
        "residual_rms_waves"]
    assert out_png.stat().st_size > 10_000
    counts = read_recording(out_rrd)
    assert counts["/ekf/vibration/piston/residual"] == 1001  # one episode, reset frame included
    assert counts["/ppo/static/output_plane/intensity"] == 3  # frames 0, 500 and 1000


@pytest.mark.parametrize(("args", "message"), [
    (["--controllers", "nope"], "unknown"),
    (["--scenarios", "windy"], "not a preset"),
    (["--episodes", "0"], "--episodes"),
    (["--rerun", "x.txt"], ".rrd"),
])
def test_compare_user_errors_exit_2(args: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["compare", *args, *SENSOR_ARGS]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
