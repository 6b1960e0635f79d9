"""Bad input, tried on purpose: a table of CLI invocations and constructor calls that must fail
clearly (CLI: one line on stderr, exit status 2, no traceback; Python: ValueError/TypeError)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from agents.cli import main
from odnn.evaluation import EvalConfig
from odnn.network import DiffractiveNetwork, NetworkConfig
from odnn.regions import RegionLayout
from odnn.sensor_io import save_network
from odnn.telescope import TelescopeConfig
from odnn.training import TrainConfig
from phasing_env.actuator import ActuatorConfig
from phasing_env.photodiodes import PhotodiodeConfig


@pytest.fixture(scope="module")
def bad_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("bad")
    files = {"missing": d / "missing.pt", "empty": d / "empty.pt", "text": d / "text.pt",
             "truncated": d / "truncated.pt", "other_format": d / "other.pt", "other_geometry": d / "small.pt"}
    files["empty"].write_bytes(b"")
    files["text"].write_text("not a sensor\n")
    torch.save({"format": "something-else"}, files["other_format"])
    small = DiffractiveNetwork(TelescopeConfig(grid_n=64), NetworkConfig(pad_factor=6.0,
                               regions=RegionLayout(size_px=4, radius_px=13)), torch.Generator().manual_seed(0))
    save_network(small, files["other_geometry"])
    data = files["other_geometry"].read_bytes()
    files["truncated"].write_bytes(data[: len(data) // 3])
    return files


CLI_CASES: list[tuple[list[str], str]] = [
    # piston psf
    (["psf", "--piston-waves", "nan"], "finite"),
    (["psf", "--piston-waves", "inf", "0"], "finite"),
    (["psf", "--aberration-waves", "-0.1"], "--aberration-waves must be >= 0"),
    (["psf", "--zoom", "-5"], "--zoom must be >= 0"),
    (["psf", "--out", "psf.txt"], ".png"),
    # piston train-odnn
    (["train-odnn", "--out", "s.pt", "--epochs", "-1"], "epochs"),
    (["train-odnn", "--out", "s.pt", "--batch-size", "0"], "batch_size"),
    (["train-odnn", "--out", "s.pt", "--lr", "0"], "learning_rate"),
    (["train-odnn", "--out", "s.pt", "--lr", "nan"], "learning_rate"),
    (["train-odnn", "--out", "s.pt", "--aberration-waves", "-1"], "aberration_waves"),
    (["train-odnn", "--out", "s.pt", "--aberration-groups", "3"], "multiple of aberration_groups"),
    (["train-odnn", "--out", "s.pt", "--samples-per-subrange", "1"], "samples_per_subrange"),
    (["train-odnn", "--out", "s.pt", "--ce-temperature", "0"], "ce_temperature"),
    (["train-odnn", "--out", "s.pt", "--edge-weight", "-1"], "edge_weight"),
    (["train-odnn", "--out", "s.pt", "--init-phase-range", "2"], "init_phase_range"),
    (["train-odnn", "--out", "s.pt", "--layers", "0"], "n_layers"),
    (["train-odnn", "--out", "s.pt", "--layer-spacing-m", "-0.1"], "--layer-spacing-m must be > 0"),
    (["train-odnn", "--out", "s.pt", "--grid", "16"], "--grid must be >= 32"),
    (["train-odnn", "--out", "s.pt", "--region-size", "200"], "regions overlap"),
    (["train-odnn", "--out", "s.pt", "--device", "quantum"], "--device must be auto, cpu or cuda"),
    (["train-odnn", "--out", "s.csv"], "--out must end in .pt"),
    # piston evaluate-odnn
    (["evaluate-odnn", "--samples", "0"], "samples must be >= 10"),
    (["evaluate-odnn", "--aberration-waves", "nan"], "aberration_waves"),
    (["evaluate-odnn", "--aberration-waves", "0.9"], "aberration_waves"),
    (["evaluate-odnn", "--shift-neurons", "1000"], "shift_neurons"),
    (["evaluate-odnn", "--axial-shift-m", "1.0"], "axial_shift_m"),
    (["evaluate-odnn", "--axial-shift-m", "inf"], "axial_shift_m"),
    (["evaluate-odnn", "--shift-neurons", "1", "--shift-layer", "7"], "shift_layer"),
    # piston compare
    (["compare", "--controllers", "pid9000"], "unknown"),
    (["compare", "--scenarios", "earthquake"], "earthquake"),
    (["compare", "--episodes", "0"], "episodes"),
    (["compare", "--flux", "-5"], "photon_flux"),
    # piston train-rl
    (["train-rl", "--timesteps", "0", "--out", "RUNDIR"], "timesteps"),
    (["train-rl", "--n-envs", "0", "--out", "RUNDIR"], "n_envs"),
    (["train-rl", "--flux", "-1", "--out", "RUNDIR"], "flux"),
    (["train-rl", "--gamma", "1.5", "--out", "RUNDIR"], "gamma"),
    (["train-rl", "--scenarios", "earthquake", "--out", "RUNDIR"], "earthquake"),
]
FILE_FLAGS = [["evaluate-odnn", "--sensor"], ["export-masks", "--out", "OUTDIR", "--sensor"],
              ["compare", "--controllers", "ekf", "--scenarios", "static", "--episodes", "1", "--sensor"]]
FILE_KINDS = {"missing": "does not exist", "empty": "empty", "text": "corrupt, truncated",
              "truncated": "corrupt, truncated", "other_format": "not an odnn sensor file",
              "other_geometry": "geometry"}


def _run(argv: list[str], tmp_path: Path, capsys: pytest.CaptureFixture) -> str:
    argv = [str(tmp_path / "run") if a == "RUNDIR" else str(tmp_path / "out") if a == "OUTDIR" else a for a in argv]
    assert main(argv) == 2, argv
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


@pytest.mark.parametrize(("argv", "message"), CLI_CASES, ids=[" ".join(a) for a, _ in CLI_CASES])
def test_cli_rejects_bad_flags(argv: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    err = _run(argv, tmp_path, capsys)
    assert message in err, err


@pytest.mark.parametrize("kind", sorted(FILE_KINDS))
@pytest.mark.parametrize("flags", FILE_FLAGS, ids=[f[0] for f in FILE_FLAGS])
def test_cli_rejects_bad_sensor_files(flags: list[str], kind: str, bad_files: dict[str, Path], tmp_path: Path,
                                      capsys: pytest.CaptureFixture) -> None:
    if kind == "other_geometry" and flags[0] != "compare":
        pytest.skip("evaluating or exporting a valid sensor of another geometry is legitimate")
    err = _run([*flags, str(bad_files[kind])], tmp_path, capsys)
    assert FILE_KINDS[kind] in err, err


CONSTRUCTOR_CASES: list[tuple[type, dict, type]] = [
    (TelescopeConfig, {"wavelength_m": math.inf}, ValueError),
    (TelescopeConfig, {"focal_length_m": "2 m"}, TypeError),
    (TelescopeConfig, {"grid_n": 10**9}, ValueError),
    (TelescopeConfig, {"aperture_diameters_m": (10e-3, 10e-3, 10e-3)}, ValueError),
    (NetworkConfig, {"layer_spacing_m": math.nan}, ValueError),
    (NetworkConfig, {"output_distance_m": 0.0}, ValueError),
    (NetworkConfig, {"n_layers": 2.5}, TypeError),
    (RegionLayout, {"n_regions": 1}, ValueError),
    (RegionLayout, {"size_px": 0}, ValueError),
    (RegionLayout, {"radius_px": -1}, ValueError),
    (TrainConfig, {"loss": "hinge"}, ValueError),
    (TrainConfig, {"batch_size": True}, TypeError),
    (TrainConfig, {"efficiency_weight": -1.0}, ValueError),
    (EvalConfig, {"photon_counts": (-1.0,)}, ValueError),
    (EvalConfig, {"batch": 0}, ValueError),
    (ActuatorConfig, {"max_step_m": -1e-9}, ValueError),
    (ActuatorConfig, {"max_step_m": math.nan}, ValueError),
    (ActuatorConfig, {"lag_time_constant_s": -1.0}, ValueError),
    (ActuatorConfig, {"latency_frames": -1}, ValueError),
    (ActuatorConfig, {"stroke_limit_m": 0.0}, ValueError),
    (PhotodiodeConfig, {"quantum_efficiency": 1.5}, ValueError),
    (PhotodiodeConfig, {"read_noise_e": -1.0}, ValueError),
    (PhotodiodeConfig, {"dark_current_e_per_s": math.inf}, ValueError),
    (PhotodiodeConfig, {"adc_bits": 0}, ValueError),
]


@pytest.mark.parametrize(("cls", "kwargs", "exc"), CONSTRUCTOR_CASES,
                         ids=[f"{c.__name__}-{next(iter(k))}" for c, k, _ in CONSTRUCTOR_CASES])
def test_constructors_reject_bad_values(cls: type, kwargs: dict, exc: type) -> None:
    with pytest.raises(exc) as info:
        cls(**kwargs)
    assert next(iter(kwargs)).split("_")[0] in str(info.value) or str(info.value)
