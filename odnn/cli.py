"""The ``odnn`` sub-commands of the ``piston`` command line (optics and the sensor).

The ``piston`` entry point itself lives in :mod:`agents.cli`, the top layer, which collects
these commands with the environment and controller ones; this module imports nothing above
``odnn``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch


class UserError(Exception):
    """A mistake in what the user asked for: printed as one line, exit status 2."""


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

    telescope = Telescope(dtype=torch.complex128)
    cfg = telescope.config
    pistons = list(args.piston_waves)
    if len(pistons) == 1 and cfg.n_apertures == 2:
        pistons = [0.0, pistons[0]]
    if len(pistons) != cfg.n_apertures:
        raise UserError(
            f"--piston-waves takes 1 or {cfg.n_apertures} values, got {len(args.piston_waves)}"
        )
    if args.aberration_waves < 0:
        raise UserError(f"--aberration-waves must be >= 0, got {args.aberration_waves}")
    if args.zoom < 0:
        raise UserError(f"--zoom must be >= 0, got {args.zoom}")
    if args.out.suffix.lower() != ".png":
        raise UserError(f"--out must name a .png file, got {args.out}")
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
