"""The piston sensor: telescope + diffractive network + photodiode regions, and its exact
fast path from the linearity theorem.

Linearity theorem (docs/PHYSICS.md): with sub-aperture focal fields ``U0`` and ``U1`` and the
differential piston phase ``phi = 2 pi (p1 - p0) / lambda``, the network's output is exactly
``O(phi) = O0 + exp(i phi) O1`` up to a global phase, so the energy on region ``k`` is

    E_k(phi) = a_k + b_k cos(phi) + c_k sin(phi),
    a_k = sum_k |O0|^2 + |O1|^2,  b_k = 2 sum_k Re(conj(O0) O1),  c_k = -2 sum_k Im(conj(O0) O1).

Two network passes per aberration realisation therefore give the response to every piston.

Array layout: responses are ``(batch, n_regions)`` float64, one row per aberration
realisation; pistons are ``(batch,)`` or ``(batch, T)`` phases in radians.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from types import ModuleType

import numpy as np
import torch

from .image_motion import ImageMotionResponse, TiltSeries, tilt_weights
from .network import DiffractiveNetwork
from .perturbation import Perturbation
from .telescope import Telescope


@dataclass(frozen=True)
class SensorResponse:
    """Calibrated response ``E_k(phi) = a_k + b_k cos(phi) + c_k sin(phi)`` of each region: the
    one response type of the project, in torch (training, evaluation) or numpy (the environment,
    the controllers; :meth:`numpy` converts at that boundary).

    Energies are fractions of the light entering the telescope (the focal field has unit
    energy). Rows are aberration realisations: ``(batch, n_regions)``; the environment's nominal
    calibration is a single ``(n_regions,)`` row.

    Attributes:
        a: ``(batch, n_regions)`` or ``(n_regions,)`` mean energy of each region.
        b: Cosine coefficients, the same shape.
        c: Sine coefficients, the same shape.
    """

    a: torch.Tensor | np.ndarray
    b: torch.Tensor | np.ndarray
    c: torch.Tensor | np.ndarray

    @property
    def _xp(self) -> ModuleType:
        """The array module of the coefficients (torch or numpy)."""
        return torch if isinstance(self.a, torch.Tensor) else np

    def energies(self, phi_rad: torch.Tensor | np.ndarray | float) -> torch.Tensor | np.ndarray:
        """Region energies at piston phases (radians). Rows ``(batch, K)``: phases ``(batch,)`` ->
        ``(batch, K)``, or ``(batch, T)`` -> ``(batch, T, K)``; a batch of 1 broadcasts against
        any batch of phases. One row ``(K,)``: phases of any shape ``(...)`` -> ``(..., K)``."""
        xp = self._xp
        if xp is torch:
            phi = torch.as_tensor(phi_rad, dtype=self.a.dtype, device=self.a.device)
        else:
            phi = np.asarray(phi_rad, dtype=np.float64)
        if self.a.ndim == 1:
            return self.a + self.b * xp.cos(phi)[..., None] + self.c * xp.sin(phi)[..., None]
        if phi.ndim == 1:
            return self.a + self.b * xp.cos(phi)[:, None] + self.c * xp.sin(phi)[:, None]
        return (self.a[:, None] + self.b[:, None] * xp.cos(phi)[..., None]
                + self.c[:, None] * xp.sin(phi)[..., None])

    @property
    def modulation(self) -> torch.Tensor | np.ndarray:
        """Fringe visibility ``m_k = sqrt(b^2 + c^2) / a`` of each region (<= 1)."""
        if self._xp is torch:
            return torch.sqrt(self.b**2 + self.c**2) / self.a.clamp_min(1e-300)
        return np.hypot(self.b, self.c) / np.maximum(self.a, 1e-300)

    @property
    def phase_offset_rad(self) -> torch.Tensor | np.ndarray:
        """Piston phase ``theta_k`` at which region ``k`` is brightest."""
        return self._xp.atan2(self.c, self.b) if self._xp is torch else np.arctan2(self.c, self.b)

    @property
    def efficiency(self) -> float:
        """Mean fraction of the light that reaches the photodiodes (``sum_k a_k``, averaged over rows)."""
        a = self.a if self.a.ndim == 1 else self.a.mean(0)
        return float(a.sum())

    def numpy(self) -> SensorResponse:
        """The same response as read-only float64 numpy arrays (the environment's side)."""
        def convert(x: torch.Tensor | np.ndarray) -> np.ndarray:
            out = (x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)).astype(np.float64)
            out.setflags(write=False)
            return out

        return SensorResponse(convert(self.a), convert(self.b), convert(self.c))

    def row(self, i: int) -> SensorResponse:
        """Realisation ``i`` as a single ``(K,)`` row."""
        return SensorResponse(self.a[i], self.b[i], self.c[i])

    def rows(self, index: np.ndarray | torch.Tensor) -> SensorResponse:
        """The realisations at ``index`` (an integer array), ``(len(index), K)``."""
        return SensorResponse(self.a[index], self.b[index], self.c[index])


