"""The sparse-aperture telescope: pupil, piston, Zernike aberrations and the focal field.

Array layout: pupil maps are ``(n_apertures, N, N)`` real; per-sub-aperture focal fields are
``(batch, n_apertures, N, N)`` complex; a combined focal field is ``(batch, N, N)`` complex.
Row index = y, column index = x, optical axis at index ``(N // 2, N // 2)``.

Sampling: the pupil grid has ``N`` samples at pitch ``lambda f / (N dx)`` so that a plain FFT
lands exactly on the focal grid of ``N`` samples at pitch ``dx`` (the first diffractive layer).
For the paper's system (600 nm, f = 2 m, N = 400, dx = 15 um) the pupil pitch is 0.2 mm and a
10 mm sub-aperture spans 50 samples.

Energy: focal fields are normalised so that the total energy ``sum |U|^2`` of the full pupil
is 1. Sub-apertures do not overlap, so the cross terms vanish in the pupil and (by Parseval)
on the whole focal grid: the energy is 1 for every piston.

Sign convention: the field of sub-aperture ``j`` carries ``exp(+i 2 pi p_j / lambda)`` for a
piston ``p_j`` (metres of OPD). With the far-field kernel ``exp(-i 2 pi x u / (lambda f))``,
the fringes of two sub-apertures move towards the sub-aperture whose piston increases: a
piston ``p`` on the sub-aperture at ``+B/2`` (``x > 0``) shifts the fringe pattern by
``+p f / B`` along ``x``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch

from .checks import require_int, require_non_negative, require_positive, require_real
from .fourier import centered_coordinates, centered_fft2
from .propagation import pad_to
from .zernike import DEFAULT_NOLL_INDICES, random_zernike_coefficients, zernike_basis


@dataclass(frozen=True)
class TelescopeConfig:
    """Geometry of a sparse-aperture telescope and of its focal-plane grid (SI units).

    Attributes:
        wavelength_m: Monochromatic wavelength in metres (paper: 600 nm).
        focal_length_m: Focal length of the combining optics in metres (paper: 2 m).
        aperture_diameters_m: Diameter of each circular sub-aperture in metres (paper: 10 mm).
        aperture_centers_m: ``(x, y)`` centre of each sub-aperture in metres in the pupil;
            default 20 mm centre to centre along x (docs/PHYSICS.md; the paper is silent).
        grid_n: Samples per side of the focal grid, which is the first layer (paper: 400).
        focal_pitch_m: Focal-plane sample pitch in metres, the neuron size (paper: 15 um).
        supersample: Sub-samples per pupil pixel side used to anti-alias aperture edges:
            each pixel's transmission is its covered area fraction, so results change
            smoothly with sub-pixel geometry.
        noll_indices: Zernike modes available for aberrations (paper: Noll 2..15).
        pupil_distance_m: Distance from the sub-apertures to the lens, metres. ``None`` (the
            paper's model) puts them in the front focal plane, where the focal field is a pure
            Fourier transform; any other distance ``d`` adds the quadratic phase
            ``pi (1 - d / f) rho^2 / (lambda f)`` at focal radius ``rho`` (Goodman, *Introduction
            to Fourier Optics*, eq. 5-19); ``0`` is sub-apertures at the lens (2.6 rad at 1 mm).
    """

    wavelength_m: float = 600e-9
    focal_length_m: float = 2.0
    aperture_diameters_m: tuple[float, ...] = (10e-3, 10e-3)
    aperture_centers_m: tuple[tuple[float, float], ...] = ((-10e-3, 0.0), (10e-3, 0.0))
    grid_n: int = 400
    focal_pitch_m: float = 15e-6
    supersample: int = 8
    noll_indices: tuple[int, ...] = field(default=DEFAULT_NOLL_INDICES)
    pupil_distance_m: float | None = None

    def __post_init__(self) -> None:
        if self.pupil_distance_m is not None:
            require_non_negative("pupil_distance_m", self.pupil_distance_m, "m")
        require_positive("wavelength_m", self.wavelength_m, "m", "The paper uses 600e-9.")
        require_positive("focal_length_m", self.focal_length_m, "m", "The paper uses 2.0.")
        require_positive("focal_pitch_m", self.focal_pitch_m, "m", "The paper uses 15e-6.")
        require_int("grid_n", self.grid_n, minimum=8, maximum=8192)  # 8192^2 complex64 fields are 0.5 GB each
        require_int("supersample", self.supersample, minimum=1, maximum=64)
        diameters = tuple(self.aperture_diameters_m)
        centers = tuple(tuple(c) for c in self.aperture_centers_m)
        object.__setattr__(self, "aperture_diameters_m", diameters)
        object.__setattr__(self, "aperture_centers_m", centers)
        object.__setattr__(self, "noll_indices", tuple(self.noll_indices))
        if len(diameters) == 0:
            raise ValueError("aperture_diameters_m is empty; give at least one sub-aperture diameter")
        if len(diameters) != len(centers):
            raise ValueError(
                f"aperture_diameters_m has {len(diameters)} entries but aperture_centers_m has "
                f"{len(centers)}; give one centre (x, y) per diameter"
            )
        for i, d in enumerate(diameters):
            require_positive(f"aperture_diameters_m[{i}]", d, "m")
        for i, c in enumerate(centers):
            if len(c) != 2:
                raise ValueError(f"aperture_centers_m[{i}] = {c!r} must be an (x, y) pair in metres")
            require_real(f"aperture_centers_m[{i}][0]", c[0])
            require_real(f"aperture_centers_m[{i}][1]", c[1])
        for j in self.noll_indices:
            require_int("noll_indices entry", j, minimum=2)
        half = self.pupil_extent_m / 2
        for i, (d, c) in enumerate(zip(diameters, centers, strict=True)):
            reach = max(abs(c[0]), abs(c[1])) + d / 2
            if reach > half - self.pupil_pitch_m:
                raise ValueError(
                    f"sub-aperture {i} (centre {c} m, diameter {d} m) reaches {reach:.4g} m from the "
                    f"axis but the pupil grid only spans +-{half:.4g} m (= lambda f / (2 dx)); "
                    "move it inwards, or decrease focal_pitch_m"
                )
        nyquist = self.wavelength_m * self.focal_length_m / (2 * self.focal_pitch_m)
        for i in range(len(diameters)):
            for j in range(i + 1, len(diameters)):
                sep = math.dist(centers[i], centers[j])
                if sep < (diameters[i] + diameters[j]) / 2:
                    raise ValueError(
                        f"sub-apertures {i} and {j} overlap: centres {sep:.4g} m apart but radii sum "
                        f"to {(diameters[i] + diameters[j]) / 2:.4g} m; move them apart or shrink them"
                    )
                span = sep + (diameters[i] + diameters[j]) / 2
                if span > nyquist * (1 + 1e-12):
                    raise ValueError(
                        f"sub-apertures {i} and {j} span {span:.4g} m (separation + mean diameter) "
                        f"but focal-plane Nyquist sampling allows at most lambda f / (2 dx) = "
                        f"{nyquist:.4g} m; reduce the separation, or decrease focal_pitch_m"
                    )

    @property
    def n_apertures(self) -> int:
        """Number of sub-apertures."""
        return len(self.aperture_diameters_m)

    @property
    def pupil_pitch_m(self) -> float:
        """Pupil sample pitch ``lambda f / (N dx)`` that makes the FFT land on the focal grid."""
        return self.wavelength_m * self.focal_length_m / (self.grid_n * self.focal_pitch_m)

    @property
    def pupil_extent_m(self) -> float:
        """Side of the pupil grid in metres (``lambda f / dx``)."""
        return self.grid_n * self.pupil_pitch_m

    @property
    def baseline_m(self) -> float:
        """Centre-to-centre distance of the first two sub-apertures (0 for one aperture)."""
        if self.n_apertures < 2:
            return 0.0
        return math.dist(self.aperture_centers_m[0], self.aperture_centers_m[1])

    @property
    def n_modes(self) -> int:
        """Number of Zernike modes per sub-aperture."""
        return len(self.noll_indices)


def waves_to_m(waves: torch.Tensor | float, wavelength_m: float) -> torch.Tensor | float:
    """Convert an optical path difference in waves to metres."""
    return waves * wavelength_m


def m_to_waves(opd_m: torch.Tensor | float, wavelength_m: float) -> torch.Tensor | float:
    """Convert an optical path difference in metres to waves."""
    return opd_m / wavelength_m


def circular_aperture(
    x_m: torch.Tensor,
    y_m: torch.Tensor,
    center_m: tuple[float, float],
    diameter_m: float,
    pitch_m: float,
    supersample: int = 8,
) -> torch.Tensor:
    """Anti-aliased transmission of a circular aperture on a square grid.

    Each pixel's value is the fraction of its area inside the circle, estimated on
    ``supersample x supersample`` sub-samples (pixels far from the edge are exactly 0 or 1).

    Args:
        x_m: Pixel-centre x coordinates ``(H, W)`` in metres.
        y_m: Pixel-centre y coordinates ``(H, W)`` in metres.
        center_m: Aperture centre ``(x, y)`` in metres.
        diameter_m: Aperture diameter in metres.
        pitch_m: Pixel pitch in metres.
        supersample: Sub-samples per pixel side.

    Returns:
        ``(H, W)`` transmission in [0, 1], dtype of ``x_m``.
    """
    radius = require_positive("diameter_m", diameter_m, "m") / 2
    pitch_m = require_positive("pitch_m", pitch_m, "m")
    s = require_int("supersample", supersample, minimum=1)
    offsets = (torch.arange(s, dtype=x_m.dtype, device=x_m.device) + 0.5) / s - 0.5
    sx = x_m[..., None, None] - center_m[0] + offsets[None, :] * pitch_m  # (H, W, 1, s)
    sy = y_m[..., None, None] - center_m[1] + offsets[:, None] * pitch_m  # (H, W, s, 1)
    inside = (sx**2 + sy**2) <= radius**2
    return inside.to(x_m.dtype).mean(dim=(-2, -1))


@dataclass(frozen=True)
class FieldSampling:
    """A centred square grid of focal-plane samples: sample ``i`` sits at ``(i - n // 2) * pitch_m +
    offset_m`` along x and along y (metres).

    The point model of the network samples the focal field once per neuron (``n = grid_n``,
    ``pitch_m = focal_pitch_m``); physical pixels sample it finer, over a padded window.
    """

    n: int
    pitch_m: float
    offset_m: float = 0.0

    def __post_init__(self) -> None:
        require_int("n", self.n, minimum=2)
        require_positive("pitch_m", self.pitch_m, "m")
        require_real("offset_m", self.offset_m)


class Telescope:
    """A sparse-aperture telescope that produces focal fields on the first layer's grid.

    Pupil masks and Zernike bases are computed once per instance (on ``device`` in
    ``real_dtype``), on the smallest centred square of the pupil grid that holds every
    sub-aperture, and reused by every call; fields are that pupil zero-padded to the full grid
    and Fourier transformed, so any focal sampling is exact (no interpolation).

    Args:
        config: Geometry; the paper's two-aperture system by default.
        dtype: Complex dtype of the fields (``torch.complex64`` or ``torch.complex128``).
        device: Torch device for cached maps and outputs.
        sampling: Focal-plane samples to produce (default: one per neuron of ``config``, i.e.
            ``grid_n`` samples at ``focal_pitch_m``). The pupil is sampled at
            ``lambda f / (n pitch)`` so that the FFT lands on exactly these samples.
    """

    def __init__(
        self,
        config: TelescopeConfig | None = None,
        dtype: torch.dtype = torch.complex64,
        device: torch.device | str | None = None,
        sampling: FieldSampling | None = None,
    ) -> None:
        if dtype not in (torch.complex64, torch.complex128):
            raise ValueError(f"dtype must be torch.complex64 or torch.complex128, got {dtype}")
        self.config = config if config is not None else TelescopeConfig()
        self.dtype = dtype
        self.real_dtype = torch.float32 if dtype == torch.complex64 else torch.float64
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        cfg = self.config
        self.sampling = sampling if sampling is not None else FieldSampling(cfg.grid_n, cfg.focal_pitch_m)
        pitch = self.pupil_pitch_m
        reach = max(max(abs(c[0]), abs(c[1])) + d / 2
                    for d, c in zip(cfg.aperture_diameters_m, cfg.aperture_centers_m, strict=True))
        if reach > (self.sampling.n // 2 - 1) * pitch:
            raise ValueError(
                f"the sub-apertures reach {reach:.4g} m from the axis but a focal sampling of {self.sampling.n} "
                f"samples at {self.sampling.pitch_m:.4g} m spans a pupil of only "
                f"+-{self.sampling.n // 2 * pitch:.4g} m; "
                "sample the focal plane finer"
            )
        # The compact pupil grid: every sub-aperture plus two samples of margin, centred like the full grid.
        n_c = min(self.sampling.n, 2 * (math.ceil(reach / pitch) + 2))
        coords = centered_coordinates(n_c, pitch)
        y_m, x_m = torch.meshgrid(coords, coords, indexing="ij")  # (n_c, n_c) each, float64
        coverage = torch.stack([
            circular_aperture(x_m, y_m, c, d, pitch, cfg.supersample)
            for d, c in zip(cfg.aperture_diameters_m, cfg.aperture_centers_m, strict=True)
        ])  # (n_apertures, n_c, n_c), area fraction of each pixel inside each sub-aperture
        # Normalise so that the full pupil carries unit energy; FFT is unitary ("ortho").
        pupils = coverage / coverage.pow(2).sum().sqrt()
        if cfg.n_modes:
            basis = torch.stack([
                zernike_basis(cfg.noll_indices, x_m, y_m, c, d, pitch, cfg.supersample)
                for d, c in zip(cfg.aperture_diameters_m, cfg.aperture_centers_m, strict=True)
            ])  # (n_apertures, n_modes, n_c, n_c)
            # A sampled mode's RMS over the grey-edged pupil differs from the continuous 1 by
            # up to ~1 % for Noll 11 on 50 samples across; rescale each so that the RMS on the
            # grid, which is what the light sees, is exactly 1. The correction is kept for tests.
            w = coverage / coverage.sum(dim=(-2, -1), keepdim=True)
            rms = torch.einsum("amyx,ayx->am", basis**2, w).sqrt()
            basis = basis / rms[..., None, None]
        else:
            basis = torch.zeros(cfg.n_apertures, 0, n_c, n_c, dtype=torch.float64)
            rms = torch.ones(cfg.n_apertures, 0, dtype=torch.float64)
        self.zernike_sampling_rms = rms  # (n_apertures, n_modes), RMS of the analytic modes on the grid
        self.pupil_coordinates_m = coords  # (n_c,) float64, the compact pupil grid along x and y
        self.pupil = pupils.to(self.device, self.real_dtype)  # (n_apertures, n_c, n_c)
        self.zernike_basis = basis.to(self.device, self.real_dtype)  # (n_apertures, n_modes, n_c, n_c)
        self._lens_phase: torch.Tensor | None = None

    @property
    def pupil_pitch_m(self) -> float:
        """Pupil sample pitch ``lambda f / (n pitch)`` that makes the FFT land on :attr:`sampling`."""
        return self.config.wavelength_m * self.config.focal_length_m / (self.sampling.n * self.sampling.pitch_m)

    def focal_coordinates_m(self) -> torch.Tensor:
        """``(n,)`` float64 positions of the focal samples along x (and y), metres."""
        s = self.sampling
        return centered_coordinates(s.n, s.pitch_m) + s.offset_m

    def lens_phase(self) -> torch.Tensor | None:
        """``(n, n)`` phasor of the lens's quadratic phase on the focal samples (Goodman eq. 5-19),
        ``exp(i pi (1 - d / f) rho^2 / (lambda f))`` for a pupil ``d`` in front of the lens; ``None``
        when the pupil sits in the front focal plane (the paper's pure Fourier transform)."""
        cfg = self.config
        if cfg.pupil_distance_m is None:
            return None
        if self._lens_phase is None:
            c = self.focal_coordinates_m()
            rho2 = c[None, :] ** 2 + c[:, None] ** 2
            phase = math.pi * (1 - cfg.pupil_distance_m / cfg.focal_length_m) * rho2 / (
                cfg.wavelength_m * cfg.focal_length_m)
            self._lens_phase = torch.polar(torch.ones_like(phase), phase).to(self.device, self.dtype)
        return self._lens_phase

    def aperture_opd_m(self, aberrations_m: torch.Tensor) -> torch.Tensor:
        """Optical path difference map of each sub-aperture from Zernike coefficients.

        Args:
            aberrations_m: ``(batch, n_apertures, n_modes)`` coefficients in metres.

        Returns:
            ``(batch, n_apertures, N, N)`` OPD in metres.
        """
        self._check_aberrations(aberrations_m)
        coeff = aberrations_m.to(self.device, self.real_dtype)
        return torch.einsum("bam,amyx->bayx", coeff, self.zernike_basis)

    def subaperture_fields(self, aberrations_m: torch.Tensor | None = None,
                           image_shift_m: torch.Tensor | tuple[float, float] | None = None,
                           aperture_weights: torch.Tensor | None = None) -> torch.Tensor:
        """Focal field of each sub-aperture alone (zero piston), for the linearity theorem.

        Args:
            aberrations_m: ``(batch, n_apertures, n_modes)`` Zernike coefficients in metres
                of OPD, or ``None`` for a perfect telescope (batch of 1).
            image_shift_m: ``(dy, dx)`` motion of the image in metres (tip/tilt common to every
                sub-aperture, exact: a linear phase on the pupil), shared or ``(batch, 2)``.
            aperture_weights: ``(batch, n_apertures, n_c, n_c)`` complex factors of each
                sub-aperture's pupil on the compact grid (:attr:`pupil_coordinates_m`), or None:
                e.g. each sub-aperture's own tip/tilt (:func:`odnn.image_motion.tilt_weights`).

        Returns:
            ``(batch, n_apertures, n, n)`` complex fields on :attr:`sampling`; summed over
            apertures (with piston phases) they carry unit total energy.
        """
        cfg = self.config
        pupil = self.pupil.to(self.dtype)[None]  # (1, n_apertures, n_c, n_c)
        if aberrations_m is not None:
            phase = (2 * math.pi / cfg.wavelength_m) * self.aperture_opd_m(aberrations_m)
            pupil = pupil * torch.polar(torch.ones_like(phase), phase)
        if aperture_weights is not None:
            if aperture_weights.ndim != 4 or tuple(aperture_weights.shape[1:]) != tuple(self.pupil.shape):
                raise ValueError(f"aperture_weights must have shape (batch, {', '.join(map(str, self.pupil.shape))}), "
                                 f"got {tuple(aperture_weights.shape)}")
            pupil = pupil * aperture_weights.to(self.device, self.dtype)
        # Sampling at u + offset is the image moved by -offset: U(u - s) has the pupil times
        # exp(+i 2 pi xi . s / (lambda f)) (far-field kernel exp(-i 2 pi xi u / (lambda f))).
        shift = torch.zeros(1, 2, dtype=torch.float64) if image_shift_m is None else (
            torch.as_tensor(image_shift_m, dtype=torch.float64).reshape(-1, 2))
        if not torch.isfinite(shift).all():
            raise ValueError("image_shift_m contains NaN or inf; pass a finite (dy, dx) in metres")
        shift = shift - self.sampling.offset_m
        if bool((shift != 0).any()):
            xi = self.pupil_coordinates_m * (2 * math.pi / (cfg.wavelength_m * cfg.focal_length_m))
            phase_y = shift[:, 0, None] * xi[None, :]  # (b, n_c)
            phase_x = shift[:, 1, None] * xi[None, :]
            tilt = torch.polar(torch.ones_like(phase_y), phase_y)[:, :, None] * torch.polar(
                torch.ones_like(phase_x), phase_x)[:, None, :]  # (b, n_c, n_c)
            pupil = pupil * tilt[:, None].to(self.device, self.dtype)
        fields = centered_fft2(pad_to(pupil, self.sampling.n))
        lens = self.lens_phase()
        return fields if lens is None else fields * lens

    def focal_field(
        self, pistons_m: torch.Tensor, aberrations_m: torch.Tensor | None = None,
        image_shift_m: torch.Tensor | tuple[float, float] | None = None,
        aperture_weights: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Combined focal field for given pistons (and aberrations).

        Args:
            pistons_m: ``(batch, n_apertures)`` piston of each sub-aperture, metres of OPD.
            aberrations_m: ``(batch, n_apertures, n_modes)`` in metres, or ``(1, ...)`` shared
                by the batch, or ``None``.
            image_shift_m: Image motion, as in :meth:`subaperture_fields`.
            aperture_weights: Factors of each sub-aperture's pupil, as in :meth:`subaperture_fields`.

        Returns:
            ``(batch, N, N)`` complex focal field with unit energy.
        """
        pistons_m = torch.as_tensor(pistons_m)
        if pistons_m.ndim != 2 or pistons_m.shape[1] != self.config.n_apertures:
            raise ValueError(
                f"pistons_m must have shape (batch, {self.config.n_apertures}), got "
                f"{tuple(pistons_m.shape)}; give one piston per sub-aperture"
            )
        if not torch.isfinite(pistons_m).all():
            raise ValueError("pistons_m contains NaN or inf; pass finite pistons in metres")
        fields = self.subaperture_fields(aberrations_m, image_shift_m, aperture_weights)  # (b or 1, n_ap, n, n)
        # Phase in float64 first: 2 pi p / lambda can be large for big pistons.
        phase = (2 * math.pi / self.config.wavelength_m) * pistons_m.to(torch.float64)
        phasor = torch.polar(torch.ones_like(phase), phase).to(self.device, self.dtype)
        return torch.einsum("ba,bayx->byx", phasor, fields.expand(phasor.shape[0], -1, -1, -1))

    def random_aberrations(
        self, batch: int, rms_waves: float, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """Random Zernike coefficients (metres) with ``rms_waves`` RMS per sub-aperture.

        Returns:
            ``(batch, n_apertures, n_modes)`` float64 coefficients in metres of OPD.
        """
        rms_waves = require_non_negative("rms_waves", rms_waves, "waves")
        return random_zernike_coefficients(
            batch, self.config.n_apertures, self.config.n_modes,
            rms_waves * self.config.wavelength_m, generator,
        )

    def _check_aberrations(self, aberrations_m: torch.Tensor) -> None:
        cfg = self.config
        if not isinstance(aberrations_m, torch.Tensor):
            raise TypeError(f"aberrations_m must be a torch.Tensor, got {type(aberrations_m).__name__}")
        if aberrations_m.ndim != 3 or tuple(aberrations_m.shape[1:]) != (cfg.n_apertures, cfg.n_modes):
            raise ValueError(
                f"aberrations_m must have shape (batch, {cfg.n_apertures}, {cfg.n_modes}) "
                f"(batch, sub-apertures, Noll modes {cfg.noll_indices[:1]}..), got "
                f"{tuple(aberrations_m.shape)}"
            )
        if not torch.isfinite(aberrations_m).all():
            raise ValueError("aberrations_m contains NaN or inf; pass finite coefficients in metres")
