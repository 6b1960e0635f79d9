"""Figures of an evaluation and the paper-reproduction report (``piston reproduce``)."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
import torch

from ._io import atomic_write_text
from .evaluation import BIN_FLOOR_RMSE_WAVES, EvalConfig, EvalResult, evaluate
from .network import NetworkConfig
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
from .sensor_io import load_sensor, sensor_metadata, shipped_sensor_path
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
    predicted = result.energies.argmax(-1).numpy()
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
                                    sensor.network.telescope.focal_pitch_m,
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


def _scaled_configs(grid_n: int, spacing_m: float) -> tuple[TelescopeConfig, NetworkConfig]:
    telescope = TelescopeConfig(grid_n=grid_n)
    regions = RegionLayout.for_grid(grid_n)
    # Room for the light spreading over the gap plus the 1.25 mm axial-tolerance study.
    pad = minimum_pad_factor(grid_n, telescope.focal_pitch_m, telescope.wavelength_m, spacing_m + 2e-3)
    return telescope, NetworkConfig(layer_spacing_m=spacing_m, regions=regions, pad_factor=pad)


def reproduce(out_dir: str | os.PathLike[str], quick: bool = False, device: str | torch.device = "auto",
              progress: bool = True, sensor_path: str | os.PathLike[str] | None = None) -> dict:
    """Regenerate the reproduction report: a table of paper value versus ours, and figures.

    Full run: the shipped sensor (11 cm) for every row, and two more networks trained with its
    recorded recipe at 4 and 8 cm spacing for the axial-tolerance row (Fig. 6). ``quick`` trains
    all three on a 100-neuron grid for two epochs and evaluates 500 pistons: it checks the
    pipeline end to end (CI), not the paper's numbers.
    """
    t0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    samples = 500 if quick else 2000
    rows: list[dict] = []
    spacing_results: dict[str, dict] = {}

    if quick:
        recipe = TrainConfig(epochs=2, samples_per_subrange=200)
    else:
        meta = sensor_metadata(sensor_path)
        # The 4 and 8 cm networks use the recipe the 11 cm sensor was trained with.
        recipe = TrainConfig(**meta["training"]["train_config"])

    def trained(spacing_m: float) -> PistonSensor:
        grid = 100 if quick else 400
        telescope, net_cfg = _scaled_configs(grid, spacing_m)
        result = train(telescope, net_cfg, recipe, device=device, progress=progress)
        return PistonSensor(result.network)

    if quick:
        sensor = trained(0.11)
        source = "trained here (quick: 100 x 100 neurons, 2 epochs)"
    else:
        sensor = load_sensor(sensor_path)
        source = f"shipped sensor ({(sensor_path or shipped_sensor_path())}, sha256 {meta['sha256'][:12]})"

    def run(name: str, s: PistonSensor, **kw: float) -> dict:
        res = evaluate(s, EvalConfig(samples=samples, seed=11, **kw))
        if name == "clean":
            write_evaluation_figures(res, out)
        elif name == "aberrated":
            write_evaluation_figures(res, out, tag="_aberrated")
        return res.metrics

    clean = run("clean", sensor)
    aberrated = run("aberrated", sensor, aberration_waves=0.05)
    shifted = {layer: run("shift", sensor, shift_neurons=1, shift_layer=layer)
               for layer in range(sensor.network.config.n_layers)}
    rows.append({"quantity": "accuracy, no aberration", "paper": "97 %", "ours": f"{clean['accuracy'] * 100:.2f} %"})
    rows.append({"quantity": "bin-centre RMSE (plain / wrapped)", "paper": "0.024 waves ('RMSE')",
                 "ours": f"{clean['rmse_waves']:.4f} / {clean['rmse_wrapped_waves']:.4f} waves"})
    rows.append({"quantity": "bin-centre MAE (plain / wrapped)", "paper": "(not reported)",
                 "ours": f"{clean['mae_waves']:.4f} / {clean['mae_wrapped_waves']:.4f} waves"})
    rows.append({"quantity": "continuous readout RMSE, no noise", "paper": "(beyond the paper)",
                 "ours": f"{clean['continuous_rmse_waves']:.2e} waves"})
    rows.append({"quantity": "accuracy, 0.05 waves RMS aberration", "paper": "97 %",
                 "ours": f"{aberrated['accuracy'] * 100:.2f} %"})
    for layer, res in shifted.items():
        rows.append({"quantity": f"accuracy, layer {layer + 1} shifted by 1 neuron", "paper": "54 % (layer unstated)",
                     "ours": f"{res['accuracy'] * 100:.2f} %"})
    paper_axial = {0.04: "41 %", 0.08: "61 %", 0.11: "92 %"}
    for spacing in (0.04, 0.08, 0.11):
        s = sensor if spacing == 0.11 else trained(spacing)
        base = clean if spacing == 0.11 else run("spacing", s)
        dev = run("axial", s, axial_shift_m=1.25e-3)
        spacing_results[f"{spacing:g}"] = {"accuracy_aligned": base["accuracy"],
                                           "accuracy_axial_1.25mm": dev["accuracy"]}
        rows.append({"quantity": f"accuracy, {spacing * 100:g} cm spacing, gaps +1.25 mm",
                     "paper": paper_axial[spacing],
                     "ours": f"{dev['accuracy'] * 100:.2f} % (aligned {base['accuracy'] * 100:.2f} %)"})
    seconds = time.perf_counter() - t0
    results = {
        "quick": quick, "source": source, "samples": samples, "seconds": seconds,
        "machine": machine_description(), "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
        "clean": {k: v for k, v in clean.items() if k != "config"},
        "aberrated": {k: v for k, v in aberrated.items() if k != "config"},
        "lateral_shift_1_neuron": {str(k): v["accuracy"] for k, v in shifted.items()},
        "axial": spacing_results, "rows": rows,
    }
    atomic_write_text(out / "results.json", json.dumps(results, indent=2))
    atomic_write_text(out / "README.md", _report_markdown(results))
    return results


def _report_markdown(r: dict) -> str:
    lines = [
        "# Reproduction of Ma et al., ODNN piston sensing",
        "",
        f"Generated by `piston reproduce{' --quick' if r['quick'] else ''} --out <dir>` on {r['date_utc']} UTC "
        f"in {r['seconds']:.0f} s on: {r['machine']}.",
        "",
        f"Sensor: {r['source']}. Every result uses 8-level phases. Test sets are freshly drawn "
        f"({r['samples']} pistons, equal per subrange, seed 11); aberrations are drawn per sample.",
        "",
        "| quantity | paper | ours |",
        "| --- | --- | --- |",
    ]
    lines += [f"| {row['quantity']} | {row['paper']} | {row['ours']} |" for row in r["rows"]]
    c = r["clean"]
    lines += [
        "",
        "## Notes",
        "",
        f"- Bin-centre floor: a piston uniform in a 0.1-wave bin has RMS error 0.1 / sqrt(12) = "
        f"{BIN_FLOOR_RMSE_WAVES:.4f} waves even with every label right (MAE 0.025). The paper's "
        "'RMSE 0.024 waves' is below that floor: it matches a mean absolute error, so compare it with our MAE.",
        "- Plain errors count a P0/P9 confusion as 0.9 wave; wrapped errors as the physical 0.1 wave "
        "(subranges lie on a circle). The paper's comparison is consistent with the wrapped reading: it says "
        "wrong labels are adjacent, with errors no more than 0.15 wave.",
        f"- Continuous readout (beyond the paper): the ten energies fitted with the calibrated model "
        f"E_k = a_k + b_k cos(phi) + c_k sin(phi) give {c['continuous_rmse_waves']:.1e} waves RMS without noise; "
        "under photon noise:",
        "",
        "| photons entering | continuous RMSE (waves) | Cramer-Rao bound (waves) | argmax accuracy |",
        "| --- | --- | --- | --- |",
    ]
    lines += [f"| {row['photons']:.0e} | {row['continuous_rmse_waves']:.2e} | {row['cramer_rao_rms_waves']:.2e} | "
              f"{row['accuracy'] * 100:.2f} % |" for row in c["photon_noise"]]
    lines += [
        "",
        f"- Light on the ten regions: {c['light_on_regions'] * 100:.1f} % of the light entering; mean "
        f"fringe modulation of the regions {c['modulation_mean']:.2f}.",
        "- Lateral shift: the paper does not say which layer moved; every layer is shown, shifted by one "
        "neuron along x (the vacated column is an unpatterned substrate).",
        "- Axial deviation: every gap between successive layers is lengthened by 1.25 mm; the gap to the "
        "photodiodes is unchanged.",
        "",
        "## Figures",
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


__all__ = ["reproduce", "write_evaluation_figures"]
