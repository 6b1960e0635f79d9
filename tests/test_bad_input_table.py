"""Bad input, tried on purpose: a table of CLI invocations and constructor calls that must fail
clearly (CLI: one line on stderr, exit status 2, no traceback, nothing written; flags argparse
itself rejects: its usage and one error line, exit status 2; Python: ValueError/TypeError naming
the field)."""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

import phasing_env
from agents.cli import main
from odnn.evaluation import EvalConfig
from odnn.network import DiffractiveNetwork, NetworkConfig
from odnn.regions import RegionLayout
from odnn.sensor_io import save_network
from odnn.telescope import TelescopeConfig
from odnn.training import TrainConfig
from phasing_env import DisturbanceConfig, PistonEnv, PistonVectorEnv
from phasing_env.actuator import ActuatorConfig
from phasing_env.photodiodes import PhotodiodeConfig

from .phasing_env import SENSOR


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
    (["train-odnn", "--out", "s.pt", "--edge-common-weight", "-1"], "edge_common_weight"),
    (["train-odnn", "--out", "s.pt", "--crb-weight", "-1"], "crb_weight"),
    (["train-odnn", "--out", "s.pt", "--zero-point-weight", "-1"], "zero_point_weight"),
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
    (["evaluate-odnn", "--axial-shift-m", "inf"], "--axial-shift-m must be finite, got inf"),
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
    # piston psf: the other flags
    (["psf", "--piston-waves", "0.1", "0.2", "0.3"], "--piston-waves takes 1 or 2 values, got 3"),
    (["psf", "--aberration-waves", "nan"], "--aberration-waves must be >= 0 and finite, got nan"),
    (["psf", "--aberration-waves", "inf"], "--aberration-waves must be >= 0 and finite, got inf"),
    (["psf", "--seed", "-1"], "--seed must be an integer in [0, 9223372036854775807], got -1"),
    (["psf", "--seed", str(2**64)], "--seed must be an integer in [0,"),
    (["psf", "--out", "OUTDIR"], "--out must name a .png file"),
    (["psf", "--out", "UNDERFILE/psf.png"], "is a file, not a directory"),
    # piston train-odnn: the other flags
    (["train-odnn", "--out", "UNDERFILE/s.pt"], "--out UNDERFILE/s.pt cannot be created: AFILE is a file"),
    (["train-odnn", "--out", "OUTDIR.pt", "--checkpoint", "OUTDIR.pt"], "--checkpoint OUTDIR.pt is the --out file"),
    (["train-odnn", "--out", "s.pt", "--checkpoint", "TMP"], "--checkpoint TMP is a directory"),
    (["train-odnn", "--out", "s.pt", "--checkpoint", "UNDERFILE/s.ckpt"], "is a file, not a directory"),
    (["train-odnn", "--out", "OUTDIR.pt", "--resume"], "--resume: checkpoint OUTDIR.ckpt does not exist"),
    (["train-odnn", "--out", "s.pt", "--efficiency-weight", "-1"], "efficiency_weight must be >= 0"),
    (["train-odnn", "--out", "s.pt", "--efficiency-weight", "nan"], "efficiency_weight must be finite"),
    (["train-odnn", "--out", "s.pt", "--ce-temperature", "inf"], "ce_temperature must be finite"),
    (["train-odnn", "--out", "s.pt", "--lr", "inf"], "learning_rate must be finite"),
    (["train-odnn", "--out", "s.pt", "--region-radius", "-1"], "radius_px must be >= 0"),
    (["train-odnn", "--out", "s.pt", "--region-radius", "1000"], "decrease radius_px or size_px"),
    (["train-odnn", "--out", "s.pt", "--region-size", "0"], "size_px must be >= 1"),
    (["train-odnn", "--out", "s.pt", "--layer-spacing-m", "nan"], "--layer-spacing-m must be > 0 and finite, got nan"),
    (["train-odnn", "--out", "s.pt", "--layer-spacing-m", "inf"], "--layer-spacing-m must be > 0 and finite, got inf"),
    (["train-odnn", "--out", "s.pt", "--grid", "10000"], "grid_n must be an integer in [8, 8192], got 10000"),
    (["train-odnn", "--out", "s.pt", "--seed", "-1"], "--seed must be an integer in [0,"),
    (["train-odnn", "--out", "s.pt", "--eval-samples", "-1"], "--eval-samples must be 0 (skip) or >= 10, got -1"),
    (["train-odnn", "--out", "s.pt", "--eval-samples", "5"], "--eval-samples must be 0 (skip) or >= 10, got 5"),
    (["train-odnn", "--out", "s.pt", "--eval-aberrated-samples", "-3"], "--eval-aberrated-samples must be 0 (skip)"),
    (["train-odnn", "--out", "s.pt", "--device", "cuda:x"], "--device must be auto, cpu or cuda"),
    (["train-odnn", "--out", "s.pt", "--subpixels", "0"], "--subpixels must be an integer in 1..16, got 0"),
    (["train-odnn", "--out", "s.pt", "--pixels", "point", "--subpixels", "2"], "the point model samples each neuron"),
    (["train-odnn", "--out", "s.pt", "--shift-neurons", "-1"], "--shift-neurons must be >= 0 and finite"),
    (["train-odnn", "--out", "s.pt", "--gap-error-m", "nan"], "--gap-error-m must be >= 0 and finite"),
    (["train-odnn", "--out", "s.pt", "--level-error", "1.5"], "level_error must be < 1"),
    (["train-odnn", "--out", "s.pt", "--wavelength-error-m=-1e-9"], "--wavelength-error-m must be >= 0"),
    (["train-odnn", "--out", "s.pt", "--init-sensor", "no-such-sensor"], "sensor file no-such-sensor does not exist"),
    (["train-odnn", "--out", "s.pt", "--pad-factor", "0.5"], "--pad-factor must be >= 1 and finite"),
    (["train-odnn", "--out", "s.pt", "--pupil-distance-m", "nan"], "--pupil-distance-m must be >= 0 and finite"),
    # piston evaluate-odnn: the other flags
    (["evaluate-odnn", "--seed", "-1"], "--seed must be an integer in [0,"),
    (["evaluate-odnn", "--seed", str(2**64)], "--seed must be an integer in [0,"),
    (["evaluate-odnn", "--shift-layer", "-1", "--shift-neurons", "1"], "shift_layer must be >= 0"),
    (["evaluate-odnn", "--figures", "AFILE"], "--figures AFILE is an existing file, not a directory"),
    (["evaluate-odnn", "--figures", "UNDERFILE/figs"], "is a file, not a directory"),
    (["evaluate-odnn", "--json", "TMP"], "--json TMP is a directory; pass a file path"),
    (["evaluate-odnn", "--json", "UNDERFILE/m.json"], "is a file, not a directory"),
    (["evaluate-odnn", "--device", "tpu"], "--device must be auto, cpu or cuda"),
    (["evaluate-odnn", "--sensor", "no-such-sensor"], "sensor file no-such-sensor does not exist"),
    (["evaluate-odnn", "--subpixels", "0"], "--subpixels must be an integer in 1..16"),
    (["evaluate-odnn", "--pixels", "point", "--subpixels", "3"], "the point model samples each neuron once"),
    (["evaluate-odnn", "--shift-neurons", "0.5", "--pixels", "point"], "is not a multiple of 1 neuron"),
    (["evaluate-odnn", "--shift-neurons", "400"], "shift_neurons must lie in [-50.0, 50.0], got 400.0"),
    (["evaluate-odnn", "--shift-neurons", "nan"], "--shift-neurons must be finite"),
    (["evaluate-odnn", "--shift-layer", "3", "--shift-neurons", "1"], "shift_layer 3 does not exist"),
    (["evaluate-odnn", "--axial-gap", "5", "--axial-shift-m", "1e-3"], "axial_gap 5 does not exist"),
    (["evaluate-odnn", "--axial-gap", "middle", "--axial-shift-m", "1e-3"], "axial_gap must be 'all', 'out'"),
    (["evaluate-odnn", "--tilt-neurons", "1", "inf"], "--tilt-neurons must be finite"),
    (["evaluate-odnn", "--pupil-distance-m", "-0.1"], "--pupil-distance-m must be >= 0"),
    # piston export-masks
    (["export-masks", "--out", "OUTDIR", "--refractive-index", "1.0"], "--refractive-index must be a finite num"),
    (["export-masks", "--out", "OUTDIR", "--refractive-index", "0.5"], "got 0.5; pass the mask material's index"),
    (["export-masks", "--out", "OUTDIR", "--refractive-index", "-1.46"], "number > 1 (a material denser than air)"),
    (["export-masks", "--out", "OUTDIR", "--refractive-index", "nan"], "than air), got nan"),
    (["export-masks", "--out", "OUTDIR", "--refractive-index", "inf"], "than air), got inf"),
    (["export-masks", "--out", "AFILE"], "--out AFILE is an existing file, not a directory"),
    (["export-masks", "--out", "UNDERFILE/masks"], "AFILE is a file, not a directory"),
    # piston reproduce (every case fails before the reproduction starts)
    (["reproduce", "--out", "OUTDIR", "--device", "quantum"], "--device must be auto, cpu or cuda"),
    (["reproduce", "--out", "OUTDIR", "--device", "cuda:x"], "--device must be auto, cpu or cuda"),
    (["reproduce", "--out", "OUTDIR", "--device", "cuda:99"], "--device cuda"),
    (["reproduce", "--out", "OUTDIR", "--device", ""], "--device must be auto, cpu or cuda"),
    (["reproduce", "--out", "AFILE"], "--out AFILE is an existing file, not a directory"),
    (["reproduce", "--out", "UNDERFILE/report"], "AFILE is a file, not a directory"),
    (["reproduce", "--out", "OUTDIR", "--quick", "--robust-sensor", "AFILE"], "has no effect with --quick"),
    (["reproduce", "--out", "OUTDIR", "--paper-sensor", "TMP"], "is a directory; pass the .pt file"),
    # piston compare: the other flags (one cheap controller and scenario where validation comes late)
    (["compare", "--controllers", ","], "need at least one name each"),
    (["compare", "--scenarios", " , "], "need at least one name each"),
    (["compare", "--controllers", "ekf,ekf"], "--controllers names ['ekf'] more than once"),
    (["compare", "--scenarios", "static,drift,static"], "--scenarios names ['static'] more than once"),
    (["compare", "--episodes", "-1"], "--episodes must be >= 1, got -1"),
    (["compare", "--seed", "-1"], "--seed must be an integer in [0, 9223372036854775807], got -1"),
    (["compare", "--seed", str(2**63)], "--seed must be an integer in [0,"),
    (["compare", "--controllers", "ekf", "--scenarios", "static", "--flux", "nan"],
     "photon_flux must be finite, got nan"),
    (["compare", "--controllers", "ekf", "--scenarios", "static", "--flux", "inf"],
     "photon_flux must be finite, got inf"),
    (["compare", "--controllers", "ekf", "--policy", "AFILE"],
     "--policy AFILE is only used by a trained controller (ppo, sac)"),
    (["compare", "--controllers", "ppo", "--scenarios", "static", "--policy", "TMP/missing.zip"],
     "policy file TMP/missing.zip does not exist"),
    (["compare", "--controllers", "ppo", "--scenarios", "static", "--policy", "AFILE"], "has no sidecar"),
    (["compare", "--controllers", "ekf", "--scenarios", "static", "--sensor", "TMP"], "is a directory"),
    (["compare", "--rerun", "OUTDIR.txt"], "--rerun must name a .rrd file"),
    (["compare", "--rerun", "TMP"], "--rerun must name a .rrd file"),
    (["compare", "--rerun", "UNDERFILE/c.rrd"], "--rerun UNDERFILE/c.rrd cannot be created: AFILE is a file"),
    (["compare", "--rerun", "OUTDIR.rrd", "--rerun-image-every", "-1"], "--rerun-image-every must be >= 0, got -1"),
    (["compare", "--json", "TMP"], "--json TMP is a directory; pass a file path"),
    (["compare", "--json", "UNDERFILE/c.json"], "--json UNDERFILE/c.json cannot be created: AFILE is a file"),
    (["compare", "--plot", "OUTDIR.txt"], "--plot must name a .png, .pdf or .svg file"),
    (["compare", "--plot", "UNDERFILE/c.png"], "--plot UNDERFILE/c.png cannot be created: AFILE is a file"),
    # piston train-rl: the other flags
    (["train-rl", "--timesteps", "-5", "--out", "RUNDIR"], "timesteps must be >= 1, got -5"),
    (["train-rl", "--n-envs", "-1", "--out", "RUNDIR"], "n_envs must be an integer in [1, 8192], got -1"),
    (["train-rl", "--n-envs", "100000000", "--out", "RUNDIR"], "n_envs must be an integer in [1, 8192], got 100000000"),
    (["train-rl", "--seed", "-1", "--out", "RUNDIR"], "--seed must be an integer in [0, 4294967295], got -1"),
    (["train-rl", "--predictor-order", "65", "--out", "RUNDIR"],
     "predictor_order must be an integer in [0, 64], got 65"),
    (["train-rl", "--predictor-order", "8", "--predictor-frames", "1", "--out", "RUNDIR"],
     "predictor_frames must be an integer in [2, 1000000], got 1"),
    (["train-rl", "--seed", str(2**32), "--out", "RUNDIR"], "--seed must be an integer in [0, 4294967295]"),
    (["train-rl", "--flux", "nan", "--out", "RUNDIR"], "photon_flux must be finite, got nan"),
    (["train-rl", "--flux", "inf", "--out", "RUNDIR"], "photon_flux must be finite, got inf"),
    (["train-rl", "--lr", "0", "--out", "RUNDIR"], "--lr must be > 0 and finite, got 0.0"),
    (["train-rl", "--lr", "nan", "--out", "RUNDIR"], "--lr must be > 0 and finite, got nan"),
    (["train-rl", "--lr", "inf", "--out", "RUNDIR"], "--lr must be > 0 and finite, got inf"),
    (["train-rl", "--gamma", "0", "--out", "RUNDIR"], "gamma must lie in (0.0, 1.0], got 0.0"),
    (["train-rl", "--gamma", "nan", "--out", "RUNDIR"], "gamma must be finite, got nan"),
    (["train-rl", "--history-frames", "0", "--out", "RUNDIR"],
     "history_frames must be an integer in [1, 64], got 0; the policy needs at least the current frame"),
    (["train-rl", "--history-frames", "65", "--out", "RUNDIR"], "history_frames must be an integer in [1, 64], got 65"),
    (["train-rl", "--eval-every", "-1", "--out", "RUNDIR"], "eval_every must be >= 0, got -1"),
    (["train-rl", "--eval-episodes", "-1", "--out", "RUNDIR"], "eval_episodes must be >= 0, got -1"),
    (["train-rl", "--checkpoint-every", "-1", "--out", "RUNDIR"], "checkpoint_every must be >= 0, got -1"),
    (["train-rl", "--scenarios", ",", "--out", "RUNDIR"], "scenarios is empty"),
    (["train-rl", "--scenarios", "static,static", "--out", "RUNDIR"], "--scenarios names ['static'] more than once"),
    (["train-rl", "--out", "AFILE"], "--out AFILE is an existing file, not a directory"),
    (["train-rl", "--out", "UNDERFILE/run"], "--out UNDERFILE/run cannot be created: AFILE is a file"),
]
# Flags argparse itself rejects (wrong type, bad choice, missing value, a value given to a switch).
PARSE_CASES: list[tuple[list[str], str]] = [
    (["psf", "--zoom", "abc"], "argument --zoom: invalid int value: 'abc'"),
    (["psf", "--seed", "1.5"], "argument --seed: invalid int value: '1.5'"),
    (["psf", "--piston-waves"], "argument --piston-waves: expected at least one argument"),
    (["train-odnn"], "the following arguments are required: --out"),
    (["train-odnn", "--out", "s.pt", "--epochs", "abc"], "argument --epochs: invalid int value: 'abc'"),
    (["train-odnn", "--out", "s.pt", "--loss", "hinge"], "argument --loss: invalid choice: 'hinge'"),
    (["train-odnn", "--out", "s.pt", "--pixels", "hexagon"], "argument --pixels: invalid choice: 'hexagon'"),
    (["evaluate-odnn", "--shift-axis", "z"], "argument --shift-axis: invalid choice: 'z'"),
    (["train-odnn", "--out", "s.pt", "--resume=no"], "argument --resume: ignored explicit argument 'no'"),
    (["train-odnn", "--out", "s.pt", "--no-cosine=1"], "argument --no-cosine: ignored explicit argument '1'"),
    (["train-odnn", "--out", "s.pt", "--region-size", "4.5"], "argument --region-size: invalid int value: '4.5'"),
    (["evaluate-odnn", "--samples", "many"], "argument --samples: invalid int value: 'many'"),
    (["evaluate-odnn", "--axial-shift-m", "1mm"], "argument --axial-shift-m: invalid float value: '1mm'"),
    (["export-masks"], "the following arguments are required: --out"),
    (["export-masks", "--out", "OUTDIR", "--refractive-index", "glass"],
     "argument --refractive-index: invalid float value: 'glass'"),
    (["export-masks", "--out", "OUTDIR", "--sensor"], "argument --sensor: expected one argument"),
    (["reproduce", "--out"], "argument --out: expected one argument"),
    (["reproduce", "--quick=yes"], "argument --quick: ignored explicit argument 'yes'"),
    (["reproduce", "--no-progress=1"], "argument --no-progress: ignored explicit argument '1'"),
    (["reproduce", "--device"], "argument --device: expected one argument"),
    (["compare", "--episodes", "abc"], "argument --episodes: invalid int value: 'abc'"),
    (["compare", "--seed", "1.5"], "argument --seed: invalid int value: '1.5'"),
    (["compare", "--flux", "bright"], "argument --flux: invalid float value: 'bright'"),
    (["compare", "--rerun-image-every", "often"], "argument --rerun-image-every: invalid int value: 'often'"),
    (["compare", "--controllers"], "argument --controllers: expected one argument"),
    (["train-rl", "--algo", "dqn"], "argument --algo: invalid choice: 'dqn'"),
    (["train-rl", "--reward", "huge"], "argument --reward: invalid choice: 'huge'"),
    (["train-rl", "--n-envs", "2.5"], "argument --n-envs: invalid int value: '2.5'"),
    (["train-rl", "--gamma", "high"], "argument --gamma: invalid float value: 'high'"),
    (["train-rl", "--ship=yes"], "argument --ship: ignored explicit argument 'yes'"),
    (["train-rl", "--normalize-reward", "maybe"], "--normalize-reward takes true or false, got 'maybe'"),
]
FILE_FLAGS = [["evaluate-odnn", "--sensor"], ["export-masks", "--out", "OUTDIR", "--sensor"],
              ["compare", "--controllers", "ekf", "--scenarios", "static", "--episodes", "1", "--sensor"],
              ["reproduce", "--out", "OUTDIR", "--robust-sensor"], ["reproduce", "--out", "OUTDIR", "--paper-sensor"],
              ["train-rl", "--out", "RUNDIR", "--sensor"]]
