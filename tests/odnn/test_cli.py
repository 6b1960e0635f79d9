"""The optics and sensor commands of ``piston``, end to end on tiny settings."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from agents.cli import main


def test_version_from_the_console_script() -> None:
    out = subprocess.run([sys.executable, "-m", "agents.cli", "--version"], capture_output=True, text=True,
                         check=True)
    assert out.stdout.startswith("piston ")


def test_psf_writes_a_png(tmp_path: Path) -> None:
    out = tmp_path / "psf.png"
    assert main(["psf", "--piston-waves", "0.25", "--aberration-waves", "0.05", "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(("argv", "message"), [
    (["psf", "--piston-waves", "1", "2", "3"], "--piston-waves takes 1 or 2 values"),
    (["psf", "--aberration-waves", "-1"], "--aberration-waves must be >= 0"),
    (["psf", "--out", "x.jpg"], "must name a .png"),
    (["evaluate-odnn", "--sensor", "/nonexistent/s.pt"], "does not exist"),
    (["evaluate-odnn", "--samples", "3"], "samples must be >= 10"),
    (["evaluate-odnn", "--device", "tpu"], "--device must be auto, cpu or cuda"),
    (["train-odnn", "--out", "x.txt"], "--out must end in .pt"),
    (["train-odnn", "--out", "x.pt", "--grid", "8"], "--grid must be >= 32"),
    (["train-odnn", "--out", "x.pt", "--epochs", "0"], "epochs must be >= 1"),
    (["train-odnn", "--out", "x.pt", "--resume", "--checkpoint", "/nonexistent.ckpt"], "does not exist"),
    (["train-odnn", "--out", "x.pt", "--aberration-rms-uniform"], "aberration_rms_uniform needs aberration_waves > 0"),
    (["fit-gains", "--out", "x.txt"], "--out must end in .pt"),
    (["fit-gains", "--out", "x.pt", "--eval-samples", "5"], "--eval-samples must be 0 (no evaluation) or at least 10"),
    (["fit-gains", "--sensor", "/nonexistent/s.pt", "--out", "x.pt"], "does not exist"),
    (["fit-gains", "--out", "x.pt", "--aberration-waves", "0.7"], "--aberration-waves must be at most 0.5"),
    (["fit-gains", "--out", "x.pt", "--aberration-waves", "-0.1"], "--aberration-waves"),
    (["fit-gains", "--out", "x.pt", "--aberration-waves", "0.05", "--realisations", "0"],
     "--realisations must be at least 1"),
    (["train-odnn", "--out", "x.pt", "--second-wavelength-m", "640e-9"], "needs the layers' material"),
    (["train-odnn", "--out", "x.pt", "--material", "glass"], "material 'glass' has no dispersion data"),
    (["train-odnn", "--out", "x.pt", "--material", "fused_silica", "--second-wavelength-m", "1500e-9"],
     "synthetic wavelength of only 1.67 waves"),
    (["train-odnn", "--out", "x.pt", "--material", "fused_silica", "--second-wavelength-m", "600e-9"],
     "equals the telescope's wavelength"),
    (["evaluate-odnn", "--fringe-samples", "100"], "reads one band; the --fringe-* options"),
])
def test_user_errors_print_one_line_and_exit_2(argv: list[str], message: str, capsys: pytest.CaptureFixture) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err
    assert len(err.splitlines()) == 1 and "Traceback" not in err


@pytest.fixture(scope="module")
def tiny_sensor(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sensor") / "tiny.pt"
    argv = ["train-odnn", "--out", str(out), "--grid", "64", "--epochs", "1", "--samples-per-subrange", "20",
            "--eval-samples", "100", "--no-progress", "--device", "cpu", "--shift-neurons", "0.5",
            "--gap-error-m", "1e-3", "--image-motion-neurons", "0.1", "--level-error", "0.02",
            "--phase-noise-rad", "0.02", "--wavelength-error-m", "1e-9", "--aberration-waves", "0.05",
            "--aberration-groups", "2"]
    assert main(argv) == 0
    assert out.with_suffix(".ckpt").exists()
    return out


def test_train_gains_writes_the_trained_gains(tmp_path: Path) -> None:
    from odnn.sensor_io import load_network, sensor_metadata

    out = tmp_path / "gains.pt"
    assert main(["train-odnn", "--out", str(out), "--grid", "64", "--epochs", "1", "--samples-per-subrange", "20",
                 "--eval-samples", "0", "--eval-aberrated-samples", "0", "--no-progress", "--device", "cpu",
                 "--train-gains", "--gain-lr", "0.01"]) == 0
    gains = load_network(out).config.regions.gains
    assert len(gains) == 10 and math.prod(gains) == pytest.approx(1.0) and len(set(gains)) > 1
    assert sensor_metadata(out)["training"]["train_config"]["train_gains"] is True


def test_train_then_evaluate_then_export(tiny_sensor: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    report = tmp_path / "eval.json"
    figures = tmp_path / "figs"
    argv = ["evaluate-odnn", "--sensor", str(tiny_sensor), "--samples", "100", "--aberration-waves", "0.05",
            "--shift-neurons", "0.5", "--shift-layer", "0", "--shift-axis", "x", "--axial-shift-m", "0.001",
            "--axial-gap", "out", "--tilt-neurons", "0.25", "0", "--rezero", "--figures", str(figures),
            "--json", str(report)]
    assert main(argv) == 0
    metrics = json.loads(report.read_text())
    for key in ("accuracy", "rmse_waves", "mae_waves", "rmse_wrapped_waves", "continuous_rmse_waves",
                "confusion_matrix", "light_on_regions", "modulation_mean", "crb_ratio", "piston_bias_waves",
                "accuracy_rezeroed", "accuracy_raw", "accuracy_equal_gains", "accuracy_in_place",
                "region_gains_in_place"):
        assert key in metrics
    assert "accuracy_in_place_per_bench" not in metrics  # aberration drawn per piston: no benches to calibrate
    assert sum(map(sum, metrics["confusion_matrix"])) == 100
    assert metrics["config"]["pixels"] == "square" and metrics["config"]["subpixels"] == 2  # the file's model
    assert metrics["crb_ratio"] >= 1  # no sensor beats the ideal two-beam measurement
    assert {row["photons"] for row in metrics["photon_noise"]} >= {1e4, 1e5, 1e6}
    # image motion of +0.25 neuron and layer 1 moved by +0.5 along the baseline: predicted bias -0.0625 waves
    assert metrics["piston_bias_waves"] == pytest.approx(-0.0625, abs=0.03)
    point = tmp_path / "point.json"
    assert main(["evaluate-odnn", "--sensor", str(tiny_sensor), "--samples", "100", "--pixels", "point",
                 "--json", str(point)]) == 0
    assert json.loads(point.read_text())["config"]["pixels"] == "point"
    assert {p.name for p in figures.iterdir()} >= {"confusion.png", "energy_fractions.png", "output_plane.png",
                                                    "layers.png", "photon_noise.png"}
    masks = tmp_path / "masks"
    assert main(["export-masks", "--sensor", str(tiny_sensor), "--out", str(masks)]) == 0
    meta = json.loads((masks / "masks.json").read_text())
    assert meta["phase_levels"] == 8
    assert meta["depth_per_level_m"] == pytest.approx(600e-9 / (8 * 0.46))


def test_evaluate_prints_what_the_aberrations_do_to_each_bench(tiny_sensor: Path, tmp_path: Path,
                                                               capsys: pytest.CaptureFixture) -> None:
    report = tmp_path / "aberrated.json"
    assert main(["evaluate-odnn", "--sensor", str(tiny_sensor), "--samples", "100", "--aberration-waves", "0.05",
                 "--pistons-per-aberration", "10", "--json", str(report)]) == 0
    out = capsys.readouterr().out
    metrics = json.loads(report.read_text())
    assert metrics["lock_bias_realisations"] == 10
    assert "decision edges moved by the aberrations" in out
    line = next(x for x in out.splitlines() if x.startswith("gains calibrated in place on each aberrated bench"))
    assert f"accuracy {metrics['accuracy_in_place_per_bench']:.4f}" in line
    assert f"re-zeroed by the bench's common edge shift ({metrics['edge_common_in_place_rms_waves']:.2e}" in line
    for key in ("accuracy_in_place_per_bench_ci", "accuracy_in_place_per_bench_rezeroed_ci"):
        low, high = metrics[key]
        assert 0 <= low <= metrics[key[:-3]] <= high <= 1


@pytest.mark.slow
def test_reproduce_quick_writes_the_report(tmp_path: Path) -> None:
    out = tmp_path / "repro"
    assert main(["reproduce", "--quick", "--out", str(out), "--no-progress", "--device", "cpu"]) == 0
    report = (out / "README.md").read_text()
    assert "| accuracy, no aberration | 97 % |" in report
    assert "gaps +1.25 mm" in report and "Cramer-Rao" in report
    assert "decision edges moved by 0.05 waves" in report and "calibrated in place on each bench" in report
    assert "Convergence in the pixel sampling m" in report and "robust sensor, physical pixels" in report
    results = json.loads((out / "results.json").read_text())
    assert results["quick"] is True and set(results["axial_point_model"]) == {"0.04", "0.08"}
    assert set(results["columns"]) == {"paper_point", "paper_pixels", "robust_pixels"}
    for key in results["columns"]:
        assert set(results[key]["shift"]) == {"1x", "1y", "2x", "2y", "3x", "3y"}
        assert set(results[key]["gap"]) == {"1", "2", "out", "all"}
    # layer 1 shifted one neuron along the baseline reads as a quarter-wave piston in the point model
    assert abs(results["paper_point"]["shift"]["1x"]["piston_bias_waves"]) == pytest.approx(0.25, rel=0.2)
    for name in ("confusion.png", "energy_fractions.png", "output_plane.png", "layers.png", "photon_noise.png"):
        assert (out / name).stat().st_size > 0


def test_fit_gains_writes_a_sensor_with_its_gains(tiny_sensor: Path, tmp_path: Path,
                                                 capsys: pytest.CaptureFixture) -> None:
    from odnn.readout import gain_accuracy
    from odnn.sensor_io import load_sensor, read_sensor_file, sensor_metadata

    out = tmp_path / "gains.pt"
    assert main(["fit-gains", "--sensor", str(tiny_sensor), "--out", str(out), "--eval-samples", "200",
                 "--eval-aberrated-samples", "0", "--device", "cpu"]) == 0
    summary = json.loads(capsys.readouterr().out)
    original, fitted = load_sensor(tiny_sensor), load_sensor(out)
    assert original.network.config.regions.gains is None
    assert "gains" not in read_sensor_file(tiny_sensor)["network"]["regions"]  # equal gains are not written
    gains = fitted.network.config.regions.gains
    assert len(gains) == 10 and math.prod(gains) == pytest.approx(1.0)
    torch.testing.assert_close(fitted.network.phase, original.network.phase)  # the layers are unchanged
    assert fitted.network.config.pixels == original.network.config.pixels
    assert summary["grid_accuracy"] > summary["grid_accuracy_equal_gains"]  # a one-epoch sensor's edges are off
    assert gain_accuracy(fitted.calibrate(), gains) == pytest.approx(summary["grid_accuracy"])
    meta = sensor_metadata(out)
    record = meta["training"]["region_gains"]
    assert record["command"].startswith(f"piston fit-gains --sensor {tiny_sensor}")
    assert record["source"]["sha256"] == read_sensor_file(tiny_sensor)["sha256"]
    assert meta["training"]["command"] == sensor_metadata(tiny_sensor)["training"]["command"]
    evaluation = meta["metrics"]["evaluation"]
    assert evaluation["region_gains"] == pytest.approx(list(gains))
    assert "evaluation_aberrated_0.05" not in meta["metrics"]
    assert main(["fit-gains", "--sensor", str(out), "--out", str(out)]) == 2  # never overwrites its input
    assert "is the sensor being read" in capsys.readouterr().err


def test_fit_gains_over_aberration_realisations_fits_the_design_and_each_row_alike(
        tiny_sensor: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """With ``--aberration-waves`` the gains are those of :func:`fit_region_gains` on the design's row and the
    realisations' rows, drawn on the recorded seed."""
    from odnn.readout import fit_region_gains
    from odnn.sensor import PistonSensor, SensorResponse
    from odnn.sensor_io import load_network, sensor_metadata

    out = tmp_path / "gains_aberrated.pt"
    assert main(["fit-gains", "--sensor", str(tiny_sensor), "--out", str(out), "--eval-samples", "0",
                 "--eval-aberrated-samples", "0", "--aberration-waves", "0.05", "--realisations", "6",
                 "--aberration-seed", "5", "--device", "cpu"]) == 0
    capsys.readouterr()
    piston = PistonSensor(load_network(tiny_sensor))
    aberrations = piston.telescope.random_aberrations(6, 0.05, torch.Generator().manual_seed(5))
    parts = [piston.calibrate()] + [piston.calibrate(aberrations[i:i + 1]) for i in range(6)]
    rows = SensorResponse(*(torch.cat([getattr(r, k).reshape(-1, 10) for r in parts]) for k in ("a", "b", "c")))
    expected = fit_region_gains(rows)
    assert load_network(out).config.regions.gains == pytest.approx(expected, rel=1e-6)
    record = sensor_metadata(out)["training"]["region_gains"]
    assert "6 realisations of 0.05 waves RMS aberration (seed 5)" in record["fitted_on"]
    assert record["fitted_rows_accuracy"] >= record["fitted_rows_accuracy_equal_gains"]  # never worse on its rows


