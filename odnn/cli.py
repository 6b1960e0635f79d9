"""The ``odnn`` sub-commands of the ``piston`` command line (optics and the sensor).

The ``piston`` entry point itself lives in :mod:`agents.cli`, the top layer, which collects
these commands with the environment and controller ones; this module imports nothing above
``odnn``.
"""

from __future__ import annotations

import argparse
import math
import re
from dataclasses import replace
from pathlib import Path

import torch

from .checks import UserError, check_finite, check_output, check_seed


def add_psf_command(sub: argparse._SubParsersAction) -> None:
    """Register ``piston psf``."""
    p = sub.add_parser(
        "psf",
        help="write a PNG of the focal-plane intensity and phase for given pistons and aberrations",
        description="Focal field of the two-aperture telescope on the first layer's grid.",
    )
    p.add_argument("--piston-waves", type=float, nargs="+", default=[0.25],
                   help="piston per sub-aperture in waves; one value is the differential piston, "
                        "applied to the second sub-aperture (default 0.25)")
    p.add_argument("--aberration-waves", type=float, default=0.0,
                   help="RMS of random Zernike (Noll 2..15) aberration per sub-aperture, waves")
    p.add_argument("--seed", type=int, default=0, help="seed of the aberration draw")
    p.add_argument("--zoom", type=int, default=100, help="pixels shown around the axis (0: all)")
    p.add_argument("--out", type=Path, default=Path("psf.png"), help="output PNG path")
    p.set_defaults(func=run_psf)


def run_psf(args: argparse.Namespace) -> None:
    """Compute the focal field and write the figure."""
    from .plotting import focal_plane_figure, save_figure
    from .telescope import Telescope

    if not math.isfinite(args.aberration_waves) or args.aberration_waves < 0:
        raise UserError(f"--aberration-waves must be >= 0 and finite, got {args.aberration_waves}; "
                        "pass the RMS aberration in waves, e.g. 0.05")
    if args.zoom < 0:
        raise UserError(f"--zoom must be >= 0, got {args.zoom}")
    if args.out.suffix.lower() != ".png":
        raise UserError(f"--out must name a .png file, got {args.out}")
    check_output("--out", args.out, example="psf.png")
    check_seed("--seed", args.seed)
    telescope = Telescope(dtype=torch.complex128)
    cfg = telescope.config
    pistons = list(args.piston_waves)
    if len(pistons) == 1 and cfg.n_apertures == 2:
        pistons = [0.0, pistons[0]]
    if len(pistons) != cfg.n_apertures:
        raise UserError(
            f"--piston-waves takes 1 or {cfg.n_apertures} values, got {len(args.piston_waves)}"
        )
    generator = torch.Generator().manual_seed(args.seed)
    aberr = None
    if args.aberration_waves > 0:
        aberr = telescope.random_aberrations(1, args.aberration_waves, generator)
    pist = torch.tensor([pistons], dtype=torch.float64) * cfg.wavelength_m
    field = telescope.focal_field(pist, aberr)[0].numpy()
    title = (f"pistons {pistons} waves, aberration {args.aberration_waves} waves RMS, "
             f"lambda = {cfg.wavelength_m * 1e9:.0f} nm, f = {cfg.focal_length_m} m, B = "
             f"{cfg.baseline_m * 1e3:.0f} mm")
    fig = focal_plane_figure(field, cfg.focal_pitch_m, title, zoom_pixels=args.zoom or None)
    save_figure(fig, args.out)
    print(f"wrote {args.out}")