#: Commands for which a valid sensor of another geometry is an error (the environment's telescope is fixed).
GEOMETRY_BOUND = ("compare", "train-rl")
FILE_KINDS = {"missing": "does not exist", "empty": "empty", "text": "corrupt, truncated",
              "truncated": "corrupt, truncated", "other_format": "not an odnn sensor file",
              "other_geometry": "geometry"}


def _placeholders(tmp_path: Path) -> dict[str, str]:
    """Placeholders of the tables: RUNDIR, OUTDIR (not there yet), AFILE (a plain file), UNDERFILE
    (a path below that file) and TMP (an existing directory)."""
    (tmp_path / "afile").write_text("a file, not a directory\n")
    return {"RUNDIR": str(tmp_path / "run"), "OUTDIR": str(tmp_path / "out"), "AFILE": str(tmp_path / "afile"),
            "UNDERFILE": str(tmp_path / "afile"), "TMP": str(tmp_path)}


def _substitute(text: str, names: dict[str, str]) -> str:
    # One pass, so that a placeholder-like word in a substituted path is left alone.
    return re.sub("|".join(names), lambda m: names[m.group()], text)


def _run(argv: list[str], tmp_path: Path, capsys: pytest.CaptureFixture) -> str:
    names = _placeholders(tmp_path)
    argv = [_substitute(a, names) for a in argv]
    before = sorted(tmp_path.iterdir())
    assert main(argv) == 2, argv
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert err.startswith(f"piston {argv[0]}: error: "), err
    assert sorted(tmp_path.iterdir()) == before, "a rejected command must not write anything"
    return err