def brightest_region(energies: torch.Tensor, gains: torch.Tensor | None = None) -> torch.Tensor:
    """``argmax_k g_k E_k`` over the last axis of energies or counts ``(..., K)`` (any device or dtype;
    integer counts are weighted in floating point); ``None``: equal gains, the plain argmax."""
    if gains is None:
        return energies.argmax(-1)
    dtype = torch.promote_types(energies.dtype, torch.float32)
    return (energies.to(dtype) * gains.to(energies.device, dtype)).argmax(-1)


#: Detuned telescopes a sensor keeps (each holds its pupil and Zernike maps, a few MB; training draws
#: the detuning on a grid of ``odnn.perturbation.WAVELENGTH_STEP_M``, 17 values over +-2 nm).
DETUNED_TELESCOPES = 24


class PistonSensor:
    """A two-aperture telescope feeding a diffractive network, read out by its regions.

    The telescope samples the focal field where the network's pixel model wants it
    (:attr:`DiffractiveNetwork.input_sampling`). The network's :attr:`~DiffractiveNetwork.perturbation`
    (or one given per call) applies to both: image motion and detuning to the telescope, the rest
    to the layers.

    Args:
        network: The trained (or untrained) network; its telescope config defines the optics.
        device: Torch device for the optics (defaults to the network's device).
        dtype: Complex dtype of the fields.
    """

    def __init__(
        self,
        network: DiffractiveNetwork,
        device: torch.device | str | None = None,
        dtype: torch.dtype = torch.complex64,
    ) -> None:
        if network.telescope.n_apertures != 2:
            raise ValueError(
                f"PistonSensor reads the differential piston of two sub-apertures; the network's "
                f"telescope has {network.telescope.n_apertures}"
            )
        self.device = torch.device(device) if device is not None else network.phase.device
        self.network = network.to(self.device)
        self.dtype = dtype
        self._telescopes: dict[float, Telescope] = {}
        self.telescope = self.telescope_at(network.telescope.wavelength_m)

    def telescope_at(self, wavelength_m: float) -> Telescope:
        """The telescope sampled for the network, at a wavelength: the design's is kept, and the
        last few detuned ones (training draws a new wavelength for every bench state)."""
        if wavelength_m not in self._telescopes:
            config = replace(self.network.telescope, wavelength_m=wavelength_m)
            self._telescopes[wavelength_m] = Telescope(config, dtype=self.dtype, device=self.device,
                                                       sampling=self.network.input_sampling)
            detuned = [w for w in self._telescopes if w != self.network.telescope.wavelength_m]
            for w in detuned[:-DETUNED_TELESCOPES]:
                del self._telescopes[w]
        return self._telescopes[wavelength_m]

    @property
    def n_regions(self) -> int:
        """Number of photodiode regions."""
        return self.network.config.regions.n_regions

    @property
    def region_gains(self) -> torch.Tensor:
        """``(n_regions,)`` float64 gains of the brightest-region decision (ones: equal gains)."""
        gains = self.network.config.regions.gains
        return torch.ones(self.n_regions, dtype=torch.float64) if gains is None else torch.tensor(
            gains, dtype=torch.float64)

    def brightest(self, energies: torch.Tensor) -> torch.Tensor:
        """The subrange label the photodiodes read: ``argmax_k g_k E_k`` over the last axis of region
        energies or photon counts ``(..., n_regions)`` (:attr:`region_gains`)."""
        return brightest_region(energies, self.region_gains)

    @property
    def wavelength_m(self) -> float:
        """Design wavelength in metres."""
        return self.network.telescope.wavelength_m

    @property
    def wavelengths_m(self) -> tuple[float, ...]:
        """The bands the photodiodes read (the design wavelength first; two for a two-wavelength sensor)."""
        return self.network.wavelengths_m

    def band_perturbation(self, band: int, perturbation: Perturbation | Sequence[Perturbation] | None = None
                          ) -> Perturbation | list[Perturbation]:
        """The bench state ``perturbation`` (default: the network's; or one per realisation) seen by the
        light of band ``band``: its wavelength is the band's, detuned as the bench's is."""
        bands = self.wavelengths_m
        if not 0 <= band < len(bands):
            raise ValueError(f"band {band} does not exist; this sensor reads {len(bands)} band(s), 0..{len(bands) - 1}")
        if perturbation is not None and not isinstance(perturbation, Perturbation):
            return [self.band_perturbation(band, p) for p in perturbation]
        p = self.network.perturbation if perturbation is None else perturbation
        if band == 0:
            return p
        detune = 0.0 if p.wavelength_m is None else p.wavelength_m - self.wavelength_m
        return replace(p, wavelength_m=bands[band] + detune)

    @torch.no_grad()
    def calibrate_bands(self, aberrations_m: torch.Tensor | None = None,
                        perturbation: Perturbation | Sequence[Perturbation] | None = None
                        ) -> tuple[SensorResponse, ...]:
        """:meth:`calibrate` in each band (:attr:`wavelengths_m`): one response per band, each to
        the piston phase ``2 pi p / lambda_band``."""
        return tuple(self.calibrate(aberrations_m, self.band_perturbation(b, perturbation))
                     for b in range(len(self.wavelengths_m)))

    def wavelength_of(self, perturbation: Perturbation | None = None) -> float:
        """Wavelength of the light under ``perturbation`` (default: the network's)."""
        p = self.network.perturbation if perturbation is None else perturbation
        return self.wavelength_m if p.wavelength_m is None else p.wavelength_m

    def phase_rad(self, differential_piston_m: torch.Tensor, perturbation: Perturbation | None = None) -> torch.Tensor:
        """Piston phase ``2 pi p / lambda`` (float64) of a differential piston in metres, at the
        wavelength of ``perturbation`` (default: the network's)."""
        return torch.as_tensor(differential_piston_m, dtype=torch.float64) * (
            2 * math.pi / self.wavelength_of(perturbation))

    def _tilts(self, telescope: Telescope, p: Perturbation) -> torch.Tensor | None:
        """Pupil weights of the sub-apertures' own tip/tilt in bench state ``p`` (None: none)."""
        tilts = p.subaperture_tilts_neurons
        if not tilts or all(t == (0.0, 0.0) for t in tilts):
            return None
        if len(tilts) != 2:
            raise ValueError(f"subaperture_tilts_neurons has {len(tilts)} pairs for 2 sub-apertures; give one "
                             "(dy, dx) per sub-aperture, or () for none")
        return tilt_weights(telescope, torch.tensor([tilts], dtype=torch.float64))

    def _fields(self, p: Perturbation, aberrations_m: torch.Tensor | None,
                pistons_m: torch.Tensor | None = None, extra: torch.Tensor | None = None) -> torch.Tensor:
        """Sub-aperture fields (pistons None), or the combined focal field, in bench state ``p``;
        ``extra``: further pupil weights ``(batch, 2, n_c, n_c)`` on top of the bench's tilts."""
        telescope = self.telescope_at(self.wavelength_of(p))
        shift = tuple(s * self.network.telescope.focal_pitch_m for s in p.image_shift_neurons)
        weights = self._tilts(telescope, p)
        if extra is not None:
            weights = extra if weights is None else extra * weights
        if pistons_m is None:
            return telescope.subaperture_fields(aberrations_m, shift, weights)
        return telescope.focal_field(pistons_m, aberrations_m, shift, weights)

    def subaperture_fields(self, aberrations_m: torch.Tensor | None = None,
                           perturbation: Perturbation | Sequence[Perturbation] | None = None) -> torch.Tensor:
        """Focal fields ``(batch, 2, n, n)`` of each sub-aperture alone, with the image motion and
        wavelength of ``perturbation`` (one, or one per aberration realisation)."""
        if perturbation is None or isinstance(perturbation, Perturbation):
            return self._fields(self.network.perturbation if perturbation is None else perturbation, aberrations_m)
        draws = list(perturbation)
        if aberrations_m is not None and aberrations_m.shape[0] != len(draws):
            raise ValueError(f"{len(draws)} perturbations for {aberrations_m.shape[0]} aberration realisations; "
                             "give one per realisation")
        return torch.cat([self._fields(p, None if aberrations_m is None else aberrations_m[i:i + 1])
                          for i, p in enumerate(draws)])

    def subaperture_outputs(self, aberrations_m: torch.Tensor | None = None,
                            perturbation: Perturbation | Sequence[Perturbation] | None = None) -> torch.Tensor:
        """Output fields ``(batch, 2, n, n)`` of each sub-aperture alone (two network passes each)."""
        return self.network(self.subaperture_fields(aberrations_m, perturbation), perturbation)

    @torch.no_grad()
    def image_motion_response(self, series: TiltSeries, aberrations_m: torch.Tensor | None = None,
                              perturbation: Perturbation | Sequence[Perturbation] | None = None,
                              chunk: int = 4) -> ImageMotionResponse:
        """The response at every image position of ``series``' square, for each aberration
        realisation (or none: one per bench state) with its bench state: ``2 Q`` network passes per
        realisation, ``chunk`` terms at a time (:mod:`odnn.image_motion`). The bench state's own
        sub-aperture tilts stay and the image motion moves the images from there."""
        if perturbation is None or isinstance(perturbation, Perturbation):
            count = 1 if aberrations_m is None else aberrations_m.shape[0]
            benches = [self.network.perturbation if perturbation is None else perturbation] * count
        else:  # one bench state per realisation (without aberrations: one realisation per bench state)
            benches = list(perturbation)
            if aberrations_m is not None and len(benches) != aberrations_m.shape[0]:
                raise ValueError(f"{len(benches)} perturbations for {aberrations_m.shape[0]} aberration realisations; "
                                 "give one per realisation")
        masks = self.network.region_masks.to(torch.float64).reshape(self.n_regions, -1)
        pixels = torch.nonzero(masks.sum(0) > 0)[:, 0]  # the samples of any region
        outputs = []
        for i, p in enumerate(benches):
            weights = series.weights(self.telescope_at(self.wavelength_of(p)))  # (Q, 2, n_c, n_c)
            aberr = None if aberrations_m is None else aberrations_m[i:i + 1]
            parts = []
            for q in range(0, series.size, chunk):
                fields = self._fields(p, aberr, extra=weights[q:q + chunk])
                out = self.network(fields, p).reshape(fields.shape[0], 2, -1)
                parts.append(out[:, :, pixels].to(torch.complex128))
            outputs.append(torch.cat(parts))  # (Q, 2, S)
        return ImageMotionResponse.from_fields(series, masks[:, pixels], outputs)

    def response_from_outputs(self, outputs: torch.Tensor) -> SensorResponse:
        """Calibrated :class:`SensorResponse` from sub-aperture outputs ``(batch, 2, n, n)``."""
        masks = self.network.region_masks.to(torch.float64)
        o0 = outputs[:, 0].to(torch.complex128)
        o1 = outputs[:, 1].to(torch.complex128)
        cross = o0.conj() * o1
        a = torch.einsum("byx,kyx->bk", o0.abs() ** 2 + o1.abs() ** 2, masks)
        b = 2 * torch.einsum("byx,kyx->bk", cross.real, masks)
        c = -2 * torch.einsum("byx,kyx->bk", cross.imag, masks)
        return SensorResponse(a, b, c)

    @torch.no_grad()
    def calibrate(self, aberrations_m: torch.Tensor | None = None,
                  perturbation: Perturbation | Sequence[Perturbation] | None = None) -> SensorResponse:
        """Exact response to every piston phase (at the light's wavelength) for each aberration
        realisation (or none)."""
        return self.response_from_outputs(self.subaperture_outputs(aberrations_m, perturbation))

    def calibrate_realisations(self, aberrations_m: torch.Tensor, perturbation: Perturbation | None = None,
                               chunk: int = 4) -> SensorResponse:
        """:meth:`calibrate` of many aberration realisations ``(R, ...)``, ``chunk`` at a time (bounds
        memory; the same rows as one call), as one ``(R, K)`` response on the CPU."""
        parts = [self.calibrate(aberrations_m[i:i + chunk], perturbation)
                 for i in range(0, aberrations_m.shape[0], chunk)]
        return SensorResponse(*(torch.cat([getattr(r, k) for r in parts]).cpu() for k in ("a", "b", "c")))

    def output_field(self, differential_piston_m: torch.Tensor, aberrations_m: torch.Tensor | None = None,
                     perturbation: Perturbation | Sequence[Perturbation] | None = None) -> torch.Tensor:
        """Brute force: propagate the combined focal field, ``(batch, n, n)`` output field, with the
        bench state ``perturbation`` (default: the network's; or one per sample)."""
        p = torch.as_tensor(differential_piston_m, dtype=torch.float64).reshape(-1)
        pistons = torch.stack([torch.zeros_like(p), p], dim=1)
        if perturbation is not None and not isinstance(perturbation, Perturbation):
            draws = list(perturbation)
            if len(draws) != p.shape[0]:
                raise ValueError(f"{len(draws)} perturbations for {p.shape[0]} pistons; give one per piston")
            return torch.cat([self.output_field(p[i:i + 1], None if aberrations_m is None else aberrations_m[i:i + 1],
                                                bench) for i, bench in enumerate(draws)])
        bench = self.network.perturbation if perturbation is None else perturbation
        return self.network(self._fields(bench, aberrations_m, pistons), bench)

    def region_energies(self, differential_piston_m: torch.Tensor, aberrations_m: torch.Tensor | None = None,
                        perturbation: Perturbation | Sequence[Perturbation] | None = None) -> torch.Tensor:
        """Brute force region energies ``(batch, n_regions)`` (one network pass per sample) with the
        bench state ``perturbation`` (see :meth:`output_field`)."""
        return self.network.region_energies(self.output_field(differential_piston_m, aberrations_m, perturbation))