def add_sensor_commands(sub: argparse._SubParsersAction) -> None:
    """Register ``piston train-odnn``, ``piston evaluate-odnn``, ``piston fit-gains`` and ``piston export-masks``."""
    from .training import TrainConfig

    d = TrainConfig()  # the command's defaults are the configuration's
    t = sub.add_parser("train-odnn", help="train a diffractive piston sensor (8-level phases in the loop)",
                       description="Train the ODNN piston sensor with the paper's recipe and the "
                                   "quantiser in the loop; writes a sensor file atomically.")
    t.add_argument("--out", type=Path, required=True, help="sensor file to write (.pt)")
    t.add_argument("--checkpoint", type=Path, default=None,
                   help="checkpoint written atomically every epoch (default: OUT with .ckpt)")
    t.add_argument("--resume", action="store_true", help="continue from the checkpoint")
    t.add_argument("--epochs", type=int, default=d.epochs)
    t.add_argument("--batch-size", type=int, default=d.batch_size)
    t.add_argument("--lr", type=float, default=d.learning_rate, help="initial AMSGrad learning rate")
    t.add_argument("--no-cosine", action="store_true", help="keep the learning rate constant")
    t.add_argument("--loss", choices=("ce", "template", "mse"), default=d.loss,
                   help="ce: region cross-entropy (default); template: ideal ten-step response; "
                        "mse: the paper's eq. (7)")
    t.add_argument("--ce-temperature", type=float, default=d.ce_temperature)
    t.add_argument("--edge-weight", type=float, default=d.edge_weight,
                   help="weight of the subrange-edge placement term (0: off)")
    t.add_argument("--edge-common-weight", type=float, default=d.edge_common_weight,
                   help="weight of the term on the mean shift of each draw's edges, which gains cannot move "
                        "(0: off, the default)")
    t.add_argument("--efficiency-weight", type=float, default=d.efficiency_weight,
                   help="weight of the light-on-photodiodes term")
    t.add_argument("--crb-weight", type=float, default=d.crb_weight,
                   help="weight of the term on log crb_ratio, the continuous readout's Cramer-Rao bound over the "
                        "ideal two-beam limit (0: off, the default)")
    t.add_argument("--zero-point-weight", type=float, default=d.zero_point_weight,
                   help="weight of the term on each draw's zero-point error, where the continuous readout with "
                        "the design calibration reads zero piston (0: off, the default; on, each step also runs "
                        "the design bench)")
    t.add_argument("--train-gains", action="store_true",
                   help="train the photodiode gains of the brightest-region decision with the layers (ce loss, "
                        "one band); the file keeps them")
    t.add_argument("--gain-lr", type=float, default=d.gain_learning_rate,
                   help="learning rate of the log-gains with --train-gains")
    t.add_argument("--init-phase-range", type=float, default=d.init_phase_range,
                   help="initial phases uniform in [0, R * 2 pi); 0 starts from flat layers")
    t.add_argument("--aberration-waves", type=float, default=d.aberration_waves,
                   help="RMS Zernike aberration drawn during training (waves)")
    t.add_argument("--aberration-groups", type=int, default=d.aberration_groups,
                   help="distinct aberration realisations per batch")
    t.add_argument("--aberration-rms-uniform", action="store_true",
                   help="draw each realisation's RMS uniformly in [0, --aberration-waves) instead of exactly it")
    t.add_argument("--aberration-rms-uniform-fraction", type=float, default=d.aberration_rms_uniform_fraction,
                   help="with --aberration-rms-uniform, the share of realisations whose RMS is drawn (the others "
                        "keep exactly --aberration-waves)")
    t.add_argument("--samples-per-subrange", type=int, default=d.samples_per_subrange)
    t.add_argument("--init-sensor", default=None,
                   help="warm start from this sensor file's layers (a path or a shipped name, e.g. paper-model)")
    add_pixel_arguments(t, default="square")
    t.add_argument("--pad-factor", type=float, default=None,
                   help="propagation window over layer width (default: the smallest wrap-free one, a multiple "
                        "of 0.25, for the gaps and their errors; at least 2 in the point model)")
    v = t.add_argument_group("vaccination (random bench errors per aberration group and step; all off by default)")
    v.add_argument("--shift-neurons", type=float, default=d.shift_neurons,
                   help="lateral shift of each layer, +- neurons (x and y)")
    v.add_argument("--gap-error-m", type=float, default=d.gap_error_m, help="error of each gap, +- metres")
    v.add_argument("--image-motion-neurons", type=float, default=d.image_motion_neurons,
                   help="image motion, +- neurons (x and y)")
    v.add_argument("--level-error", type=float, default=d.level_error,
                   help="relative depth error of each layer's levels, +-")
    v.add_argument("--phase-noise-rad", type=float, default=d.phase_noise_rad,
                   help="RMS per-neuron phase error, radians")
    v.add_argument("--wavelength-error-m", type=float, default=d.wavelength_error_m,
                   help="wavelength detuning, +- metres")
    v.add_argument("--perturbation-probability", type=float, default=d.perturbation_probability,
                   help="chance that each kind of error is present in a draw (1: all at once)")
    t.add_argument("--pupil-distance-m", type=float, default=None,
                   help="train for sub-apertures this far in front of the lens (0: at the lens; default: the "
                        "paper's front focal plane); the file records it and every later reading uses it")
    t.add_argument("--material", default=None,
                   help="the layers' material, for the dispersion of their phases (fused_silica, n-bk7; default: "
                        "none, phases scale as 1 / lambda)")
    t.add_argument("--second-wavelength-m", type=float, default=None,
                   help="train a two-wavelength sensor: the photodiodes also read this band (e.g. 640e-9; needs "
                        "--material); each band trains on its own piston phase, at twice the cost per step")
    t.add_argument("--grid", type=int, default=400, help="neurons per side (paper: 400)")
    t.add_argument("--layers", type=int, default=3)
    t.add_argument("--layer-spacing-m", type=float, default=0.11)
    t.add_argument("--region-size", type=int, default=None, help="region side in neurons")
    t.add_argument("--region-radius", type=int, default=None, help="region ring radius in neurons")
    t.add_argument("--seed", type=int, default=d.seed)
    t.add_argument("--device", default="auto", help="auto (CUDA when available), cpu or cuda")
    t.add_argument("--eval-samples", type=int, default=2000,
                   help="fresh test pistons for the metrics stored in the file (0: skip)")
    t.add_argument("--eval-aberrated-samples", type=int, default=0,
                   help="also store metrics with 0.05 waves RMS aberration on this many pistons")
    t.add_argument("--no-progress", action="store_true")
    t.set_defaults(func=run_train)

    e = sub.add_parser("evaluate-odnn", help="evaluate a trained sensor (accuracy, RMSE/MAE, continuous readout)",
                       description="Accuracy, confusion matrix, bin-centre RMSE and MAE (plain and wrapped), "
                                   "continuous readout under photon noise, figures.")
    e.add_argument("--sensor", default=None,
                   help="sensor file, or a shipped name (robust, paper-model, dual); default: the shipped sensor")
    e.add_argument("--samples", type=int, default=2000)
    e.add_argument("--seed", type=int, default=1)
    e.add_argument("--aberration-waves", type=float, default=0.0)
    e.add_argument("--pistons-per-aberration", type=int, default=1,
                   help="pistons sharing one aberration realisation (1: a fresh one per piston; k > 1 is "
                        "k / 2 times faster, exact by the linearity theorem)")
    add_pixel_arguments(e, default=None)
    e.add_argument("--shift-neurons", type=float, default=0.0,
                   help="lateral shift of one layer in neurons (fractions where the pixel model represents them)")
    e.add_argument("--shift-layer", type=int, default=1, help="which layer is shifted (0 = first)")
    e.add_argument("--shift-axis", choices=("x", "y"), default="x", help="x: along the baseline; y: across it")
    e.add_argument("--axial-shift-m", type=float, default=0.0, help="change of the gaps named by --axial-gap (m)")
    e.add_argument("--axial-gap", default="all",
                   help="which gaps --axial-shift-m changes: all (between layers), 1, 2, ... or out "
                        "(to the photodiodes)")
    e.add_argument("--tilt-neurons", type=float, nargs=2, default=(0.0, 0.0), metavar=("DX", "DY"),
                   help="image motion of the focal field, neurons")
    e.add_argument("--pupil-distance-m", type=float, default=None,
                   help="sub-apertures this far in front of the lens (0: at the lens) instead of the paper's "
                        "front focal plane (adds the lens's quadratic phase)")
    e.add_argument("--rezero", action="store_true",
                   help="score the argmax against the piston plus the measured piston bias")
    f = e.add_argument_group("two-wavelength sensors (the fringe order over many waves; defaults in brackets)")
    f.add_argument("--fringe-samples", type=int, default=None,
                   help="pistons of the fringe-order evaluation [10000]; 0 skips it")
    f.add_argument("--fringe-range-waves", type=float, default=None, help="pistons uniform in +- this many waves [5]")
    f.add_argument("--fringe-photons", type=float, default=None,
                   help="photons entering the telescope per reading in each band [1e5]; 0: noise-free")
    f.add_argument("--fringe-aberration-waves", type=float, default=None,
                   help="RMS aberration per sub-aperture, one realisation per 200 pistons [0.05]")
    f.add_argument("--fringe-calibration", choices=("design", "in-place"), default=None,
                   help="what each band's phase fit reads: the unaberrated design response, or each aberration "
                        "realisation's own (a bench calibrated in place) [design]")
    e.add_argument("--figures", type=Path, default=None, help="directory for the figures")
    e.add_argument("--json", type=Path, default=None, help="write the metrics as JSON")
    e.add_argument("--device", default="auto")
    e.set_defaults(func=run_evaluate)

    g = sub.add_parser("fit-gains", help="set a sensor's photodiode gains so each subrange edge falls where "
                                         "the weighted regions cross",
                       description="Fit the gains of the brightest-region decision (argmax of g_k E_k) on the "
                                   "sensor's noise-free design response, write a copy of the sensor file with "
                                   "them (the layers are unchanged) and its metrics re-evaluated.")
    g.add_argument("--sensor", default=None,
                   help="sensor file, or a shipped name (robust, paper-model, dual); default: the shipped sensor")
    g.add_argument("--out", type=Path, required=True, help="sensor file to write (.pt)")
    g.add_argument("--eval-samples", type=int, default=2000, help="clean pistons of the stored evaluation (0: none)")
    g.add_argument("--eval-aberrated-samples", type=int, default=1000,
                   help="pistons of the stored evaluation with 0.05 waves RMS aberration (0: none)")
    g.add_argument("--seed", type=int, default=None,
                   help="evaluations on seeds SEED + 1 (clean) and SEED + 2 (aberrated), as train-odnn; default: "
                        "the sensor's training seed")
    g.add_argument("--aberration-waves", type=float, default=0.0,
                   help="also fit on --realisations aberration realisations of this RMS (waves), each row of the "
                        "fit weighted as the design's (default 0: the design's response alone)")
    g.add_argument("--realisations", type=int, default=32, help="aberration realisations of the fit (with "
                   "--aberration-waves)")
    g.add_argument("--aberration-seed", type=int, default=777, help="seed of those realisations")
    g.add_argument("--device", default="auto")
    g.set_defaults(func=run_fit_gains)

    x = sub.add_parser("export-masks", help="export the fabricated masks (level maps, PNG, height maps)")
    x.add_argument("--sensor", type=Path, default=None, help="sensor file (default: the shipped one)")
    x.add_argument("--out", type=Path, required=True, help="output directory")
    x.add_argument("--refractive-index", type=float, default=1.46,
                   help="index of the mask material at the design wavelength (default 1.46, fused silica)")
    x.set_defaults(func=run_export)


