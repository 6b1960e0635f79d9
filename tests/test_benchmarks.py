"""``piston bench``: the contenders compute the same optics, the report round-trips, bad input fails
clearly. No timing is asserted."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from agents.cli import main
from agents.registry import CONTROLLER_NAMES
from benchmarks import SECTIONS
from benchmarks.optics import PerSample, TorchOptics, paper_network
from benchmarks.report import markdown, read_json
from benchmarks.timing import Record
from odnn.telescope import Telescope


def test_per_sample_and_torchoptics_compute_the_paper_network_like_the_float64_reference() -> None:
    pytest.importorskip("torchoptics")
    net = paper_network(200, torch.device("cpu"))
    tel32 = Telescope(net.telescope)
    tel64 = Telescope(net.telescope, dtype=torch.complex128)
    pistons = torch.tensor([[0.0, 1.7e-7], [-2.2e-7, 0.4e-7]], dtype=torch.float64)
    phases = net.layer_phases().detach()
    with torch.no_grad():
        reference = net(tel64.focal_field(pistons)).abs() ** 2
        ours = net(tel32.focal_field(pistons)).abs() ** 2
        straight = PerSample(net, phases)(tel32.focal_field(pistons)).abs() ** 2
        library = TorchOptics(net, phases, torch.float64)(tel64.focal_field(pistons)).abs() ** 2

    def rel(x: torch.Tensor) -> float:
        return ((x.double() - reference).norm() / reference.norm()).item()

    # An independent textbook implementation and a public library agree with odnn's float64 pass.
    assert rel(library) < 1e-6
    assert rel(straight) < 1e-5
    assert rel(ours) < 1e-5
    # The light is where the network sends it: a wrong geometry (e.g. an extra hop) would be far off.
    assert rel(reference.roll(3, dims=-1)) > 0.1


def test_bench_writes_json_and_markdown_and_regenerates_the_markdown(tmp_path: Path) -> None:
    js, md, md2 = tmp_path / "bench.json", tmp_path / "PERFORMANCE.md", tmp_path / "again.md"
    assert main(["bench", "--quick", "--sections", "controllers,rl", "--json", str(js), "--markdown", str(md)]) == 0
    report = read_json(js)
    assert report["sections"] == ["controllers", "rl"] and report["quick"]
    names = [r["name"] for r in report["records"]]
    # --quick leaves out the piston compare timing (minutes)
    assert names == [f"{n} predict" for n in CONTROLLER_NAMES] + ["ukf filter frame, vectorised sigma points",
                                                                  "SB3 PPO training, phasing_env.sb3 adapter"]
    assert report["records"][-1]["ratio"] > 0 and report["records"][-1]["params"] == {"envs": 8, "timesteps": 4096}
    # where each run's time goes: the clocks saw the envs step and PPO update on both sides
    shares = report["records"][-1]["extra"]
    dummy_env = shares["DummyVecEnv run: share in the envs' step_wait"]
    dummy_train = shares["DummyVecEnv run: share in PPO's train()"]
    for value in (dummy_env, dummy_train, shares["adapter run: share in step_wait"],
                  shares["adapter run: share in train()"]):
        assert 0 < value < 1
    assert dummy_env + dummy_train < 1 and shares["adapter run: share in step_wait"] < dummy_env
    bound = next(v for k, v in shares.items() if k.startswith("speed-up bound"))
    assert bound == pytest.approx(1 / (1 - dummy_env))
    for r in report["records"][:-2]:
        assert r["value"] > 0 and r["spread"][0] <= r["value"] <= r["spread"][1]
        assert r["ratio"] > 0 and r["baseline"] == "Piston-v0 step"
    ukf = report["records"][-2]
    assert ukf["ratio"] > 0 and ukf["baseline"] == "filterpy UnscentedKalmanFilter" and ukf["unit"] == "us/frame"
    text = md.read_text()
    assert "## Controllers" in text and "## RL training" in text and report["machine"]["cpu"] in text
    assert all(f"| {n} |" in text for n in CONTROLLER_NAMES)
    assert "| ukf filter frame, vectorised sigma points |" in text
    assert "Where the time goes" in text and "- speed-up bound of an environment that costs nothing" in text
    assert main(["bench", "--from-json", str(js), "--markdown", str(md2)]) == 0
    assert md2.read_text() == text
    assert not list(tmp_path.glob(".*.tmp"))  # atomic writes leave nothing behind


def _record(section: str, name: str, value: float, **params: int) -> Record:
    extra = {}
    if section == "optics":
        extra = {"intensity relative L2 vs float64": 1e-6, "region energies max relative error": 2e-6}
    if section == "training":
        extra = {"loss, linearity theorem": 4.0, "loss, per-sample": 4.0, "gradient relative difference": 1e-7}
    return Record(section, name, value, "u", (value * 0.9, value * 1.1), baseline="b", baseline_value=value / 2,
                  ratio=2.0, ratio_spread=(1.8, 2.2), ratio_meaning="m", params=params, extra=extra)


def _report(records: list[dict]) -> dict:
    """A report of ``records`` (JSON dicts) from a made-up machine."""
    return {"format": "piston-bench/1", "command": "piston bench", "quick": False, "sections": list(SECTIONS),
            "machine": {"system": "S", "cpu": "C", "cpus": 2, "memory_gib": 1.0, "device": "cpu",
                        "torch_threads": 2, "python": "3", "versions": {"torch": "t"}, "load_average_before": 0.1,
                        "load_average_after": 0.2},
            "started_utc": "2026-01-01T00:00:00+00:00", "duration_s": 1.0, "records": records}


def test_markdown_tables_scale_with_grid_and_env_count() -> None:
    records = [_record("optics", "odnn, forward", 10.0 * g, grid=g, batch=1) for g in (200, 400)]
    records += [_record("training", "training step, linearity theorem", 100.0 / g, grid=g, batch=64)
                for g in (200, 400)]
    records += [_record("env", "PistonVectorEnv step", 0.1 * n, envs=n) for n in (1, 64)]
    # The square-pixel step has a table of its own and stays out of the linearity theorem's rows.
    records.append(_record("training", "training step, square pixels (m = 2)", 7.0, grid=400, batch=64, subpixels=2))
    records.append(_record("rl", "SB3 PPO training, phasing_env.sb3 adapter", 3.0, envs=8, timesteps=4096))
    records.append(_record("sweep", "piston sweep compare on Ray, 2 workers", 0.5, cells=4, tasks=8, episodes=8,
                           workers=2))
    text = markdown(_report([r.to_json() for r in records]))
    assert "| piston sweep compare on Ray, 2 workers | 4 | 8 | 8 | 0.5 [0.45..0.55] | u | 0.25 | 2 [1.8..2.2] | m |" \
        in text
    assert "| SB3 PPO training, phasing_env.sb3 adapter | 8 | 4096 | 3 [2.7..3.3] | u | b | 1.5 | 2 [1.8..2.2] | m |" \
        in text
    assert "| odnn, batch 1, forward (ms/pass) | 2000 | 4000 |" in text
    assert "| training ratio | 2 | 2 |" in text
    assert "| training, linearity theorem (samples/s) | 0.5 | 0.25 |" in text
    assert "| training step, square pixels (m = 2) | 400 | 7 [6.3..7.7] u | b | 3.5 | 2 [1.8..2.2] | m |" in text
    assert "| 64 | 6.4 | 3.2 | 2 |" in text


def test_a_ratio_comes_with_the_spread_of_its_per_pair_ratios() -> None:
    with pytest.raises(ValueError, match="has a ratio but no ratio_spread"):
        Record("env", "x", 1.0, "s", (1.0, 1.0), baseline="b", baseline_value=0.5, ratio=2.0)
    # A report written before that rule still renders (its ratio alone).
    legacy = _record("env", "sensor calibration", 1.0).to_json() | {"ratio_spread": None}
    assert "| sensor calibration | 1 | 1 [0.9..1.1] | u | b | 0.5 | 2 | m |" in markdown(_report([legacy]))


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--json", "out.txt"], "--json must name a .json file"),
        (["--markdown", "out.json"], "--markdown must name a .md file"),
        (["--from-json", "missing.json", "--markdown", "p.md"], "does not exist"),
        (["--from-json", "x.json"], "--from-json needs --markdown"),
        (["--sensor", "missing.pt"], "--sensor missing.pt does not exist"),
        (["--device", "nonsense"], "--device"),
        (["--json", "afile/out.json"], "afile is a file, not a directory"),
        (["--markdown", "."], "--markdown must name a .md file"),
    ],
)
def test_bench_bad_input_is_one_line_and_exit_2(args: list[str], message: str, tmp_path: Path,
                                               monkeypatch: pytest.MonkeyPatch,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("a file, not a directory\n")
    assert main(["bench", *args]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_bench_rejects_unknown_sections_and_non_reports(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["bench", "--sections", "env,warp-drive"])
    assert exc.value.code == 2 and "unknown or no sections" in capsys.readouterr().err
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"results": []}))
    assert main(["bench", "--from-json", str(other), "--markdown", str(tmp_path / "p.md")]) == 2
    assert "not a piston bench report" in capsys.readouterr().err
    incomplete = tmp_path / "incomplete.json"
    incomplete.write_text(json.dumps({"format": "piston-bench/1", "records": []}))
    assert main(["bench", "--from-json", str(incomplete), "--markdown", str(tmp_path / "p.md")]) == 2
    assert "incomplete piston bench report" in capsys.readouterr().err
    assert main(["bench", "--from-json", str(incomplete), "--markdown", str(tmp_path / "p.md"),
                 "--json", str(tmp_path / "x.json")]) == 2
    assert "drop --json" in capsys.readouterr().err
    broken = tmp_path / "broken.json"
    broken.write_text("{")
    assert main(["bench", "--from-json", str(broken), "--markdown", str(tmp_path / "p.md")]) == 2
    assert "invalid JSON" in capsys.readouterr().err


def test_python_m_benchmarks_maps_sections_to_piston_bench() -> None:
    from benchmarks.__main__ import bench_argv

    assert bench_argv([]) == ["bench"]
    assert bench_argv(["env", "optics", "--quick"]) == ["bench", "--sections", "env,optics", "--quick"]
    assert bench_argv(["--json", "x.json"]) == ["bench", "--json", "x.json"]


def test_env_calibration_figure_runs_on_a_shipped_sensor() -> None:
    from benchmarks.env import calibration
    from odnn.sensor_io import resolve_sensor

    record = calibration(resolve_sensor("paper-model"), 1)
    assert record.section == "env" and record.unit == "s" and record.value > 0
    assert record.ratio is not None and record.ratio > 0 and record.params == {"pool": 8}
