"""``piston compare`` end to end on a small setting: table, JSON of the documented shape, plot, rerun."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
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
                   "--rerun", str(out_rrd), "--rerun-image-every", "0", *SENSOR_ARGS])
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
    # --rerun-image-every 0: no output-plane images (tests/agents/test_rerun_logger.py counts them when asked)
    assert not any(n for key, n in counts.items() if key.endswith("/output_plane/intensity"))


@pytest.mark.parametrize(("args", "message"), [
    (["--controllers", "nope"], "unknown"),
    (["--scenarios", "windy"], "not a preset"),
    (["--episodes", "0"], "--episodes"),
    (["--rerun", "x.txt"], ".rrd"),
    (["--workers", "0"], "--workers must be >= 1"),
    (["--workers", "2", "--rerun", "x.rrd"], "--rerun needs --workers 1"),
])
def test_compare_user_errors_exit_2(args: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["compare", *args, *SENSOR_ARGS]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def test_worker_processes_give_the_results_of_one_process() -> None:
    import dataclasses

    from agents.comparison import compare

    kwargs = {"controllers": ["ekf", "ppo"], "scenarios": ["static", "vibration"], "episodes": 2,
              "seed": 3, "keep_traces": True, "sensor": SENSOR}
    here, spawned = compare(**kwargs), compare(**kwargs, workers=2)
    assert spawned.settings == {**here.settings, "workers": 2}
    assert list(spawned.results) == list(here.results)
    timing = {"compute_us_per_step"}
    timed = {"compute_s", "env_step_s"}
    for name, per in here.results.items():
        assert list(spawned.results[name]) == list(per)
        for scenario, cell in per.items():
            assert {k: v for k, v in spawned.results[name][scenario].items() if k not in timing} == {
                k: v for k, v in cell.items() if k not in timing}, (name, scenario)
            ours, theirs = here.traces[name][scenario], spawned.traces[name][scenario]
            for f in dataclasses.fields(ours):
                if f.name not in timed:
                    np.testing.assert_array_equal(getattr(theirs, f.name), getattr(ours, f.name), err_msg=f.name)
    with pytest.raises(ValueError, match="rerun_path needs workers=1"):
        compare(["integrator"], ["static"], episodes=1, workers=2, rerun_path="x.rrd")
    with pytest.raises(ValueError, match="workers"):
        compare(["integrator"], ["static"], episodes=1, workers=0)


@pytest.mark.parametrize("controllers", [["integrator", "bang-bang"], ["bang-bang", "integrator"]],
                         ids=["fails-in-the-spawned-process", "fails-here"])
def test_a_failing_cell_raises_from_either_process(controllers: list[str]) -> None:
    """The first cell goes to the spawned process, the second is run here: either failure reaches the caller."""
    from agents.comparison import compare

    with pytest.raises(ValueError, match=r"ki must lie in \(0.0, 2.0\], got -1.0"):
        compare(controllers, ["static"], episodes=1, controller_options={"integrator": {"ki": -1.0}}, workers=2,
                sensor=SENSOR)


#: Layer 1 a fifth of a neuron along the baseline: the fringes move as a 0.05-wave piston does.
BIASED = '{"layer_shifts_neurons": [[0.2, 0], [0, 0], [0, 0]]}'
#: A bench with fixed aberrations (one realisation: the pool builds in seconds, the scan is exact).
BENCH_ARGS = ["--controllers", "ekf", "--scenarios", "vibration", "--episodes", "1", "--seed", "5",
              "--aberration-pool-size", "1", *SENSOR_ARGS]


def test_compare_sensor_errors_and_in_situ_calibration_reach_the_environments(tmp_path: Path) -> None:
    from agents.comparison import CALIBRATION_SEED_OFFSET

    docs = {}
    for calibration in ("design", "in-situ"):
        out = tmp_path / f"{calibration}.json"
        assert main(["compare", *BENCH_ARGS, "--sensor-errors", BIASED, "--calibration", calibration,
                     "--json", str(out)]) == 0
        docs[calibration] = json.loads(out.read_text())
    for calibration, doc in docs.items():
        s = doc["settings"]
        assert s["sensor_errors"]["layer_shifts_neurons"] == [[0.2, 0.0], [0.0, 0.0], [0.0, 0.0]]
        assert s["calibration"] == calibration and s["aberration_pool_size"] == 1
    assert docs["design"]["settings"]["calibration_scan"] is None
    scan = docs["in-situ"]["settings"]["calibration_scan"]
    assert scan["seed"] == 5 + CALIBRATION_SEED_OFFSET and scan["frames"] == 500 and scan["scenario"] == "static"
    # The design's calibration reads the shifted layer as a 0.05-wave piston; the scan measures it.
    design, in_situ = (docs[c]["results"]["ekf"]["vibration"]["residual_rms_waves"] for c in ("design", "in-situ"))
    assert design > 0.03 and in_situ < design / 5, (design, in_situ)


def test_compare_without_the_new_flags_records_the_design() -> None:
    from agents.comparison import compare

    result = compare(["bang-bang"], ["static"], episodes=1, aberration_pool_size=1,
                     sensor=SENSOR, sensor_errors={"gap_errors_m": [0, 0, 0]})  # all zero: the design
    s = result.settings
    assert s["sensor_errors"] is None and s["calibration"] == "design" and s["calibration_scan"] is None
    with pytest.raises(ValueError, match=r"calibration must be one of \['design', 'in-situ'\], got 'insitu'; pass"):
        compare(["ekf"], ["static"], calibration="insitu")


@pytest.mark.parametrize(("value", "message"), [
    ('{"layer_shifts_neurons": [[0, 0]', "--sensor-errors must be valid JSON"),
    ("[[0.2, 0], [0, 0], [0, 0]]", "--sensor-errors must be a JSON object"),
    ('{"layer_shift": [[0.2, 0]]}', "--sensor-errors fields must be among ['layer_shifts_neurons'"),
    ('{"layer_shifts_neurons": [[0.2]]}', "layer_shifts_neurons[0] must be a (dx, dy) pair in neurons"),
    ('{"gap_errors_m": ["1e-3"]}', "gap_errors_m[0] must be a real number"),
    ('{"phase_error_rms_rad": [0.2, 0.1]}', "must be a (low, high) range with low <= high"),
    ('{"layer_shifts_neurons": [[500, 0], [0, 0], [0, 0]]}', "sensor_errors: layer 0 shifted by"),  # the sensor's check
])
def test_compare_bad_sensor_errors_exit_2(value: str, message: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["compare", *BENCH_ARGS, "--sensor-errors", value]) == 2
    err = capsys.readouterr().err
    assert err.startswith("piston compare: error: ") and message in err and err.count("\n") == 1, err


def test_compare_bad_calibration_or_pool_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:  # argparse's choices
        main(["compare", "--calibration", "measured"])
    assert exc.value.code == 2 and "invalid choice: 'measured'" in capsys.readouterr().err
    assert main(["compare", "--aberration-pool-size", "-1"]) == 2
    assert "--aberration-pool-size must be >= 0, got -1" in capsys.readouterr().err


def test_compare_frame_rate_and_photon_rate_reach_the_environments(tmp_path: Path,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "fast.json"
    assert main(["compare", "--controllers", "integrator", "--scenarios", "seeing", "--episodes", "1",
                 "--aberration-pool-size", "1", "--frame-rate", "4000", "--photon-rate", "2e8", "--json", str(out),
                 *SENSOR_ARGS]) == 0
    s = json.loads(out.read_text())["settings"]
    assert s["frame_rate_hz"] == 4000.0 and s["photon_rate_per_s"] == 2e8 and s["photon_flux"] == 5e4
    capsys.readouterr()
    assert main(["compare", "--flux", "1e4", "--photon-rate", "1e7"]) == 2
    assert "--flux and --photon-rate must not both be given" in capsys.readouterr().err


@pytest.mark.parametrize(("flag", "value", "message"), [
    ("--image-motion", '{"common_rms_neurons": 0.1', "--image-motion must be valid JSON"),
    ("--image-motion", "[0.1, 0.05]", "--image-motion must be a JSON object"),
    ("--image-motion", '{"common_rms": 0.1}', "--image-motion fields must be among ['common_rms_neurons'"),
    ("--image-motion", '{"common_rms_neurons": 0.1, "radius_neurons": 0.2}', "is only 2 sigma of the image motion"),
    ("--image-motion", '{"differential_rms_neurons": -0.1}', "differential_rms_neurons must be"),
    ("--controller-options", '{"integrator": {"readout": "fit"}', "--controller-options must be valid JSON"),
    ("--controller-options", '{"integrator": 0.3}', "must be a JSON object of objects"),
    ("--controller-options", '{"kalman": {}}', "names 'kalman', which --controllers ekf leaves out"),
    ("--controller-options", '{"ekf": {"k1": 0.3}}', "controller 'ekf' takes the arguments"),
])
def test_compare_bad_json_flags_exit_2(flag: str, value: str, message: str,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["compare", *BENCH_ARGS, flag, value]) == 2
    err = capsys.readouterr().err
    assert err.startswith("piston compare: error: ") and message in err and err.count("\n") == 1, err


def test_compare_adds_image_motion_to_every_scenario() -> None:
    from agents.comparison import compare

    motion = {"common_rms_neurons": 0.004, "differential_rms_neurons": 0.004, "time_s": 0.01}  # degree 1: 6 passes
    still = compare(["integrator"], ["static"], episodes=1, seed=2, aberration_pool_size=1, sensor=SENSOR)
    moving = compare(["integrator"], ["static"], episodes=1, seed=2, aberration_pool_size=1, sensor=SENSOR,
                     image_motion=motion)
    assert moving.settings["image_motion"] == {**motion, "radius_neurons": pytest.approx(0.027)}
    assert still.settings["image_motion"] is None
    a, b = (r.results["integrator"]["static"]["residual_rms_waves"] for r in (still, moving))
    assert a != b  # the same seeds, other readings


def test_compare_passes_controller_options_and_records_them(tmp_path: Path) -> None:
    runs = {}
    for label, extra in (("fit", ["--controller-options", '{"integrator": {"readout": "fit"}}']), ("bins", [])):
        out = tmp_path / f"{label}.json"
        assert main(["compare", "--controllers", "integrator", "--scenarios", "static", "--episodes", "1",
                     "--aberration-pool-size", "1", *extra, "--json", str(out), *SENSOR_ARGS]) == 0
        runs[label] = json.loads(out.read_text())
    assert runs["fit"]["settings"]["controller_options"] == {"integrator": {"readout": "fit"}}
    assert runs["bins"]["settings"]["controller_options"] is None
    assert runs["fit"]["settings"]["bands_m"] == [600e-9] and runs["fit"]["settings"]["flux_split"] is None
    # the fitted phase holds the static offset closer than the bin centre, which rests anywhere in its bin
    fit, bins = (r["results"]["integrator"]["static"]["steady_rms_waves"] for r in (runs["fit"], runs["bins"]))
    assert fit < 0.5 * bins


def test_compare_refuses_a_flux_split_for_a_one_band_sensor(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["compare", *BENCH_ARGS, "--flux-split", "0.5"]) == 2
    assert "splits the light of a two-wavelength sensor" in capsys.readouterr().err