@pytest.mark.parametrize(("argv", "message"), CLI_CASES, ids=[" ".join(a) for a, _ in CLI_CASES])
def test_cli_rejects_bad_flags(argv: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    err = _run(argv, tmp_path, capsys)
    assert _substitute(message, _placeholders(tmp_path)) in err, err


@pytest.mark.skipif(torch.cuda.is_available(), reason="CUDA is available here, so --device cuda is valid")
@pytest.mark.parametrize("command", [["reproduce", "--out", "OUTDIR"], ["evaluate-odnn"],
                                     ["train-odnn", "--out", "s.pt"]], ids=lambda c: c[0])
def test_cli_rejects_cuda_without_cuda(command: list[str], tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    err = _run([*command, "--device", "cuda"], tmp_path, capsys)
    assert "CUDA is not available; use --device cpu" in err, err


@pytest.mark.parametrize(("argv", "message"), PARSE_CASES, ids=[" ".join(a) for a, _ in PARSE_CASES])
def test_cli_parser_rejects_malformed_flags(argv: list[str], message: str, tmp_path: Path,
                                            capsys: pytest.CaptureFixture) -> None:
    argv = [_substitute(a, _placeholders(tmp_path)) for a in argv]
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2, argv
    err = capsys.readouterr().err.strip()
    assert err.startswith("usage: piston ") and "Traceback" not in err, err
    last = err.splitlines()[-1]
    assert last.startswith(f"piston {argv[0]}: error: ") and message in last, err


@pytest.mark.parametrize("kind", sorted(FILE_KINDS))
@pytest.mark.parametrize("flags", FILE_FLAGS, ids=[f[0] for f in FILE_FLAGS])
def test_cli_rejects_bad_sensor_files(flags: list[str], kind: str, bad_files: dict[str, Path], tmp_path: Path,
                                      capsys: pytest.CaptureFixture) -> None:
    if kind == "other_geometry" and flags[0] not in GEOMETRY_BOUND:
        pytest.skip("evaluating, exporting or reproducing with a valid sensor of another geometry is legitimate")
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
    assert next(iter(kwargs)).split("_")[0] in str(info.value), str(info.value)


# Piston-v0 and its vector twin: constructor keywords (gymnasium.make, PistonEnv, PistonVectorEnv,
# gymnasium.make_vec), reset options and seeds, and the fields of DisturbanceConfig.
FAST_TURBULENCE = DisturbanceConfig(turbulence_rms_m=1e-8, turbulence_coherence_time_s=1e-4)
ENV_CASES: list[tuple[str, dict, type, str]] = [
    # scenario
    ("make", {"scenario": "Static"}, ValueError, "scenario = 'Static' is not a preset: allowed ['drift', 'mixed'"),
    ("make", {"scenario": None}, TypeError, "scenario must be a preset name"),
    ("make", {"scenario": ["static"]}, TypeError, "got ['static'] of type list"),
    ("make", {"scenario": {"turbulence_rms_m": 1e-8}}, TypeError, "DisturbanceConfig(**fields)"),
    ("make", {"scenario": FAST_TURBULENCE}, ValueError,
     "turbulence_coherence_time_s must be >= 0.000229 s at frame_rate_hz = 1000.0, got 0.0001"),
    ("vector", {"num_envs": 2, "scenario": "earthquake"}, ValueError, "scenario = 'earthquake' is not a preset"),
    # photon_flux
    ("make", {"photon_flux": -1e-3}, ValueError, "photon_flux must be >= 0 photons per frame, got -0.001"),
    ("make", {"photon_flux": math.inf}, ValueError, "photon_flux must be finite, got inf"),
    ("env", {"photon_flux": math.nan}, ValueError, "photon_flux must be finite, got nan"),
    ("make", {"photon_flux": "1e5"}, TypeError, "photon_flux must be a real number, got '1e5' of type str"),
    ("make", {"photon_flux": True}, TypeError, "photon_flux must be a real number, got True of type bool"),
    ("env", {"photon_flux": [1e5]}, TypeError, "photon_flux must be a real number, got [100000.0] of type list"),
    ("vector", {"num_envs": 2, "photon_flux": -5.0}, ValueError,
     "photon_flux must be >= 0 photons per frame, got -5.0"),
    ("make_vec", {"num_envs": 2, "photon_flux": math.nan}, ValueError, "photon_flux must be finite, got nan"),
    # sensor
    ("make", {"sensor": "/nonexistent/piston.pt"}, ValueError, "sensor file /nonexistent/piston.pt does not exist"),
    ("make", {"sensor": str(Path(__file__).parent)}, ValueError, "is a directory; pass the .pt file"),
    ("make", {"sensor": [1, 2]}, TypeError, "sensor must be a sensor file path, an odnn DiffractiveNetwork"),
    ("vector", {"num_envs": 2, "sensor": 3.5}, TypeError, "got float"),
    # actuator
    ("make", {"actuator": {"max_step": 1e-8}}, TypeError, "the fields of ActuatorConfig are ['max_step_m'"),
    ("make", {"actuator": {"max_step_m": "big"}}, TypeError, "max_step_m must be a real number, got 'big'"),
    ("make", {"actuator": {"max_step_m": -6e-8}}, ValueError, "max_step_m must be > 0 m, got -6e-08"),
    ("make", {"actuator": {"latency_frames": 1.5}}, TypeError, "latency_frames must be an integer, got 1.5"),
    ("make", {"actuator": {"latency_frames": 5000}}, ValueError,
     "latency_frames must be an integer in [0, 1000], got 5000"),
    ("make", {"actuator": {"stroke_limit_m": math.nan}}, ValueError, "stroke_limit_m must be finite, got nan"),
    ("make", {"actuator": {"dac_bits": 60}}, ValueError, "dac_bits must be an integer in [2, 52], got 60"),
    ("make", {"actuator": {1: 2}}, TypeError, "keywords must be strings"),
    ("make", {"actuator": 5}, TypeError, "actuator must be a ActuatorConfig, a dict of its fields or None, got int"),
    ("env", {"actuator": PhotodiodeConfig()}, TypeError, "got PhotodiodeConfig"),
    # photodiodes
    ("make", {"photodiodes": {"qe": 0.5}}, TypeError, "the fields of PhotodiodeConfig are ['quantum_efficiency'"),
    ("make", {"photodiodes": {"quantum_efficiency": 0.0}}, ValueError,
     "quantum_efficiency must lie in (0.0, 1.0], got 0.0"),
    ("make", {"photodiodes": {"adc_bits": 2.5}}, TypeError, "adc_bits must be an integer, got 2.5"),
    ("make", {"photodiodes": {"read_noise_e": math.nan}}, ValueError, "read_noise_e must be finite, got nan"),
    ("make", {"photodiodes": {"gain_e_per_dn": -1.0}}, ValueError, "gain_e_per_dn must be > 0 e-/DN, got -1.0"),
    ("make", {"photodiodes": {"dark_current_e_per_s": "low"}}, TypeError, "dark_current_e_per_s must be a real"),
    ("make", {"photodiodes": {"photon_noise": "yes"}}, TypeError, "photon_noise must be True or False"),
    ("make", {"photodiodes": ["qe"]}, TypeError, "photodiodes must be a PhotodiodeConfig, a dict of its fields"),
    ("env", {"photodiodes": ActuatorConfig()}, TypeError, "got ActuatorConfig"),
    # frame_rate_hz
    ("make", {"frame_rate_hz": 0}, ValueError, "frame_rate_hz must be > 0 Hz, got 0"),
    ("make", {"frame_rate_hz": -1000.0}, ValueError, "frame_rate_hz must be > 0 Hz, got -1000.0"),
    ("make", {"frame_rate_hz": math.nan}, ValueError, "frame_rate_hz must be finite, got nan"),
    ("env", {"frame_rate_hz": math.inf}, ValueError, "frame_rate_hz must be finite, got inf"),
    ("make", {"frame_rate_hz": "1kHz"}, TypeError, "frame_rate_hz must be a real number, got '1kHz'"),
    ("make", {"frame_rate_hz": 1.0, "scenario": "turbulence"}, ValueError,
     "turbulence_coherence_time_s must be >= 0.229 s at frame_rate_hz = 1.0, got 0.05"),
    ("make", {"frame_rate_hz": 1.0}, ValueError,  # the mixed preset's 17 Hz line at a 1 Hz loop
     "vibration_frequencies_hz[0] must be < 0.5 Hz (the Nyquist frequency at frame_rate_hz = 1), got 17.0"),
    ("vector", {"num_envs": 2, "frame_rate_hz": -1.0}, ValueError, "frame_rate_hz must be > 0 Hz, got -1.0"),
    # aberrations
    ("make", {"aberration_rms_waves": -0.01}, ValueError,
     "aberration_rms_waves must lie in [0.0, 0.5] waves, got -0.01"),
    ("make", {"aberration_rms_waves": math.nan}, ValueError, "aberration_rms_waves must be finite, got nan"),
    ("make", {"aberration_rms_waves": math.inf}, ValueError, "aberration_rms_waves must be finite, got inf"),
    ("make", {"aberration_rms_waves": "0.05"}, TypeError, "aberration_rms_waves must be a real number"),
    ("make", {"aberration_pool_size": 2.5}, TypeError, "aberration_pool_size must be an integer, got 2.5"),
    ("make", {"aberration_pool_size": True}, TypeError, "aberration_pool_size must be an integer, got True"),
    ("make", {"aberration_pool_size": "8"}, TypeError, "aberration_pool_size must be an integer, got '8'"),
    ("make", {"aberration_pool_size": 10**6}, ValueError,
     "aberration_pool_size must be an integer in [0, 100000], got 1000000"),
    ("make", {"aberration_pool_seed": -1}, ValueError,
     "aberration_pool_seed must be an integer in [0, 9223372036854775807], got -1"),
    ("make", {"aberration_pool_seed": 2**63}, ValueError,
     f"aberration_pool_seed must be an integer in [0, {2**63 - 1}], got {2**63}"),
    ("make", {"aberration_pool_seed": 1.0}, TypeError, "aberration_pool_seed must be an integer, got 1.0"),
    # render_mode, switches, unknown keywords
    ("env", {"render_mode": "RGB_ARRAY"}, ValueError, "render_mode = 'RGB_ARRAY' is not supported"),
    ("env", {"render_mode": 1}, ValueError, "render_mode = 1 is not supported: allowed None or 'rgb_array'"),
    ("vector", {"num_envs": 2, "render_mode": "rgb"}, ValueError, "render_mode = 'rgb' is not supported"),
    ("make", {"brute_force": 1}, TypeError, "brute_force must be True or False, got 1"),
    ("make", {"terminate_on_loss_of_lock": None}, TypeError, "terminate_on_loss_of_lock must be True or False"),
    ("make", {"colour": "red"}, TypeError, "unknown environment arguments ['colour']: the fields are"),
    ("vector", {"num_envs": 2, "colour": "red"}, TypeError, "unknown environment arguments ['colour']: the fields are"),
    # num_envs and max_episode_steps of the vector environment
    ("vector", {"num_envs": 0}, ValueError, "num_envs must be an integer in [1, 10000000], got 0"),
    ("vector", {"num_envs": -3}, ValueError, "num_envs must be an integer in [1, 10000000], got -3"),
    ("vector", {"num_envs": 2.0}, TypeError, "num_envs must be an integer, got 2.0 of type float"),
    ("vector", {"num_envs": "4"}, TypeError, "num_envs must be an integer, got '4'"),
    ("vector", {"num_envs": True}, TypeError, "num_envs must be an integer, got True"),
    ("vector", {"num_envs": 10**8}, ValueError, "num_envs must be an integer in [1, 10000000], got 100000000"),
    ("make_vec", {"num_envs": 0}, ValueError, "num_envs must be an integer in [1, 10000000], got 0"),
    ("vector", {"num_envs": 2, "max_episode_steps": 0}, ValueError,
     "max_episode_steps must be an integer in [1, 4611686018427387904], got 0"),
    ("vector", {"num_envs": 2, "max_episode_steps": 1.5}, TypeError, "max_episode_steps must be an integer"),
    # reset(options=...) of both environments, and the vector environment's seeds
    ("reset", {"options": {"scenario": 5}}, TypeError, "scenario must be a preset name"),
    ("reset", {"options": {"scenario": None}}, TypeError, "scenario must be a preset name"),
    ("reset", {"options": {"scenario": FAST_TURBULENCE}}, ValueError,
     "turbulence_coherence_time_s must be >= 0.000229 s at frame_rate_hz = 1000.0, got 0.0001"),
    ("reset", {"options": {"photon_flux": math.nan}}, ValueError, "photon_flux must be finite, got nan"),
    ("reset", {"options": {"photon_flux": "high"}}, TypeError, "photon_flux must be a real number, got 'high'"),
    ("reset", {"options": {"photon_flux": True}}, TypeError, "photon_flux must be a real number, got True"),
    ("reset", {"options": {"seed": 3}}, ValueError, "unknown reset options ['seed']: allowed ['scenario', 'photon"),
    ("reset", {"options": {"Scenario": "static"}}, ValueError, "unknown reset options ['Scenario']"),
    ("reset", {"options": []}, TypeError, "options must be a dict or None, got [] of type list"),
    ("reset", {"options": "static"}, TypeError, "options must be a dict or None, got 'static'"),
    ("reset", {"options": 0}, TypeError, "options must be a dict or None, got 0 of type int"),
    ("vector_reset", {"options": {"photon_flux": math.inf}}, ValueError, "photon_flux must be finite, got inf"),
    ("vector_reset", {"options": {"scenario": "windy"}}, ValueError, "scenario = 'windy' is not a preset"),
    ("vector_reset", {"options": {"flux": 1.0}}, ValueError, "unknown reset options ['flux']"),
    ("vector_reset", {"options": ""}, TypeError, "options must be a dict or None, got ''"),
    ("vector_reset", {"seed": 1.5}, TypeError, "seed must be None, an integer >= 0 or a list of 2 of them"),
    ("vector_reset", {"seed": "ab"}, TypeError, "got 'ab' of type str"),
    ("vector_reset", {"seed": True}, TypeError, "got True of type bool"),
    ("vector_reset", {"seed": [1, 2, 3]}, ValueError, "seed lists need one seed per sub-environment (2), got 3"),
    ("vector_reset", {"seed": [0, -1]}, ValueError, "seed[1] must be an integer >= 0 or None, got -1"),
    ("vector_reset", {"seed": [0, 1.5]}, TypeError, "seed[1] must be an integer >= 0 or None, got 1.5"),
    # DisturbanceConfig fields (test_env_bad_input.py has the first few of each kind)
    ("disturbance", {"static_offset_range_m": -1e-9}, ValueError,
     "static_offset_range_m must lie in [0.0, 0.001] m, got -1e-09"),
    ("disturbance", {"static_offset_range_m": "1e-7"}, TypeError, "static_offset_range_m must be a real number"),
    ("disturbance", {"static_offset_range_m": True}, TypeError, "static_offset_range_m must be a real number, got Tr"),
    ("disturbance", {"static_offset_range_m": 1.0}, ValueError,
     "static_offset_range_m must lie in [0.0, 0.001] m, got 1.0"),
    ("disturbance", {"drift_start_range_m": -1.0}, ValueError,
     "drift_start_range_m must lie in [0.0, 0.001] m, got -1.0"),
    ("disturbance", {"drift_start_range_m": math.nan}, ValueError, "drift_start_range_m must be finite, got nan"),
    ("disturbance", {"drift_start_range_m": 0.5}, ValueError,
     "drift_start_range_m must lie in [0.0, 0.001] m, got 0.5"),
    ("disturbance", {"drift_rate_m_per_sqrt_s": -1e-9}, ValueError,
     "drift_rate_m_per_sqrt_s must lie in [0.0, 0.001] m/sqrt(s), got -1e-09"),
    ("disturbance", {"drift_rate_m_per_sqrt_s": math.inf}, ValueError,
     "drift_rate_m_per_sqrt_s must be finite, got inf"),
    ("disturbance", {"drift_rate_m_per_sqrt_s": 1e300}, ValueError,
     "drift_rate_m_per_sqrt_s must lie in [0.0, 0.001] m/sqrt(s), got 1e+300"),
    ("disturbance", {"vibration_amplitudes_m": 1e-8, "vibration_frequencies_hz": 17.0}, TypeError,
     "vibration_amplitudes_m must be a sequence of numbers, got 1e-08"),
    ("disturbance", {"vibration_amplitudes_m": "1e-8", "vibration_frequencies_hz": "1"}, TypeError,
     "vibration_amplitudes_m must be a sequence of numbers, got '1e-8'"),
    ("disturbance", {"vibration_amplitudes_m": (1e-8,), "vibration_frequencies_hz": 17.0}, TypeError,
     "vibration_frequencies_hz must be a sequence of numbers, got 17.0"),
    ("disturbance", {"vibration_amplitudes_m": (-1e-8,), "vibration_frequencies_hz": (17.0,)}, ValueError,
     "vibration_amplitudes_m[0] must lie in [0.0, 0.001] m, got -1e-08"),
    ("disturbance", {"vibration_amplitudes_m": (1e-8, math.nan), "vibration_frequencies_hz": (17.0, 53.0)}, ValueError,
     "vibration_amplitudes_m[1] must be finite, got nan"),
    ("disturbance", {"vibration_amplitudes_m": (1e-2,), "vibration_frequencies_hz": (17.0,)}, ValueError,
     "vibration_amplitudes_m[0] must lie in [0.0, 0.001] m, got 0.01"),
    ("disturbance", {"vibration_amplitudes_m": (True,), "vibration_frequencies_hz": (17.0,)}, TypeError,
     "vibration_amplitudes_m[0] must be a real number, got True"),
    ("disturbance", {"vibration_amplitudes_m": (1e-8,), "vibration_frequencies_hz": (math.inf,)}, ValueError,
     "vibration_frequencies_hz[0] must be finite, got inf"),
    ("disturbance", {"vibration_amplitudes_m": (1e-8,), "vibration_frequencies_hz": (0.0,)}, ValueError,
     "vibration_frequencies_hz[0] must be > 0 Hz, got 0.0"),
    ("disturbance", {"vibration_amplitudes_m": (1e-8,), "vibration_frequencies_hz": ("17",)}, TypeError,
     "vibration_frequencies_hz[0] must be a real number, got '17'"),
    ("disturbance", {"vibration_amplitudes_m": (1e-8, 1e-8), "vibration_frequencies_hz": (17.0,)}, ValueError,
     "vibration_amplitudes_m has 2 entries but vibration_frequencies_hz has 1"),
    ("disturbance", {"turbulence_rms_m": math.nan}, ValueError, "turbulence_rms_m must be finite, got nan"),
    ("disturbance", {"turbulence_rms_m": "0"}, TypeError, "turbulence_rms_m must be a real number, got '0'"),
    ("disturbance", {"turbulence_rms_m": 2e-3}, ValueError, "turbulence_rms_m must lie in [0.0, 0.001] m, got 0.002"),
    ("disturbance", {"turbulence_coherence_time_s": -1.0}, ValueError,
     "turbulence_coherence_time_s must be > 0 s, got -1.0"),
    ("disturbance", {"turbulence_coherence_time_s": math.inf}, ValueError,
     "turbulence_coherence_time_s must be finite, got inf"),
    ("disturbance", {"turbulence_coherence_time_s": None}, TypeError, "turbulence_coherence_time_s must be a real"),
    ("disturbance", {"wind_m": 3e-8}, TypeError, "unexpected keyword argument 'wind_m'"),
]


@pytest.fixture(scope="module")
def envs() -> dict[str, object]:
    env, venv = PistonEnv(sensor=SENSOR), PistonVectorEnv(num_envs=2, sensor=SENSOR)
    env.reset(seed=0)
    venv.reset(seed=0)
    return {"reset": env.reset, "vector_reset": venv.reset}


def _sensor(kwargs: dict) -> dict:
    return kwargs if "sensor" in kwargs else {"sensor": SENSOR, **kwargs}


BUILDERS: dict[str, Callable[..., object]] = {
    "make": lambda **kw: gym.make(phasing_env.ENV_ID, **_sensor(kw)),
    "env": lambda **kw: PistonEnv(**_sensor(kw)),
    "vector": lambda **kw: PistonVectorEnv(**_sensor(kw)),
    "make_vec": lambda **kw: gym.make_vec(phasing_env.ENV_ID, vectorization_mode="vector_entry_point", **_sensor(kw)),
    "disturbance": lambda **kw: DisturbanceConfig(**kw),
}


@pytest.mark.parametrize(("target", "kwargs", "exc", "message"), ENV_CASES,
                         ids=[f"{t}-{'-'.join(k)}-{i}" for i, (t, k, _, _) in enumerate(ENV_CASES)])
def test_environment_rejects_bad_arguments(target: str, kwargs: dict, exc: type, message: str,
                                           envs: dict[str, Callable[..., object]]) -> None:
    call = envs[target] if target in envs else BUILDERS[target]
    with pytest.raises(exc) as info:
        call(**kwargs)
    assert message in str(info.value), str(info.value)


@pytest.mark.parametrize(("target", "kwargs"), [
    ("vector_reset", {"seed": np.array([3, 4])}), ("vector_reset", {"seed": np.int64(3)}),
    ("vector_reset", {"seed": [None, 2]}), ("reset", {"options": {}}),
    ("disturbance", {"static_offset_range_m": 1e-3, "vibration_amplitudes_m": [1e-3], "vibration_frequencies_hz": [1]}),
], ids=["numpy-seeds", "numpy-int-seed", "seed-list-with-None", "empty-options", "largest-static-offset"])
def test_environment_accepts_the_edges_of_the_ranges(target: str, kwargs: dict,
                                                     envs: dict[str, Callable[..., object]]) -> None:
    (envs[target] if target in envs else BUILDERS[target])(**kwargs)


@pytest.mark.parametrize(("index", "error"), [(1.0, ValueError), (0.5, ValueError), (math.nan, ValueError),
                                             (math.inf, ValueError), ("1.5", TypeError), (True, TypeError)])
def test_export_masks_checks_the_refractive_index_before_creating_anything(index: object, error: type,
                                                                           tmp_path: Path) -> None:
    import numpy as np

    from odnn.export import check_refractive_index, export_masks

    net = DiffractiveNetwork(TelescopeConfig(grid_n=64), NetworkConfig(pad_factor=6.0,
                             regions=RegionLayout(size_px=4, radius_px=13)), torch.Generator().manual_seed(0))
    with pytest.raises(error, match="refractive_index"):
        export_masks(net, tmp_path / "masks", refractive_index=index)
    assert not (tmp_path / "masks").exists()
    assert check_refractive_index(np.float32(1.46)) == pytest.approx(1.46)  # any real number type is fine


def test_policy_feature_config_states_the_allowed_history_range() -> None:
    from agents.features import FeatureConfig

    with pytest.raises(ValueError, match=r"history_frames must be an integer in \[1, 64\], got 65"):
        FeatureConfig(history_frames=65)
    with pytest.raises(ValueError, match=r"action_frames must be an integer in \[0, 64\], got -1"):
        FeatureConfig(action_frames=-1)


@pytest.mark.parametrize("seed", [b"ab", np.array(3), np.array([[1, 2]]), "12"])
def test_vector_env_rejects_seeds_that_are_not_integers_or_lists_of_them(seed: object) -> None:
    from phasing_env import PistonVectorEnv

    venv = PistonVectorEnv(num_envs=2)
    with pytest.raises((TypeError, ValueError), match="seed"):
        venv.reset(seed=seed)
