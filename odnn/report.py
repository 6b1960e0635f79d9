"""Figures of an evaluation and the paper-reproduction report (``piston reproduce``)."""

from __future__ import annotations

import itertools
import json
import os
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from .evaluation import BIN_FLOOR_RMSE_WAVES, EvalConfig, EvalResult, evaluate
from .io import atomic_write_text
from .network import DiffractiveNetwork, NetworkConfig, window_pad_factor
from .plotting import (
    confusion_figure,
    energy_fraction_figure,
    layers_figure,
    noise_figure,
    output_plane_figure,
    save_figure,
)
from .propagation import minimum_pad_factor
from .regions import RegionLayout
from .sensor import PistonSensor
from .sensor_io import load_network, resolve_sensor, sensor_metadata
from .telescope import TelescopeConfig
from .training import TrainConfig, machine_description, train


def write_evaluation_figures(result: EvalResult, out_dir: str | os.PathLike[str], tag: str = "") -> list[Path]:
    """Confusion matrix, Fig. 3 energy fractions, Fig. 5 output plane, layers, noise study."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    m = result.metrics
    sensor: PistonSensor = result.extras["sensor"]
    cfg = m["config"]
    cond = (f"aberration {cfg['aberration_waves']} waves, shift {cfg['shift_neurons']} neurons, "
            f"axial {cfg['axial_shift_m'] * 1e3:g} mm")
    paths = []
    confusion = np.array(m["confusion_matrix"])
    p = out / f"confusion{tag}.png"
    save_figure(confusion_figure(confusion, f"accuracy {m['accuracy'] * 100:.2f} %\n{cond}"), p)
    paths.append(p)
    # Fig. 3: one test sample per predicted label (the first found), region fractions.
    k = sensor.n_regions
    fractions = np.full((k, k), np.nan)
    predicted = sensor.brightest(result.energies).numpy()
    frac_all = (result.energies / result.energies.sum(-1, keepdim=True)).numpy()
    for j in range(k):
        hits = np.nonzero(predicted == j)[0]
        if hits.size:
            fractions[j] = frac_all[hits[0]]
    p = out / f"energy_fractions{tag}.png"
    save_figure(energy_fraction_figure(fractions, np.arange(k), f"region energy fractions ({cond})"), p)
    paths.append(p)
    # Fig. 5: output plane at a piston of -0.18 waves (subrange 3), without and with aberration.
    with torch.no_grad():
        piston = torch.tensor([-0.18 * sensor.wavelength_m], dtype=torch.float64)
        clean = sensor.output_field(piston).abs().pow(2)[0].cpu().numpy()
        aberr = sensor.telescope.random_aberrations(1, 0.05, torch.Generator().manual_seed(5))
        dirty = sensor.output_field(piston, aberr).abs().pow(2)[0].cpu().numpy()
    masks = sensor.network.region_masks.cpu().numpy()
    p = out / f"output_plane{tag}.png"
    save_figure(output_plane_figure([clean, dirty], ["no aberration", "0.05 waves RMS aberration"], masks,
                                    sensor.network.sample_pitch_m,
                                    "output plane, piston -0.18 waves (subrange P3)"), p)
    paths.append(p)
    p = out / f"layers{tag}.png"
    levels = sensor.network.level_maps().cpu().numpy()
    save_figure(layers_figure(levels, sensor.network.config.phase_levels, "trained 8-level layers"), p)
    paths.append(p)
    p = out / f"photon_noise{tag}.png"
    save_figure(noise_figure(m["photon_noise"], "continuous readout under photon noise"), p)
    paths.append(p)
    return paths


#: Bench errors of the tolerance rows: one neuron of lateral shift, 1.25 mm of gap (the paper's Fig. 6).
SHIFT_NEURONS = 1.0
GAP_ERROR_M = 1.25e-3
#: Pistons per aberration realisation in the aberrated rows (250 realisations for 2000 pistons).
PISTONS_PER_ABERRATION = 8


@dataclass(frozen=True)
class Column:
    """One column of the report: a sensor read in one optical model."""

    key: str
    title: str
    sensor: PistonSensor


def _point_model_configs(grid_n: int, spacing_m: float) -> tuple[TelescopeConfig, NetworkConfig]:
    """The paper's model at another layer spacing (the Fig. 6 networks), scaled to ``grid_n``."""
    telescope = TelescopeConfig(grid_n=grid_n)
    regions = RegionLayout.for_grid(grid_n)
    # Room for the light spreading over the gap plus the 1.25 mm axial-tolerance study.
    pad = minimum_pad_factor(grid_n, telescope.focal_pitch_m, telescope.wavelength_m, spacing_m + 2e-3)
    return telescope, NetworkConfig(layer_spacing_m=spacing_m, regions=regions, pad_factor=pad, pixels="point",
                                    subpixels=1)


