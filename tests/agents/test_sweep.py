"""Sweeps (``agents.sweep``, ``piston sweep compare``): Ray and the serial path give the same rows,
a resumed sweep computes only what is missing, bad grids fail before any task."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest

from agents.sweep import ROW_KEYS, SweepConfig, run_cell, run_sweep

SENSOR = os.environ.get("PISTON_TEST_SENSOR") or None  # None: the shipped sensor (CI)

GRID = SweepConfig(controllers=("bang-bang", "integrator"), scenarios=("drift",), flux=(1e3, 1e5), episodes=2,
                   sensor=SENSOR, aberration_pool_size=1)  # one realisation: each Ray worker calibrates it fast


def test_a_cell_holds_common_random_numbers_and_its_statistics() -> None:
    cell = GRID.cells()[1]
    rows = run_cell(cell, GRID)
    assert [r["controller"] for r in rows] == ["bang-bang", "integrator"] and set(rows[0]) == set(ROW_KEYS)
    for r in rows:
        assert len(r["episode_rms_waves"]) == 2 and r["episode_stderr_rms_waves"] > 0
        assert min(r["episode_rms_waves"]) <= r["residual_rms_waves"] <= max(r["episode_rms_waves"])
    again = run_cell(cell, GRID)
    assert [r["episode_rms_waves"] for r in again] == [r["episode_rms_waves"] for r in rows]  # seeded


@pytest.mark.slow
def test_ray_and_serial_give_the_same_rows_and_a_resume_runs_only_what_is_missing(tmp_path: Path) -> None:
    serial = run_sweep(GRID, tmp_path / "serial", backend="serial")
    ray = run_sweep(GRID, tmp_path / "ray", backend="ray", num_cpus=2)
    strip = [{k: v for k, v in r.items() if k != "seconds"} for r in serial.rows]
    assert strip == [{k: v for k, v in r.items() if k != "seconds"} for r in ray.rows]
    assert len(serial.rows) == 4 and serial.ran == ray.ran == 2
    doc = json.loads((tmp_path / "ray" / "sweep.json").read_text())
    assert doc["format"] == "piston-sweep/1" and len(doc["rows"]) == 4
    assert (tmp_path / "ray" / "sweep.csv").read_text().splitlines()[0] == ",".join(ROW_KEYS)
    # a killed sweep: only the first cell made it to the output; resuming runs the other one
    doc["rows"] = doc["rows"][:2]
    (tmp_path / "ray" / "sweep.json").write_text(json.dumps(doc))
    resumed = run_sweep(GRID, tmp_path / "ray", backend="serial", resume=True)
    assert resumed.ran == 1 and [{k: v for k, v in r.items() if k != "seconds"} for r in resumed.rows] == strip
    assert run_sweep(GRID, tmp_path / "ray", backend="serial", resume=True).ran == 0
    other = SweepConfig(controllers=GRID.controllers, scenarios=("drift",), flux=GRID.flux, episodes=3, sensor=SENSOR,
                        aberration_pool_size=1)
    with pytest.raises(ValueError, match="resume with the same episodes"):
        run_sweep(other, tmp_path / "ray", backend="serial", resume=True)


def test_the_true_sensors_errors_are_an_axis(tmp_path: Path) -> None:
    gaps = '{"gap_errors_m": [0.00125, 0.00125, 0]}'
    grid = SweepConfig(controllers=("integrator",), scenarios=("static",), sensor_errors=("", gaps), episodes=1,
                       sensor=SENSOR, aberration_pool_size=1)
    assert grid.swept == ("sensor_errors",) and grid.sensor_errors == ("", gaps)  # canonical JSON
    rows = run_sweep(grid, tmp_path, backend="serial").rows
    assert [r["sensor_errors"] for r in rows] == ["", gaps]
    assert rows[0]["residual_rms_waves"] != rows[1]["residual_rms_waves"]  # the long gaps change the readings
    assert (tmp_path / "sweep.csv").read_text().splitlines()[2].startswith('static,100000.0,1.0,1000.0,"{""gap')


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"flux": ()}, "flux is empty"),
    ({"flux": (1e3, 1e3)}, r"flux names \[1000.0\] more than once"),
    ({"scale": (0.0,)}, "scale must hold finite numbers > 0"),
    ({"scenarios": ("calm",)}, "is not a preset"),
    ({"controllers": ("pid",)}, "unknown controller 'pid'"),
    ({"policy": "p.zip"}, "only read by a trained controller"),
    ({"sensor_errors": ("{bad",)}, "is not JSON"),
    ({"sensor_errors": ('{"tilt": 1}',)}, "unexpected keyword argument 'tilt'"),
    ({"sensor_errors": ("", " ")}, r"sensor_errors names \[''\] more than once"),
])
def test_bad_grids_are_refused(kwargs: dict, message: str) -> None:
    fields = {"controllers": ("integrator",), **kwargs}
    with pytest.raises(ValueError, match=message):
        SweepConfig(**fields)


def _sweep(args: list[str], capsys: pytest.CaptureFixture[str]) -> subprocess.CompletedProcess:
    """``piston sweep compare ARGS`` in this process."""
    from agents.cli import main

    argv = ["sweep", "compare", *args, *(["--sensor", SENSOR] if SENSOR else [])]
    capsys.readouterr()
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse
        code = exc.code
    out = capsys.readouterr()
    return subprocess.CompletedProcess(argv, code, out.out, out.err)


@pytest.mark.parametrize(("args", "message"), [
    (["--controllers", "integrator", "--flux"], "expected at least one argument"),
    (["--controllers", "integrator", "--flux", "1e3", "1e3"], "more than once"),
    (["--controllers", "integrator", "--axis", "wind"], "unrecognized arguments"),
    (["--controllers", "integrator", "--address", "ray://127.0.0.1:9"], "unreachable"),
    (["--controllers", "integrator", "--sensor-errors", "none", '{"gap_errors": [0, 0, 0]}'],
     "--sensor-errors fields must be among"),
])
def test_sweep_bad_input_exits_2_before_any_task(args: list[str], message: str, tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    done = _sweep([*args, "--out", str(tmp_path / "s")], capsys)
    assert done.returncode == 2 and message in done.stderr, done.stderr[-1500:]
    assert not (tmp_path / "s" / "sweep.json").exists()


@pytest.mark.slow
def test_sweep_command_writes_the_table_and_the_figure(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    done = _sweep(["--controllers", "integrator,bang-bang", "--scenarios", "static", "--flux", "1e4", "1e6",
                   "--episodes", "2", "--no-ray", "--aberration-pool-size", "1", "--out", str(tmp_path / "s"),
                   "--plot"], capsys)
    assert done.returncode == 0, done.stderr[-2000:]
    assert (tmp_path / "s" / "sweep.png").is_file() and (tmp_path / "s" / "sweep.csv").is_file()
    doc = json.loads((tmp_path / "s" / "sweep.json").read_text())
    assert doc["command"].startswith("piston sweep compare") and len(doc["rows"]) == 4