def add_pixel_arguments(parser: argparse.ArgumentParser, default: str | None) -> None:
    """``--pixels`` and ``--subpixels`` (``default`` None: the sensor file's own model)."""
    from .network import PIXEL_MODELS

    parser.add_argument("--pixels", choices=PIXEL_MODELS, default=default,
                        help="pixel model: square (physical pixels), point (the paper's one sample per neuron), "
                             "block (plain m x m sampling, a cross-check)"
                             + ("" if default else "; default: the model the sensor was trained in"))
    parser.add_argument("--subpixels", type=int, default=None,
                        help="samples per neuron side (default: 1 for point, else the file's or 2, where the "
                             "square model is converged)")


def pixel_model(args: argparse.Namespace, file_pixels: str | None = None, file_subpixels: int | None = None
                ) -> tuple[str, int]:
    """The ``(pixels, subpixels)`` asked for (falling back on a file's model), checked."""
    pixels = args.pixels or file_pixels or "square"
    if args.subpixels is not None:
        subpixels = args.subpixels
    elif pixels == "point":
        subpixels = 1
    elif file_pixels == pixels and file_subpixels is not None:
        subpixels = file_subpixels
    else:
        subpixels = 2
    if not 1 <= subpixels <= 16:
        raise UserError(f"--subpixels must be an integer in 1..16, got {subpixels}")
    if pixels == "point" and subpixels != 1:
        raise UserError(f"--subpixels {subpixels} with --pixels point: the point model samples each neuron once; "
                        "pass --pixels square for physical pixels")
    return pixels, subpixels