def _physical(network: DiffractiveNetwork, subpixels: int = 2, pixels: str = "square") -> DiffractiveNetwork:
    """The same layers read with physical pixels at ``subpixels``."""
    return network.in_model(pixels, subpixels)


def _tolerances(column: Column, samples: int, aberrated_samples: int) -> dict:
    """Every metric of one column: clean, aberrated, each shift and gap, image motion, the lens."""
    s = column.sensor
    n_layers = s.network.config.n_layers
    design = s.calibrate()  # the same for every bench below

    def run(**kw: object) -> dict:
        kw.setdefault("photon_counts", ())
        return evaluate(s, EvalConfig(samples=samples, seed=11, **kw), design).metrics

    out: dict = {"model": s.network.config.describe()}
    clean = evaluate(s, EvalConfig(samples=samples, seed=11), design)
    out["clean"] = {k: v for k, v in clean.metrics.items() if k != "config"}
    out["_clean_result"] = clean
    aberrated = evaluate(s, EvalConfig(samples=aberrated_samples, seed=12, aberration_waves=0.05,
                                       pistons_per_aberration=PISTONS_PER_ABERRATION), design)
    out["aberrated"] = {k: v for k, v in aberrated.metrics.items() if k != "config"}
    out["_aberrated_result"] = aberrated
    keep = ("accuracy", "accuracy_rezeroed", "accuracy_in_place", "piston_bias_waves", "light_on_regions",
            "modulation_mean")
    out["shift"] = {f"{layer + 1}{axis}": {k: v for k, v in run(shift_neurons=SHIFT_NEURONS, shift_layer=layer,
                                                                   shift_axis=axis).items() if k in keep}
                    for layer in range(n_layers) for axis in ("x", "y")}
    gaps = [str(g) for g in range(1, n_layers)] + ["out", "all"]
    out["gap"] = {g: {k: v for k, v in run(axial_shift_m=GAP_ERROR_M, axial_gap=g).items() if k in keep}
                  for g in gaps}
    out["image"] = {axis: {k: v for k, v in run(tilt_neurons=(1.0, 0.0) if axis == "x" else (0.0, 1.0)).items()
                           if k in keep} for axis in ("x", "y")}
    at_lens = PistonSensor(s.network.clone(telescope=replace(s.network.telescope, pupil_distance_m=0.0)),
                           device=s.device)
    out["lens"] = evaluate(at_lens, EvalConfig(samples=samples, seed=11, photon_counts=())).metrics["accuracy"]
    return out


def _convergence(network: DiffractiveNetwork, quick: bool, samples: int) -> list[dict]:
    """Accuracy and light of one set of layers in the point model and in each pixel model and m."""
    cases = [("point", 1), ("square", 1), ("square", 2)] + ([] if quick else [("square", 3)])
    cases += [("block", 2)] + ([] if quick else [("block", 3), ("block", 4)])
    rows = []
    for pixels, m in cases:
        net = (network.clone(replace(network.config, pixels="point", subpixels=1)) if pixels == "point"
               else _physical(network, m, pixels))
        metrics = evaluate(PistonSensor(net), EvalConfig(samples=samples, seed=11, photon_counts=())).metrics
        rows.append({"pixels": pixels, "subpixels": m, "accuracy": metrics["accuracy"],
                     "light_on_regions": metrics["light_on_regions"], "modulation_mean": metrics["modulation_mean"]})
    return rows


def converged_subpixels(rows: list[dict]) -> int | None:
    """The smallest m whose next m changes the square model's accuracy by < 0.5 % and light by < 5 %."""
    square = sorted((r for r in rows if r["pixels"] == "square"), key=lambda r: r["subpixels"])
    for a, b in itertools.pairwise(square):
        light_change = abs(b["light_on_regions"] / a["light_on_regions"] - 1)
        if abs(b["accuracy"] - a["accuracy"]) < 0.005 and light_change < 0.05:
            return a["subpixels"]
    return None


