"""Telescope optics against analytic answers: Airy, fringes, piston periodicity, Zernike."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.special import j1

from odnn.fourier import centered_coordinates, matrix_fourier_transform
from odnn.telescope import Telescope, TelescopeConfig, circular_aperture
from odnn.zernike import noll_to_nm, zernike

WAVE = 600e-9


def _fringe_spectrum_peak(intensity_cut: np.ndarray, pitch_m: float, guess: float) -> tuple[float, complex]:
    """Frequency (cycles/m) and complex amplitude of the strongest fringe near ``guess``."""
    n = intensity_cut.size
    x = (np.arange(n) - n // 2) * pitch_m
    freqs = np.linspace(0.9 * guess, 1.1 * guess, 4001)
    amps = np.exp(-2j * np.pi * np.outer(freqs, x)) @ intensity_cut
    k = int(np.argmax(np.abs(amps)))
    return float(freqs[k]), complex(amps[k])


def test_single_aperture_matches_airy_pattern() -> None:
    cfg = TelescopeConfig(aperture_diameters_m=(10e-3,), aperture_centers_m=((0.0, 0.0),))
    field = Telescope(cfg, dtype=torch.complex128).subaperture_fields()[0, 0]
    intensity = (field.abs() ** 2).numpy()
    c = centered_coordinates(cfg.grid_n, cfg.focal_pitch_m).numpy()
    yy, xx = np.meshgrid(c, c, indexing="ij")
    arg = np.pi * 10e-3 * np.hypot(xx, yy) / (cfg.wavelength_m * cfg.focal_length_m)
    arg[arg == 0] = 1e-12
    airy = (2 * j1(arg) / arg) ** 2
    error = np.abs(intensity / intensity.max() - airy).max()
    assert error < 1e-3, f"Airy mismatch {error:.2e} of the peak"
    assert np.argmax(intensity) == np.ravel_multi_index((200, 200), intensity.shape)


def test_fft_focal_field_matches_matrix_fourier_transform(telescope64: Telescope) -> None:
    cfg = telescope64.config
    aberr = telescope64.random_aberrations(1, 0.05, torch.Generator().manual_seed(1))
    opd = telescope64.aperture_opd_m(aberr)[0]
    pupil = (telescope64.pupil * torch.exp(2j * math.pi / WAVE * opd)).sum(0)
    mft = matrix_fourier_transform(pupil, cfg.pupil_pitch_m, cfg.grid_n, cfg.focal_pitch_m, WAVE,
                                   cfg.focal_length_m)
    fft = telescope64.subaperture_fields(aberr)[0].sum(0)
    # MFT is in physical units (dx^2 / (i lambda f) sum ...), the unitary FFT carries 1 / N.
    expected = cfg.pupil_pitch_m**2 * cfg.grid_n / (1j * cfg.wavelength_m * cfg.focal_length_m)
    scale = (fft.conj() * mft).sum() / (fft.abs() ** 2).sum()
    assert abs(scale.item() - expected) < 1e-9 * abs(expected)
    assert (mft - scale * fft).norm() / mft.norm() < 1e-10


@pytest.mark.parametrize("pistons_waves", [(0.0, 0.0), (0.0, 0.37), (0.2, -0.1)])
def test_focal_field_has_unit_energy(telescope64: Telescope, pistons_waves: tuple[float, float]) -> None:
    aberr = telescope64.random_aberrations(2, 0.05, torch.Generator().manual_seed(2))
    pist = torch.tensor([pistons_waves, pistons_waves], dtype=torch.float64) * WAVE
    energy = (telescope64.focal_field(pist, aberr).abs() ** 2).sum(dim=(-2, -1))
    torch.testing.assert_close(energy, torch.ones(2, dtype=torch.float64), atol=1e-12, rtol=0)


@pytest.mark.parametrize("baseline_m", [20e-3, 17.3e-3])
def test_fringe_period_is_lambda_f_over_b(baseline_m: float) -> None:
    cfg = TelescopeConfig(aperture_centers_m=((-baseline_m / 2, 0.0), (baseline_m / 2, 0.0)))
    field = Telescope(cfg, dtype=torch.complex128).focal_field(torch.zeros(1, 2, dtype=torch.float64))[0]
    cut = (field.abs() ** 2)[cfg.grid_n // 2].numpy()
    expected = baseline_m / (cfg.wavelength_m * cfg.focal_length_m)
    measured, _ = _fringe_spectrum_peak(cut, cfg.focal_pitch_m, expected)
    assert abs(1 / measured - 1 / expected) < 0.01 / expected


def test_one_wave_of_piston_leaves_field_unchanged(telescope64: Telescope) -> None:
    aberr = telescope64.random_aberrations(1, 0.05, torch.Generator().manual_seed(3))
    a = telescope64.focal_field(torch.tensor([[0.0, 0.123 * WAVE]], dtype=torch.float64), aberr)
    b = telescope64.focal_field(torch.tensor([[0.0, 1.123 * WAVE]], dtype=torch.float64), aberr)
    assert ((a - b).norm() / a.norm()) < 1e-9


def test_half_wave_piston_puts_dark_fringe_on_axis(telescope64: Telescope) -> None:
    c = telescope64.config.grid_n // 2
    bright = telescope64.focal_field(torch.zeros(1, 2, dtype=torch.float64)).abs() ** 2
    dark = telescope64.focal_field(torch.tensor([[0.0, 0.5 * WAVE]], dtype=torch.float64)).abs() ** 2
    assert dark[0, c, c] < 1e-12 * bright[0, c, c]
    assert bright[0, c, c] == bright.max()


def test_sign_convention_positive_piston_moves_fringes_towards_that_aperture(telescope64: Telescope) -> None:
    """Documented in odnn.telescope: piston p on the +x sub-aperture shifts fringes by +p f / B."""
    cfg = telescope64.config
    period = cfg.wavelength_m * cfg.focal_length_m / cfg.baseline_m
    assert cfg.aperture_centers_m[1][0] > 0
    p = 0.1 * WAVE
    cuts = []
    for piston in (0.0, p):
        field = telescope64.focal_field(torch.tensor([[0.0, piston]], dtype=torch.float64))[0]
        cuts.append((field.abs() ** 2)[cfg.grid_n // 2].numpy())
    _, a0 = _fringe_spectrum_peak(cuts[0], cfg.focal_pitch_m, 1 / period)
    _, a1 = _fringe_spectrum_peak(cuts[1], cfg.focal_pitch_m, 1 / period)
    # I ∝ 1 + cos(2 pi (x - s) / P): the fringe component's phase is -2 pi s / P.
    shift = -np.angle(a1 / a0) / (2 * np.pi) * period
    assert shift == pytest.approx(p * cfg.focal_length_m / cfg.baseline_m, rel=1e-3)
    assert shift > 0


@pytest.mark.parametrize("aperture", [0, 1])
def test_zernike_gram_matrix_is_identity(telescope64: Telescope, aperture: int) -> None:
    w = telescope64.pupil[aperture] / telescope64.pupil[aperture].sum()  # area weights
    basis = telescope64.zernike_basis[aperture]  # (n_modes, N, N)
    gram = torch.einsum("iyx,jyx,yx->ij", basis, basis, w)
    assert (gram - torch.eye(basis.shape[0], dtype=gram.dtype)).abs().max() < 1e-2
    # Zero mean: no mode leaks piston.
    assert torch.einsum("iyx,yx->i", basis, w).abs().max() < 1e-2
    # The analytic normalisation is right before the grid rescale: RMS within 2 % of 1.
    assert (telescope64.zernike_sampling_rms[aperture] - 1).abs().max() < 2e-2


def test_zernike_modes_match_their_formulas() -> None:
    rho = torch.tensor([0.0, 0.5, 1.0], dtype=torch.float64)
    theta = torch.tensor([0.3, 0.3, 0.3], dtype=torch.float64)
    torch.testing.assert_close(zernike(4, rho, theta), math.sqrt(3) * (2 * rho**2 - 1))
    torch.testing.assert_close(zernike(2, rho, theta), 2 * rho * torch.cos(theta))
    torch.testing.assert_close(zernike(3, rho, theta), 2 * rho * torch.sin(theta))
    torch.testing.assert_close(zernike(11, rho, theta), math.sqrt(5) * (6 * rho**4 - 6 * rho**2 + 1))
    torch.testing.assert_close(zernike(15, rho, theta), math.sqrt(10) * rho**4 * torch.sin(4 * theta))
    assert [noll_to_nm(j) for j in (1, 2, 3, 4, 5, 6, 11, 14, 15)] == [
        (0, 0), (1, 1), (1, -1), (2, 0), (2, -2), (2, 2), (4, 0), (4, 4), (4, -4)]


@pytest.mark.parametrize("rms_waves", [0.05, 0.2])
def test_random_aberration_hits_requested_rms(telescope64: Telescope, rms_waves: float) -> None:
    aberr = telescope64.random_aberrations(8, rms_waves, torch.Generator().manual_seed(4))
    opd = telescope64.aperture_opd_m(aberr)  # (8, 2, N, N)
    w = telescope64.pupil / telescope64.pupil.sum(dim=(-2, -1), keepdim=True)
    mean = (opd * w).sum(dim=(-2, -1))
    rms = ((opd - mean[..., None, None]) ** 2 * w).sum(dim=(-2, -1)).sqrt() / WAVE
    assert ((rms - rms_waves).abs() / rms_waves).max() < 0.01


def test_aperture_edges_are_anti_aliased() -> None:
    """Area and focal field change smoothly when the aperture moves by a fraction of a pixel."""
    pitch = 0.2e-3
    c = centered_coordinates(64, pitch)
    yy, xx = torch.meshgrid(c, c, indexing="ij")
    exact_area = math.pi * (5e-3) ** 2 / pitch**2
    areas_aa, areas_hard = [], []
    for k in range(11):
        centre = (k * 0.1 * pitch, 0.037 * pitch)
        areas_aa.append(circular_aperture(xx, yy, centre, 10e-3, pitch, 8).sum().item())
        areas_hard.append(circular_aperture(xx, yy, centre, 10e-3, pitch, 1).sum().item())
    assert max(abs(a / exact_area - 1) for a in areas_aa) < 2e-3
    spread_aa = max(areas_aa) - min(areas_aa)
    spread_hard = max(areas_hard) - min(areas_hard)
    assert spread_aa < 0.25 * spread_hard
    values = circular_aperture(xx, yy, (0.0, 0.0), 10e-3, pitch, 8)
    grey = ((values > 0) & (values < 1)).sum()
    assert grey > 0 and torch.all((values >= 0) & (values <= 1))


def test_gradients_flow_through_focal_field(telescope64: Telescope) -> None:
    aberr = telescope64.random_aberrations(2, 0.05, torch.Generator().manual_seed(5)).requires_grad_()
    pist = torch.tensor([[0.0, 0.1], [0.0, -0.2]], dtype=torch.float64).mul(WAVE).requires_grad_()
    intensity = telescope64.focal_field(pist, aberr).abs() ** 2
    # Weighted readout so that the gradient is not zero by symmetry.
    (intensity[:, 200, 190:210].sum()).backward()
    assert aberr.grad is not None and torch.isfinite(aberr.grad).all() and aberr.grad.abs().sum() > 0
    assert pist.grad is not None and torch.isfinite(pist.grad).all() and pist.grad[:, 1].abs().min() > 0


def test_complex64_matches_complex128(telescope64: Telescope) -> None:
    t32 = Telescope(dtype=torch.complex64)
    aberr = telescope64.random_aberrations(1, 0.05, torch.Generator().manual_seed(6))
    p = torch.tensor([[0.0, 0.3 * WAVE]], dtype=torch.float64)
    a = t32.focal_field(p, aberr).to(torch.complex128)
    b = telescope64.focal_field(p, aberr)
    assert (a - b).norm() / b.norm() < 1e-5