def parse_device(name: str) -> torch.device:
    """``--device``: auto, cpu, cuda or cuda:N, refused now when it cannot run here."""
    from .training import pick_device

    if name not in ("auto", "cpu") and not re.fullmatch(r"cuda(:[0-9]+)?", name):
        raise UserError(f"--device must be auto, cpu or cuda (cuda:N for GPU N), got {name!r}")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise UserError("--device cuda was asked for but CUDA is not available; use --device cpu")
    if name.startswith("cuda:") and int(name[5:]) >= torch.cuda.device_count():
        raise UserError(f"--device {name}: this machine has {torch.cuda.device_count()} CUDA device(s), "
                        f"numbered from 0; pass one of them or --device cuda")
    return pick_device(name)


def run_train(args: argparse.Namespace) -> None:
    """``piston train-odnn``."""
    import json
    import shlex

    from .evaluation import EvalConfig, evaluate
    from .network import NetworkConfig, check_bands, window_pad_factor
    from .regions import RegionLayout
    from .sensor import PistonSensor
    from .sensor_io import save_network
    from .telescope import TelescopeConfig
    from .training import TrainConfig, machine_description, train

    if args.out.suffix != ".pt":
        raise UserError(f"--out must end in .pt, got {args.out}")
    check_output("--out", args.out, example="sensor.pt")
    checkpoint = args.checkpoint or args.out.with_suffix(".ckpt")
    if checkpoint.resolve() == args.out.resolve():
        raise UserError(f"--checkpoint {checkpoint} is the --out file; name another file, e.g. "
                        f"{args.out.with_suffix('.ckpt')} (the default)")
    if args.resume and not checkpoint.exists():
        raise UserError(f"--resume: checkpoint {checkpoint} does not exist")
    check_output("--checkpoint", checkpoint, example="sensor.ckpt")
    if args.grid < 32:
        raise UserError(f"--grid must be >= 32, got {args.grid}")
    check_seed("--seed", args.seed)
    for flag, n in (("--eval-samples", args.eval_samples), ("--eval-aberrated-samples", args.eval_aberrated_samples)):
        if n != 0 and n < 10:
            raise UserError(f"{flag} must be 0 (skip) or >= 10, got {n}; pass a number of test pistons")
    device = parse_device(args.device)
    # A smaller grid keeps the 15 um neurons and shrinks the pupil grid with it (lambda f / (N dx)).
    telescope = TelescopeConfig(grid_n=args.grid) if args.grid != 400 else TelescopeConfig()
    if args.pupil_distance_m is not None:
        check_finite("--pupil-distance-m", args.pupil_distance_m, 0.0, fix="pass the pupil-to-lens distance in metres")
        telescope = replace(telescope, pupil_distance_m=args.pupil_distance_m)
    regions = RegionLayout.for_grid(args.grid, args.region_size, args.region_radius)
    check_finite("--layer-spacing-m", args.layer_spacing_m, 0.0, low_open=True,
                 fix="pass the gap between layers in metres (paper: 0.11)")
    for flag in ("--shift-neurons", "--gap-error-m", "--image-motion-neurons", "--level-error", "--phase-noise-rad",
                 "--wavelength-error-m"):
        check_finite(flag, getattr(args, flag[2:].replace("-", "_")), 0.0,
                     fix="pass a non-negative range (0 turns it off)")
    init_sensor = None
    if args.init_sensor is not None:
        from .sensor_io import resolve_sensor, sensor_metadata

        init_sensor = str(resolve_sensor(args.init_sensor))
        sensor_metadata(init_sensor)  # a missing or corrupt file fails here, before any work
    pixels, subpixels = pixel_model(args)
    # Room for the light over the longest gap: the vaccinated gap error and the 1.25 mm axial study.
    longest = args.layer_spacing_m + max(args.gap_error_m, 1.5e-3)
    if args.second_wavelength_m is not None:
        check_finite("--second-wavelength-m", args.second_wavelength_m, 0.0, low_open=True,
                     fix="pass the second band's wavelength in metres, e.g. 640e-9")
    if args.pad_factor is not None:
        pad = check_finite("--pad-factor", args.pad_factor, 1.0, fix="pass the window over the layer width, e.g. 2")
    else:  # the window also holds the steeper light of a longer second band
        longer = max(0.0, (args.second_wavelength_m or 0.0) - telescope.wavelength_m)
        pad = window_pad_factor(telescope, pixels, subpixels, longest, shift_neurons=args.shift_neurons,
                                wavelength_error_m=args.wavelength_error_m + longer)
    try:
        net_cfg = NetworkConfig(n_layers=args.layers, layer_spacing_m=args.layer_spacing_m, regions=regions,
                                pad_factor=pad, pixels=pixels, subpixels=subpixels, material=args.material,
                                second_wavelength_m=args.second_wavelength_m)
        check_bands(telescope, net_cfg)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    cfg = TrainConfig(
        epochs=args.epochs, batch_size=args.batch_size, learning_rate=args.lr, cosine_decay=not args.no_cosine,
        loss=args.loss, ce_temperature=args.ce_temperature, edge_weight=args.edge_weight,
        edge_common_weight=args.edge_common_weight, crb_weight=args.crb_weight,
        zero_point_weight=args.zero_point_weight,
        efficiency_weight=args.efficiency_weight, init_phase_range=args.init_phase_range,
        init_sensor=init_sensor, aberration_waves=args.aberration_waves,
        aberration_groups=args.aberration_groups, aberration_rms_uniform=args.aberration_rms_uniform,
        aberration_rms_uniform_fraction=args.aberration_rms_uniform_fraction,
        samples_per_subrange=args.samples_per_subrange, seed=args.seed,
        shift_neurons=args.shift_neurons, gap_error_m=args.gap_error_m,
        image_motion_neurons=args.image_motion_neurons, level_error=args.level_error,
        phase_noise_rad=args.phase_noise_rad, wavelength_error_m=args.wavelength_error_m,
        perturbation_probability=args.perturbation_probability, train_gains=args.train_gains,
        gain_learning_rate=args.gain_lr,
    )
    result = train(telescope, net_cfg, cfg, device=device, checkpoint=checkpoint, resume=args.resume,
                   progress=not args.no_progress)
    metrics: dict = {"history": result.history}
    if args.eval_samples:
        sensor = PistonSensor(result.network)
        clean = evaluate(sensor, EvalConfig(samples=args.eval_samples, seed=cfg.seed + 1))
        metrics["evaluation"] = {k: v for k, v in clean.metrics.items() if k != "config"}
    if args.eval_aberrated_samples:
        dirty = evaluate(PistonSensor(result.network),
                         EvalConfig(samples=args.eval_aberrated_samples, seed=cfg.seed + 2, aberration_waves=0.05))
        metrics["evaluation_aberrated_0.05"] = {k: v for k, v in dirty.metrics.items() if k != "config"}
    if args.second_wavelength_m is not None and args.eval_samples:
        from .two_wavelength import FringeEvalConfig, evaluate_two_wavelength

        metrics["two_wavelength"] = evaluate_two_wavelength(PistonSensor(result.network),
                                                            FringeEvalConfig(seed=cfg.seed + 3))
    training = {
        "command": "piston " + shlex.join(args.argv),
        "config": {k: v for k, v in vars(args).items() if k != "func" and not isinstance(v, Path)}
        | {"out": str(args.out)},
        "train_config": cfg.__dict__,
        "seconds": result.seconds,
        "machine": machine_description(),
        "device": str(device),
        "model": net_cfg.describe(),
    }
    if init_sensor is not None:
        from .sensor_io import sensor_metadata

        source = sensor_metadata(init_sensor)
        training["init_sensor"] = {"path": init_sensor, "sha256": source["sha256"],
                                   "command": source["training"].get("command"),
                                   "seconds": source["training"].get("seconds")}
    digest = save_network(result.network, args.out, metrics=metrics, training=training)
    summary = {"out": str(args.out), "sha256": digest, "seconds": round(result.seconds, 1)}
    if "evaluation" in metrics:
        summary |= {k: metrics["evaluation"][k] for k in ("accuracy", "rmse_waves", "mae_waves",
                                                            "continuous_rmse_waves")}
    print(json.dumps(summary))


