"""Sensor design studies (``piston sweep sensors``): the grid file, the checks before anything runs,
the rows of serial and Ray runs (the same), resume, and the command line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from agents.cli import build_parser, main
from agents.sensor_sweep import SensorGrid, run_sensor_sweep

#: Two tiny designs: 64 x 64 neurons, one epoch, square pixels at m = 1 (seconds each).
GRID_TOML = """
[base]
grid = 64
epochs = 1
samples-per-subrange = 20
pixels = "square"
subpixels = 1

[grid]
efficiency_weight = [0.1, 0.3]

[evaluate]
samples = 100
aberrated_samples = 40
seed = 5
"""

GRID_YAML = """
base:
  grid: 64
  epochs: 1
  samples-per-subrange: 20
  pixels: square
  subpixels: 1
grid:
  efficiency_weight: [0.1, 0.3]
evaluate:
  samples: 100
  aberrated_samples: 40
  seed: 5
"""


def _grid(tmp_path: Path, text: str = GRID_TOML, name: str = "grid.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _numbers(rows: list[dict]) -> list[dict]:
    """The rows without what depends on where and how fast they ran."""
    return [{k: v for k, v in r.items() if k not in ("training_seconds", "command")} for r in rows]


def test_toml_and_yaml_grids_are_the_same_study(tmp_path: Path) -> None:
    toml = SensorGrid.from_file(_grid(tmp_path))
    yaml = SensorGrid.from_file(_grid(tmp_path, GRID_YAML, "grid.yaml"))
    assert toml == yaml
    designs = toml.designs()
    assert [d.name for d in designs] == ["efficiency_weight=0.1", "efficiency_weight=0.3"]
    argv = designs[1].argv(tmp_path)
    assert argv[:5] == ["train-odnn", "--out", str(tmp_path / "designs" / designs[1].name / "sensor.pt"),
                        "--checkpoint", str(tmp_path / "designs" / designs[1].name / "sensor.ckpt")]
    assert argv[-4:] == ["--efficiency-weight", "0.3", "--device", "auto"]
    assert "--samples-per-subrange" in argv and "20" in argv


@pytest.mark.parametrize(("text", "message"), [
    ("[base]\nepochs = 1\n", "the grid is empty"),
    ("[grid]\nefficiency_weight = []\n", "grid axis efficiency_weight is empty"),
    ("[grid]\nefficiency_weight = [0.1, 0.1]\n", "lists a value more than once"),
    ("[grid]\nout = ['a.pt']\n", "out is set by the study"),
    ("[base]\ndevice = 'cpu'\n[grid]\nepochs = [1, 2]\n", "device is set by the study"),
    ("[base]\nepochs = 1\n[grid]\nepochs = [1, 2]\n", "both in [base] and in [grid]"),
    ("[grids]\nepochs = [1, 2]\n", "unknown sections ['grids']"),
    ("[grid]\nepochs = [1, 2]\n[evaluate]\nsamples = 5\n", "samples must be"),
    ("[grid]\nepochs = [1, 2\n", "does not parse"),
    ("[grid]\nlearning_rat = [0.1, 0.2]\n", "design learning_rat=0.1: train-odnn unrecognized arguments"),
    ("[grid]\nepochs = ['many', 2]\n", "invalid int value: 'many'"),
])
def test_a_bad_grid_is_refused_in_one_line_before_anything_runs(tmp_path: Path, text: str, message: str) -> None:
    out = tmp_path / "study"
    with pytest.raises(ValueError) as info:
        grid = SensorGrid.from_file(_grid(tmp_path, text))
        run_sensor_sweep(grid, out, build_parser(), backend="serial")
    assert message in str(info.value) and len(str(info.value).splitlines()) == 1
    assert not out.exists()


def test_serial_and_ray_studies_give_the_same_rows_and_resume_retrains_nothing(tmp_path: Path) -> None:
    grid = SensorGrid.from_file(_grid(tmp_path), device="cpu")
    serial = run_sensor_sweep(grid, tmp_path / "serial", build_parser(), backend="serial")
    on_ray = run_sensor_sweep(grid, tmp_path / "ray", build_parser(), backend="ray", num_cpus=2)
    assert serial.ran == on_ray.ran == 2
    assert _numbers(serial.rows) == _numbers(on_ray.rows)
    row = serial.rows[0]
    assert row["design"] == "efficiency_weight=0.1" and row["efficiency_weight"] == 0.1
    for key in ("accuracy_clean", "accuracy_clean_in_place", "accuracy_aberrated", "accuracy_shift", "accuracy_gaps",
                "light_on_regions", "crb_ratio"):
        assert isinstance(row[key], float), key
    assert row["accuracy_clean_in_place"] >= row["accuracy_clean"] - 0.05  # gains set on its own bench
    assert row["training_seconds"] > 0
    doc = json.loads((tmp_path / "serial" / "designs.json").read_text())
    best = max(serial.rows, key=lambda r: r["score"])
    assert doc["best"]["design"] == best["design"] and doc["best"]["command"].startswith("piston train-odnn --out")
    assert (tmp_path / "serial" / "designs.csv").read_text().splitlines()[0].startswith("design,efficiency_weight,")
    # resumed: nothing to run; with the table gone, the trained sensor files are read, not retrained
    assert run_sensor_sweep(grid, tmp_path / "serial", build_parser(), backend="serial", resume=True).ran == 0
    (tmp_path / "serial" / "designs.json").unlink()
    again = run_sensor_sweep(grid, tmp_path / "serial", build_parser(), backend="serial", resume=True)
    assert again.ran == 2 and _numbers(again.rows) == _numbers(serial.rows)
    assert [r["training_seconds"] for r in again.rows] == [r["training_seconds"] for r in serial.rows]
    with pytest.raises(ValueError, match="exists; pass --resume"):
        run_sensor_sweep(grid, tmp_path / "serial", build_parser(), backend="serial")
    other = SensorGrid.from_file(_grid(tmp_path, GRID_TOML.replace("seed = 5", "seed = 6"), "other.toml"), device="cpu")
    with pytest.raises(ValueError, match="other shared flags or evaluation"):
        run_sensor_sweep(other, tmp_path / "serial", build_parser(), backend="serial", resume=True)


def test_the_command_line_runs_a_study(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    grid = _grid(tmp_path, GRID_TOML.replace("[0.1, 0.3]", "[0.2]"))
    out = tmp_path / "cli"
    assert main(["sweep", "sensors", "--grid", str(grid), "--out", str(out), "--no-ray", "--device", "cpu"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["designs_run"] == 1 and summary["best"] == "efficiency_weight=0.2"
    assert json.loads((out / "designs.json").read_text())["command"].startswith("piston sweep sensors --grid")
    assert main(["sweep", "sensors", "--grid", str(tmp_path / "missing.toml"), "--out", str(out)]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["sweep", "sensors", "--grid", str(grid), "--no-ray", "--num-cpus", "2"]) == 2