def reproduce(out_dir: str | os.PathLike[str], quick: bool = False, device: str | torch.device = "auto",
              progress: bool = True, paper_sensor: str | os.PathLike[str] | None = None,
              robust_sensor: str | os.PathLike[str] | None = None) -> dict:
    """Regenerate the reproduction report: the paper's values against three columns (the paper-model
    sensor in the paper's point model and with physical pixels, the robust sensor with physical
    pixels), the convergence in m, and figures.

    Full run: the shipped sensors (or the files given), and two more point-model networks trained
    with the paper-model sensor's recipe at 4 and 8 cm spacing for the axial rows (Fig. 6).
    ``quick`` trains small sensors (100 x 100 neurons, one epoch of 1000 pistons; the robust one vaccinated) and
    evaluates 300 pistons: it checks the pipeline end to end (CI), not the paper's numbers.
    """
    t0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    samples = 300 if quick else 2000
    aberrated_samples = 60 if quick else 2000
    grid = 100 if quick else 400

    if quick:
        recipe = TrainConfig(epochs=1, samples_per_subrange=100)
        telescope, net_cfg = _point_model_configs(grid, 0.11)
        paper_net = train(telescope, net_cfg, recipe, device=device, progress=progress).network
        robust_recipe = replace(recipe, init_phase_range=0.25, aberration_waves=0.05, aberration_groups=2,
                                shift_neurons=1.5, gap_error_m=1.5e-3)
        pad = window_pad_factor(telescope, "square", 1, net_cfg.layer_spacing_m + robust_recipe.gap_error_m,
                                shift_neurons=robust_recipe.shift_neurons)
        robust_cfg = replace(net_cfg, pixels="square", subpixels=1, pad_factor=pad)
        robust_net = train(telescope, robust_cfg, robust_recipe, device=device, progress=progress).network
        sources = {"paper-model": "trained here (quick: 100 x 100 neurons, 1 epoch, point model)",
                   "robust": "trained here (quick: 100 x 100 neurons, 1 epoch, square pixels m = 1, vaccinated)"}
    else:
        paper_sensor, robust_sensor = paper_sensor or "paper-model", robust_sensor or "robust"
        paper_meta, robust_meta = sensor_metadata(paper_sensor), sensor_metadata(robust_sensor)
        recipe = TrainConfig(**paper_meta["training"]["train_config"])
        paper_net, robust_net = load_network(paper_sensor, device), load_network(robust_sensor, device)
        sources = {"paper-model": f"{resolve_sensor(paper_sensor).name} (sha256 {paper_meta['sha256'][:12]})",
                   "robust": f"{resolve_sensor(robust_sensor).name} (sha256 {robust_meta['sha256'][:12]})"}
    m_eval = 2
    columns = [
        Column("paper_point", "paper-model sensor, point model", PistonSensor(paper_net.clone(
            replace(paper_net.config, pixels="point", subpixels=1)))),
        Column("paper_pixels", f"paper-model sensor, physical pixels (m = {m_eval})",
               PistonSensor(_physical(paper_net, m_eval))),
        Column("robust_pixels", f"robust sensor, physical pixels (m = {m_eval})",
               PistonSensor(_physical(robust_net, m_eval))),
    ]
    results: dict = {"quick": quick, "sources": sources, "samples": samples, "aberrated_samples": aberrated_samples,
                     "columns": {c.key: c.title for c in columns}}
    for c in columns:
        results[c.key] = _tolerances(c, samples, aberrated_samples)
    write_evaluation_figures(results["robust_pixels"].pop("_clean_result"), out)
    write_evaluation_figures(results["robust_pixels"].pop("_aberrated_result"), out, tag="_aberrated")
    for c in columns[:2]:
        results[c.key].pop("_clean_result")
        results[c.key].pop("_aberrated_result")
    results["convergence"] = {"paper-model": _convergence(paper_net, quick, samples),
                              "robust": _convergence(robust_net, quick, samples)}
    results["converged_subpixels"] = {k: converged_subpixels(v) for k, v in results["convergence"].items()}
    axial = {}
    for spacing in (0.04, 0.08):
        telescope, net_cfg = _point_model_configs(grid, spacing)
        net = train(telescope, net_cfg, recipe, device=device, progress=progress).network
        aligned = evaluate(PistonSensor(net), EvalConfig(samples=samples, seed=11, photon_counts=())).metrics
        moved = evaluate(PistonSensor(net), EvalConfig(samples=samples, seed=11, photon_counts=(),
                                                        axial_shift_m=GAP_ERROR_M)).metrics
        axial[f"{spacing:g}"] = {"accuracy_aligned": aligned["accuracy"], "accuracy_axial_1.25mm": moved["accuracy"]}
    results["axial_point_model"] = axial
    results["seconds"] = time.perf_counter() - t0
    results["machine"] = machine_description()
    results["date_utc"] = time.strftime("%Y-%m-%d %H:%M", time.gmtime())
    results["rows"] = _rows(results)
    atomic_write_text(out / "results.json", json.dumps(results, indent=2))
    atomic_write_text(out / "README.md", _report_markdown(results))
    return results