def run_evaluate(args: argparse.Namespace) -> None:
    """``piston evaluate-odnn``."""
    import json

    from .evaluation import EvalConfig, evaluate
    from .io import atomic_write_text
    from .report import write_evaluation_figures
    from .sensor import PistonSensor
    from .sensor_io import load_sensor, read_sensor_file, resolve_sensor

    check_seed("--seed", args.seed)
    if args.figures is not None:
        check_output("--figures", args.figures, directory=True)
    if args.json is not None:
        check_output("--json", args.json, example="metrics.json")
    device = parse_device(args.device)
    path = resolve_sensor(args.sensor)
    stored = read_sensor_file(path)["network"]  # a missing, corrupt or unknown sensor fails here
    pixels, subpixels = pixel_model(args, stored.get("pixels", "point"), stored.get("subpixels", 1))
    check_finite("--shift-neurons", args.shift_neurons)
    check_finite("--axial-shift-m", args.axial_shift_m)
    for t in args.tilt_neurons:
        check_finite("--tilt-neurons", t)
    if args.pupil_distance_m is not None:
        check_finite("--pupil-distance-m", args.pupil_distance_m, 0.0, fix="pass the pupil-to-lens distance in metres")
    config = EvalConfig(samples=args.samples, seed=args.seed, aberration_waves=args.aberration_waves,
                        shift_neurons=args.shift_neurons, shift_layer=args.shift_layer, shift_axis=args.shift_axis,
                        axial_shift_m=args.axial_shift_m, axial_gap=args.axial_gap,
                        tilt_neurons=tuple(args.tilt_neurons), rezero=args.rezero,
                        pistons_per_aberration=args.pistons_per_aberration)
    fringe_flags = {"samples": args.fringe_samples, "range_waves": args.fringe_range_waves,
                    "photons": args.fringe_photons, "aberration_waves": args.fringe_aberration_waves,
                    "calibration": args.fringe_calibration}
    two_bands = stored.get("second_wavelength_m") is not None
    if not two_bands and any(v is not None for v in fringe_flags.values()):
        raise UserError(f"{path} reads one band; the --fringe-* options evaluate two-wavelength sensors (trained "
                        "with --second-wavelength-m, e.g. --sensor dual): drop them")
    fringe = None
    if two_bands and args.fringe_samples != 0:
        from .two_wavelength import FringeEvalConfig

        for flag in ("range_waves", "photons", "aberration_waves"):
            if fringe_flags[flag] is not None:
                check_finite(f"--fringe-{flag.replace('_', '-')}", fringe_flags[flag], 0.0)
        try:
            fringe = FringeEvalConfig(seed=args.seed, **{k: v for k, v in fringe_flags.items() if v is not None})
        except ValueError as exc:
            raise UserError(f"--fringe-*: {exc}") from None
    sensor = load_sensor(path, device=device, pixels=pixels, subpixels=subpixels)
    if args.pupil_distance_m is not None:
        telescope = replace(sensor.network.telescope, pupil_distance_m=args.pupil_distance_m)
        sensor = PistonSensor(sensor.network.clone(telescope=telescope), device=device)
    # A layer or gap that does not exist, or a shift the pixel model cannot represent, fails before any work.
    sensor.network.check_perturbation(config.perturbation(sensor.network.config.n_layers))
    result = evaluate(sensor, config)
    m = result.metrics
    print(f"{sensor.network.config.describe()}: accuracy {m['accuracy']:.4f}  RMSE {m['rmse_waves']:.4f} "
          f"(wrapped {m['rmse_wrapped_waves']:.4f})  MAE {m['mae_waves']:.4f} (wrapped {m['mae_wrapped_waves']:.4f})"
          "  waves")
    print(f"piston bias {m['piston_bias_waves']:+.4f} waves; accuracy re-zeroed {m['accuracy_rezeroed']:.4f}")
    print(f"accuracy with equal photodiode gains {m['accuracy_equal_gains']:.4f}; with gains calibrated in place "
          f"(re-zeroed) {m['accuracy_in_place']:.4f}")
    print(f"light on the regions {m['light_on_regions'] * 100:.2f} %  modulation {m['modulation_mean']:.3f}  "
          f"crb_ratio {m['crb_ratio']:.2f}")
    print(f"continuous readout RMSE {m['continuous_rmse_waves']:.2e} waves without noise; "
          f"bin-centre floor {m['bin_floor_rmse_waves']:.4f}")
    if "lock_bias_rms_waves" in m:
        low, high = m["lock_bias_rms_ci_waves"]
        print(f"zero-point error on {m['lock_bias_realisations']} aberrated benches (design calibration, the loop's "
              f"floor): RMS {m['lock_bias_rms_waves']:.2e} waves [{low:.2e}, {high:.2e}], mean "
              f"{m['lock_bias_mean_waves']:+.2e}")
        missing = f" ({m['edge_crossings_missing']} edges never cross)" if m["edge_crossings_missing"] else ""
        print(f"decision edges moved by the aberrations: RMS {m['edge_shift_rms_waves']:.2e} waves, their common "
              f"part {m['edge_shift_common_rms_waves']:.2e}; unaberrated edges off the design by "
              f"{m['edge_misplacement_rms_waves']:.2e}{missing}")
        ci, ci0 = m["accuracy_in_place_per_bench_ci"], m["accuracy_in_place_per_bench_rezeroed_ci"]
        print(f"gains calibrated in place on each aberrated bench: accuracy {m['accuracy_in_place_per_bench']:.4f} "
              f"[{ci[0]:.4f}, {ci[1]:.4f}]; re-zeroed by the bench's common edge shift "
              f"({m['edge_common_in_place_rms_waves']:.2e} waves RMS) {m['accuracy_in_place_per_bench_rezeroed']:.4f} "
              f"[{ci0[0]:.4f}, {ci0[1]:.4f}]")
    for row in m["photon_noise"]:
        print(f"  {row['photons']:>9.0f} photons: continuous RMSE {row['continuous_rmse_waves']:.2e}  "
              f"Cramer-Rao {row['cramer_rao_rms_waves']:.2e}  accuracy {row['accuracy']:.4f}")
    if fringe is not None:
        from .two_wavelength import evaluate_two_wavelength

        two = evaluate_two_wavelength(result.extras["sensor"], fringe)  # the device under test of the bench
        m["two_wavelength"] = two
        bands = " and ".join(f"{w * 1e9:g}" for w in two["wavelengths_m"])
        low, high = two["fringe_order_error_rate_95"]
        print(f"two wavelengths, {bands} nm ({two['material']}): synthetic wavelength "
              f"{two['synthetic_wavelength_m'] * 1e6:.2f} um, unambiguous over +-{two['unambiguous_range_waves']:.1f} "
              f"waves; over +-{fringe.range_waves:g} waves at {fringe.photons:.0e} photons per band and "
              f"{fringe.aberration_waves:g} waves of aberration, {fringe.calibration} calibration: fringe-order errors "
              f"{two['fringe_order_errors']} of "
              f"{fringe.samples} ({two['fringe_order_error_rate'] * 100:.3f} %, 95 % interval {low * 100:.3f}-"
              f"{high * 100:.3f} %), piston RMSE {two['piston_rmse_waves']:.4f} waves on the right order")
        for band in two["bands"]:
            print(f"  {band['wavelength_m'] * 1e9:g} nm: accuracy {band['accuracy']:.4f} (gains in place "
                  f"{band['accuracy_in_place']:.4f}), phase RMSE {band['phase_rmse_waves']:.4f} waves, light "
                  f"{band['light_on_regions'] * 100:.2f} %, modulation {band['modulation_mean']:.3f}, crb_ratio "
                  f"{band['crb_ratio']:.2f}")
    if args.figures is not None:
        for path in write_evaluation_figures(result, args.figures):
            print(f"wrote {path}")
    if args.json is not None:
        atomic_write_text(args.json, json.dumps(m, indent=2))
        print(f"wrote {args.json}")