def test_training_records_the_command_as_typed(tiny_sensor: Path) -> None:
    from odnn.sensor_io import sensor_metadata

    command = sensor_metadata(tiny_sensor)["training"]["command"]
    assert command.startswith(f"piston train-odnn --out {tiny_sensor} --grid 64")


def test_a_sensor_trained_with_the_lens_phase_keeps_its_telescope(tmp_path: Path) -> None:
    from odnn.sensor_io import load_sensor

    out = tmp_path / "lens.pt"
    assert main(["train-odnn", "--out", str(out), "--grid", "64", "--epochs", "1", "--samples-per-subrange", "20",
                 "--eval-samples", "20", "--pupil-distance-m", "0", "--pixels", "point", "--no-progress",
                 "--device", "cpu"]) == 0
    telescope = load_sensor(out).network.telescope
    assert telescope.pupil_distance_m == 0.0  # so every later reading adds the lens phase


def test_a_two_wavelength_sensor_trains_and_evaluates_its_fringe_order(tmp_path: Path,
                                                                      capsys: pytest.CaptureFixture) -> None:
    from odnn.sensor_io import load_sensor, sensor_metadata

    out = tmp_path / "dual.pt"
    assert main(["train-odnn", "--out", str(out), "--grid", "64", "--epochs", "1", "--samples-per-subrange", "20",
                 "--eval-samples", "100", "--eval-aberrated-samples", "0", "--no-progress", "--device", "cpu",
                 "--pixels", "point", "--material", "fused_silica", "--second-wavelength-m", "560e-9"]) == 0
    assert load_sensor(out).wavelengths_m == (600e-9, 560e-9)
    metrics = sensor_metadata(out)["metrics"]
    assert len(metrics["history"][0]["test_accuracy_no_aberration_bands"]) == 2
    assert metrics["two_wavelength"]["wavelengths_m"] == [600e-9, 560e-9]
    capsys.readouterr()
    assert main(["evaluate-odnn", "--sensor", str(out), "--samples", "100", "--fringe-samples", "200",
                 "--fringe-photons", "0", "--fringe-aberration-waves", "0", "--device", "cpu",
                 "--json", str(tmp_path / "m.json")]) == 0
    text = capsys.readouterr().out
    assert "fringe-order errors 0 of 200" in text and "560 nm: accuracy" in text
    assert json.loads((tmp_path / "m.json").read_text())["two_wavelength"]["fringe_order_errors"] == 0