def _pct(x: float) -> str:
    return f"{x * 100:.2f} %"


def _rows(r: dict) -> list[dict]:
    """The table: one row per quantity, the paper's value and each column's."""
    keys = list(r["columns"])
    rows = []

    def add(quantity: str, paper: str, fmt) -> None:
        rows.append({"quantity": quantity, "paper": paper, **{k: fmt(r[k]) for k in keys}})

    add("accuracy, no aberration", "97 %", lambda c: _pct(c["clean"]["accuracy"]))
    add("accuracy, no aberration, photodiode gains calibrated in place", "-",
        lambda c: _pct(c["clean"]["accuracy_in_place"]))
    add("accuracy, 0.05 waves RMS aberration", "97 %", lambda c: _pct(c["aberrated"]["accuracy"]))
    add("zero-point error under 0.05 waves, RMS over the realisations [95 % interval]", "-",
        lambda c: "{:.2f} mwaves [{:.2f}, {:.2f}]".format(c["aberrated"]["lock_bias_rms_waves"] * 1e3,
                                                          *(x * 1e3 for x in c["aberrated"]["lock_bias_rms_ci_waves"])))
    add("decision edges moved by 0.05 waves RMS aberration, RMS (their common part)", "-",
        lambda c: "{:.1f} mwaves ({:.1f})".format(c["aberrated"]["edge_shift_rms_waves"] * 1e3,
                                                 c["aberrated"]["edge_shift_common_rms_waves"] * 1e3))
    add("accuracy, 0.05 waves RMS aberration, photodiode gains calibrated in place on each bench (re-zeroed)", "-",
        lambda c: "{} [{:.2f}, {:.2f}] ({} [{:.2f}, {:.2f}])".format(
            _pct(c["aberrated"]["accuracy_in_place_per_bench"]),
            *(x * 100 for x in c["aberrated"]["accuracy_in_place_per_bench_ci"]),
            _pct(c["aberrated"]["accuracy_in_place_per_bench_rezeroed"]),
            *(x * 100 for x in c["aberrated"]["accuracy_in_place_per_bench_rezeroed_ci"])))
    add("bin-centre RMSE, wrapped (plain)", "0.024 waves ('RMSE')",
        lambda c: f"{c['clean']['rmse_wrapped_waves']:.4f} ({c['clean']['rmse_waves']:.4f})")
    add("bin-centre MAE, wrapped (plain)", "(not reported)",
        lambda c: f"{c['clean']['mae_wrapped_waves']:.4f} ({c['clean']['mae_waves']:.4f})")
    n_layers = len([k for k in r[keys[0]]["shift"] if k.endswith("x")])
    for layer in range(1, n_layers + 1):
        for axis in ("x", "y"):
            key = f"{layer}{axis}"
            paper = "54 % (layer, axis unstated)"
            if layer == 1 and axis == "x":
                add("layer 1 shifted 1 neuron along x (the baseline): piston bias; accuracy re-zeroed", paper,
                    lambda c: (f"{c['shift']['1x']['piston_bias_waves']:+.3f} waves; "
                               f"{_pct(c['shift']['1x']['accuracy_rezeroed'])} "
                               f"({_pct(c['shift']['1x']['accuracy'])} raw)"))
            else:
                add(f"layer {layer} shifted 1 neuron along {axis}", paper,
                    lambda c, key=key: _pct(c["shift"][key]["accuracy"]))
    names = {"out": "gap to the photodiodes", "all": "all gaps between layers"}
    for gap in r[keys[0]]["gap"]:
        label = names.get(gap, f"gap after layer {gap}")
        add(f"11 cm spacing, {label} +1.25 mm", "92 % (all gaps)" if gap == "all" else "-",
            lambda c, gap=gap: _pct(c["gap"][gap]["accuracy"]))
    add("worst one-neuron shift or 1.25 mm gap error, photodiode gains calibrated in place (re-zeroed)", "-",
        lambda c: _pct(min(case["accuracy_in_place"] for group in ("shift", "gap") for case in c[group].values())))
    add("image motion 1 neuron along x: piston bias; accuracy re-zeroed", "-",
        lambda c: f"{c['image']['x']['piston_bias_waves']:+.3f} waves; {_pct(c['image']['x']['accuracy_rezeroed'])}")
    add("image motion 1 neuron along y", "-", lambda c: _pct(c["image"]["y"]["accuracy"]))
    add("sub-apertures at the lens (its quadratic phase), no aberration", "-", lambda c: _pct(c["lens"]))
    add("light on the ten regions", "-", lambda c: _pct(c["clean"]["light_on_regions"]))
    add("mean fringe modulation", "-", lambda c: f"{c['clean']['modulation_mean']:.3f}")
    add("crb_ratio (Cramer-Rao bound / ideal 1 / (2 pi sqrt(N)))", "-", lambda c: f"{c['clean']['crb_ratio']:.2f}")
    for i, row in enumerate(r[keys[0]]["clean"]["photon_noise"]):
        if row["photons"] >= 1e4:
            add(f"accuracy at {row['photons']:.0e} photons", "-",
                lambda c, i=i: _pct(c["clean"]["photon_noise"][i]["accuracy"]))
    return rows