def run_fit_gains(args: argparse.Namespace) -> None:
    """``piston fit-gains``."""
    import json
    import shlex
    import time

    from .evaluation import EvalConfig, evaluate
    from .readout import fit_region_gains, gain_accuracy
    from .sensor import PistonSensor, SensorResponse
    from .sensor_io import load_network, read_sensor_file, resolve_sensor, save_network
    from .training import machine_description

    if args.out.suffix != ".pt":
        raise UserError(f"--out must end in .pt, got {args.out}")
    check_output("--out", args.out, example="sensor.pt")
    for flag, value in (("--eval-samples", args.eval_samples),
                        ("--eval-aberrated-samples", args.eval_aberrated_samples)):
        if value != 0 and value < 10:
            raise UserError(f"{flag} must be 0 (no evaluation) or at least 10, got {value}")
    path = resolve_sensor(args.sensor)
    payload = read_sensor_file(path)  # a missing, corrupt or unknown sensor fails here
    if args.out.resolve() == path.resolve():
        raise UserError(f"--out {args.out} is the sensor being read; write the copy to another file")
    training = dict(payload.get("training") or {})
    seed = args.seed if args.seed is not None else int((training.get("train_config") or {}).get("seed", 0))
    check_seed("--seed", seed)
    check_finite("--aberration-waves", args.aberration_waves, 0.0)
    if args.aberration_waves > 0.5:
        raise UserError(f"--aberration-waves must be at most 0.5 waves RMS, got {args.aberration_waves}")
    if args.aberration_waves and args.realisations < 1:
        raise UserError(f"--realisations must be at least 1 with --aberration-waves, got {args.realisations}")
    check_seed("--aberration-seed", args.aberration_seed)
    device = parse_device(args.device)
    start = time.perf_counter()
    network = load_network(path, device=device)  # in the pixel model it was trained in
    piston = PistonSensor(network)
    design = piston.calibrate()
    fitted_on = f"the design's noise-free response ({network.config.describe()}, no aberration)"
    rows = design
    if args.aberration_waves:
        aberrations = piston.telescope.random_aberrations(args.realisations, args.aberration_waves,
                                                          torch.Generator().manual_seed(args.aberration_seed))
        realisations = piston.calibrate_realisations(aberrations)
        rows = SensorResponse(*(torch.cat([getattr(design, k).cpu(), getattr(realisations, k)])
                                for k in ("a", "b", "c")))
        fitted_on += (f" and {args.realisations} realisations of {args.aberration_waves:g} waves RMS aberration "
                      f"(seed {args.aberration_seed}), rows equally weighted")
    gains = fit_region_gains(rows)
    regions = replace(network.config.regions, gains=gains)
    network = network.clone(replace(network.config, regions=regions))
    sensor = PistonSensor(network)
    metrics: dict = {k: v for k, v in (payload.get("metrics") or {}).items() if k == "history"}
    if args.eval_samples:
        clean = evaluate(sensor, EvalConfig(samples=args.eval_samples, seed=seed + 1))
        metrics["evaluation"] = {k: v for k, v in clean.metrics.items() if k != "config"}
    if args.eval_aberrated_samples:
        dirty = evaluate(sensor, EvalConfig(samples=args.eval_aberrated_samples, seed=seed + 2, aberration_waves=0.05))
        metrics["evaluation_aberrated_0.05"] = {k: v for k, v in dirty.metrics.items() if k != "config"}
    training["region_gains"] = {
        "command": "piston " + shlex.join(args.argv),
        "source": {"path": str(path), "sha256": payload["sha256"]},
        "fitted_on": fitted_on,
        "grid_accuracy_equal_gains": gain_accuracy(design),  # on the design's response
        "grid_accuracy": gain_accuracy(design, gains),
        "seconds": time.perf_counter() - start,
        "machine": machine_description(),
    }
    if rows is not design:  # and on every row of the fit
        training["region_gains"] |= {"fitted_rows_accuracy_equal_gains": gain_accuracy(rows),
                                     "fitted_rows_accuracy": gain_accuracy(rows, gains)}
    digest = save_network(network, args.out, metrics=metrics, training=training)
    summary = {"out": str(args.out), "sha256": digest, "gains": [round(g, 4) for g in gains],
               "grid_accuracy_equal_gains": training["region_gains"]["grid_accuracy_equal_gains"],
               "grid_accuracy": training["region_gains"]["grid_accuracy"]}
    summary |= {k: v for k, v in training["region_gains"].items() if k.startswith("fitted_rows")}
    if "evaluation" in metrics:
        summary |= {k: metrics["evaluation"][k] for k in ("accuracy", "accuracy_equal_gains")}
    print(json.dumps(summary))


def run_export(args: argparse.Namespace) -> None:
    """``piston export-masks``."""
    from .export import check_refractive_index, export_masks
    from .sensor_io import load_network

    try:
        n = check_refractive_index(args.refractive_index)
    except ValueError:
        raise UserError(f"--refractive-index must be a finite number > 1 (a material denser than air), got "
                        f"{args.refractive_index}; pass the mask material's index at the design wavelength "
                        "(fused silica: 1.46)") from None
    check_output("--out", args.out, directory=True)
    for path in export_masks(load_network(args.sensor), args.out, n):
        print(f"wrote {path}")


def add_reproduce_command(sub: argparse._SubParsersAction) -> None:
    """Register ``piston reproduce``."""
    r = sub.add_parser("reproduce", help="regenerate the paper-reproduction report",
                       description="Table of the paper's values against ours, with figures, written to --out.")
    r.add_argument("--out", type=Path, default=Path("docs/reproduction"))
    r.add_argument("--quick", action="store_true", help="small grid and budget: checks the pipeline (CI)")
    r.add_argument("--paper-sensor", default=None,
                   help="the paper-model sensor (a path or shipped name; default: the shipped paper-model)")
    r.add_argument("--robust-sensor", default=None,
                   help="the robust sensor (a path or shipped name; default: the shipped robust sensor)")
    r.add_argument("--device", default="auto")
    r.add_argument("--no-progress", action="store_true")
    r.set_defaults(func=run_reproduce)


def run_reproduce(args: argparse.Namespace) -> None:
    """``piston reproduce``."""
    from .report import reproduce
    from .sensor_io import sensor_metadata

    device = parse_device(args.device)
    for flag, value in (("--paper-sensor", args.paper_sensor), ("--robust-sensor", args.robust_sensor)):
        if args.quick and value is not None:
            raise UserError(f"{flag} {value} has no effect with --quick (which trains its own small sensors); "
                            "drop one of the two")
    check_output("--out", args.out, directory=True)
    if not args.quick:  # a missing or corrupt file fails here, before --out is created
        sensor_metadata(args.paper_sensor or "paper-model")
        sensor_metadata(args.robust_sensor or "robust")
    results = reproduce(args.out, quick=args.quick, device=device, progress=not args.no_progress,
                        paper_sensor=args.paper_sensor, robust_sensor=args.robust_sensor)
    keys = list(results["columns"])
    for row in results["rows"]:
        print(f"{row['quantity'][:60]:<60} paper {row['paper']:<16} " + " | ".join(row[k] for k in keys))
    print(f"wrote {args.out / 'README.md'} ({results['seconds']:.0f} s)")