def _report_markdown(r: dict) -> str:
    keys = list(r["columns"])
    lines = [
        "# Reproduction of Ma et al., ODNN piston sensing, and the same sensors on a real bench",
        "",
        f"Generated by `piston reproduce{' --quick' if r['quick'] else ''} --out <dir>` on {r['date_utc']} UTC "
        f"in {r['seconds']:.0f} s on: {r['machine']}.",
        "",
        f"Sensors: paper-model {r['sources']['paper-model']}; robust {r['sources']['robust']}. Every result uses "
        f"8-level phases. Test sets are freshly drawn ({r['samples']} pistons, equal per subrange, seed 11; "
        f"{r['aberrated_samples']} with aberration, seed 12, one realisation per {PISTONS_PER_ABERRATION} pistons "
        "assigned at random).",
        "",
        "The paper models each 15 um neuron as one sample (the point model). A fabricated plate is piecewise "
        "constant over 15 um squares; the physical-pixel columns read the same layers with square pixels "
        "(docs/PHYSICS.md, 'pixels are squares'), at the converged sampling shown below.",
        "",
        "| quantity | paper | " + " | ".join(r["columns"][k] for k in keys) + " |",
        "| --- | --- | " + " | ".join("---" for _ in keys) + " |",
    ]
    lines += [f"| {row['quantity']} | {row['paper']} | " + " | ".join(row[k] for k in keys) + " |" for row in r["rows"]]
    lines += ["", "## Convergence in the pixel sampling m", "",
              "Accuracy (no aberration) and light on the regions of each sensor's layers read in each model. The "
              "square model forms every field x plate product alias-free from the plate's exact spectrum; the block "
              "model samples m x m blocks and folds the steep light back into the band, so it converges from above "
              "like 1 / m. The converged m is the smallest m whose next m changes the square model's accuracy by "
              "less than 0.5 % and its light by less than 5 %.", ""]
    for name, rows in r["convergence"].items():
        lines += [f"{name} sensor (converged m = {r['converged_subpixels'][name]}):", "",
                  "| model | m | accuracy | light on the regions | modulation |", "| --- | --- | --- | --- | --- |"]
        lines += [f"| {row['pixels']} | {row['subpixels']} | {_pct(row['accuracy'])} | "
                  f"{_pct(row['light_on_regions'])} | {row['modulation_mean']:.3f} |" for row in rows]
        lines.append("")
    paper_axial = {"0.04": "41 %", "0.08": "61 %"}
    lines += ["## Axial tolerance at other layer spacings (the paper's Fig. 6, point model)", "",
              "Networks trained with the paper-model sensor's recipe at 4 and 8 cm, one run each; every gap "
              "between layers lengthened by 1.25 mm (the 11 cm row is in the table above). A training run is "
              "bit-identical on one machine but not on another (torch's CPU kernels may sum in another order), "
              "and the misaligned accuracy of a network trained anew there moves by several per cent: read "
              "that column as one draw, not as a figure with only its pistons' binomial spread.", "",
              "| spacing | paper | aligned | gaps +1.25 mm |", "| --- | --- | --- | --- |"]
    lines += [f"| {float(k) * 100:g} cm | {paper_axial[k]} | {_pct(v['accuracy_aligned'])} | "
              f"{_pct(v['accuracy_axial_1.25mm'])} |" for k, v in r["axial_point_model"].items()]
    pp = r["paper_point"]["shift"]
    lines += [
        "",
        "## Notes",
        "",
        f"- Which shift reproduces the paper's 54 %: in the point model, layer 1 shifted across the baseline (y) "
        f"gives {_pct(pp['1y']['accuracy'])}, along it (x) {_pct(pp['1x']['accuracy'])}. Along the baseline a "
        "one-neuron shift of layer 1 moves the 60 um fringes a quarter period relative to the network, which no "
        "sensor can tell from a 0.25-wave piston: it is a piston bias (predicted +-0.25 waves), reported with "
        "the accuracy after re-zeroing (labels shifted by the measured bias). The paper probably shifted across.",
        f"- Bin-centre floor: a piston uniform in a 0.1-wave bin has RMS error 0.1 / sqrt(12) = "
        f"{BIN_FLOOR_RMSE_WAVES:.4f} waves even with every label right (MAE 0.025). The paper's "
        "'RMSE 0.024 waves' is below that floor: it matches a mean absolute error.",
        "- crb_ratio: the Cramer-Rao bound of the continuous readout (the ten energies fitted with the "
        "calibrated E_k = a_k + b_k cos(phi) + c_k sin(phi)) over the shot-noise limit of an ideal two-beam "
        "phase measurement with all the light, 1 / (2 pi sqrt(N)) waves; independent of N for Poisson light.",
        "- Zero-point error: the continuous readout, with the design's calibration, of each aberration "
        "realisation's noise-free energies at zero piston. A loop that holds that readout at zero holds the "
        "piston at minus this error: the floor of its residual until the bench is calibrated in place (a filter "
        "with a model of its own, as the environment's EKF, has a zero of its own, a few mwaves away).",
        "- A shifted layer is the plate moving in its opaque holder; shifts along x are along the baseline.",
        "- Photodiode gains: every accuracy reads the brightest of g_k E_k with the sensor file's gains (equal "
        "gains where it has none, as both shipped sensors). 'Calibrated in place' sets them on the misaligned "
        "device's own noise-free response, as a piston scan on that bench would measure it, and re-zeroes.",
        "- Decision edges: where neighbouring regions k and k + 1 are equally bright (g_k E_k = g_{k+1} "
        "E_{k+1}). A bench misreads the pistons between each edge and where it should be, so the edges' shifts "
        "under aberration are what the aberrated accuracy loses; their common part (the mean over a bench's "
        "edges) is the part no gains can move. 'Calibrated in place on each bench' fits the gains on each "
        "aberrated realisation's own response, zeroed where the design calibration's readout reads zero, and "
        "scores the true pistons; re-zeroed, it scores them against the piston less the bench's common edge "
        "shift with those gains, which a scan that also knows the true zero measures.",
        "",
        "## Figures (robust sensor, physical pixels)",
        "",
        "![confusion](confusion.png) ![confusion, aberrated](confusion_aberrated.png)",
        "",
        "![energy fractions (Fig. 3)](energy_fractions.png)",
        "",
        "![output plane (Fig. 5)](output_plane.png)",
        "",
        "![layers](layers.png) ![photon noise](photon_noise.png)",
        "",
    ]
    return "\n".join(lines)


__all__ = ["converged_subpixels", "reproduce", "write_evaluation_figures"]
