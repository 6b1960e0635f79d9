"""Free-space propagation against physics: energy, plane waves, direct Rayleigh-Sommerfeld."""

from __future__ import annotations

import math

import pytest
import torch

from odnn.fourier import centered_coordinates
from odnn.propagation import (
    _transfer_function_cpu64,
    angular_spectrum,
    band_limit_active,
    crop_to,
    rayleigh_sommerfeld,
    transfer_function,
)
from odnn.telescope import Telescope

DX, WAVE, N = 15e-6, 600e-9, 400


def _grid(n: int = N) -> tuple[torch.Tensor, torch.Tensor]:
    c = centered_coordinates(n, DX)
    return torch.meshgrid(c, c, indexing="ij")  # (y, x)


def _gaussian(n: int = N) -> torch.Tensor:
    yy, xx = _grid(n)
    envelope = torch.exp(-((xx - 0.4e-3) ** 2 + (yy + 0.2e-3) ** 2) / (150e-6) ** 2)
    return envelope * torch.exp(2j * math.pi * (3000 * xx + 1000 * yy))


def _compact_focal_field(telescope: Telescope) -> torch.Tensor:
    """The telescope's focal field (with a piston) apodised to 1 mm radius: band-limited, compact."""
    field = telescope.focal_field(torch.tensor([[0.0, 0.13 * WAVE]], dtype=torch.float64))[0]
    yy, xx = _grid()
    return field * torch.exp(-((xx**2 + yy**2).sqrt() / 1e-3) ** 8)


@pytest.mark.parametrize("distance_m", [0.04, 0.11])
def test_energy_is_conserved_when_light_stays_in_window(distance_m: float) -> None:
    field = _gaussian().to(torch.complex128)
    out = angular_spectrum(field, DX, WAVE, distance_m)
    ratio = (out.abs() ** 2).sum() / (field.abs() ** 2).sum()
    assert abs(ratio.item() - 1) < 1e-4


def test_energy_conserved_in_complex64_too() -> None:
    field = _gaussian().to(torch.complex64)
    out = angular_spectrum(field, DX, WAVE, 0.11)
    assert abs(((out.abs() ** 2).sum() / (field.abs() ** 2).sum()).item() - 1) < 1e-4


def test_angular_spectrum_matches_direct_rayleigh_sommerfeld_at_11cm(telescope64: Telescope) -> None:
    field = _compact_focal_field(telescope64)
    asm = angular_spectrum(field, DX, WAVE, 0.11)
    # On the 15 um grid the sampled kernel aliases beyond ~2.2 mm of offset at 11 cm; the
    # reference convolves on a 7.5 um grid, where it is faithful over the whole window.
    rs = rayleigh_sommerfeld(field, DX, WAVE, 0.11, upsample=2)
    assert ((asm - rs).norm() / rs.norm()).item() < 1e-3


def test_angular_spectrum_matches_direct_rayleigh_sommerfeld_at_4cm(telescope64: Telescope) -> None:
    field = crop_to(_compact_focal_field(telescope64), 200)  # 3 mm window holds the light at 4 cm
    asm = angular_spectrum(field, DX, WAVE, 0.04)
    rs = rayleigh_sommerfeld(field, DX, WAVE, 0.04, upsample=4)
    assert ((asm - rs).norm() / rs.norm()).item() < 1e-3


def test_rayleigh_sommerfeld_reference_fails_when_undersampled(telescope64: Telescope) -> None:
    """The agreement above is not automatic: without refinement the sampled kernel aliases."""
    field = _compact_focal_field(telescope64)
    asm = angular_spectrum(field, DX, WAVE, 0.04)
    rs = rayleigh_sommerfeld(field, DX, WAVE, 0.04)
    assert ((asm - rs).norm() / rs.norm()).item() > 0.1


def test_rayleigh_sommerfeld_fft_is_the_literal_sum() -> None:
    n = 24
    gen = torch.Generator().manual_seed(0)
    field = torch.randn(2, n, n, dtype=torch.complex128, generator=gen)
    fast = rayleigh_sommerfeld(field, 5e-6, WAVE, 2e-3, method="fft")
    slow = rayleigh_sommerfeld(field, 5e-6, WAVE, 2e-3, method="sum")
    assert ((fast - slow).norm() / slow.norm()).item() < 1e-12


def test_plane_wave_stays_a_plane_wave() -> None:
    n = 64
    yy, xx = _grid(n)
    fx, fy = 5 / (n * DX), -3 / (n * DX)  # on the FFT grid: periodic with no padding
    wave = torch.exp(2j * math.pi * (fx * xx + fy * yy)).to(torch.complex128)
    z = 0.11
    out = angular_spectrum(wave, DX, WAVE, z, pad_factor=1)
    kz = math.sqrt((2 * math.pi / WAVE) ** 2 - (2 * math.pi) ** 2 * (fx**2 + fy**2))
    expected = wave * complex(math.cos(math.fmod(kz * z, 2 * math.pi)), math.sin(math.fmod(kz * z, 2 * math.pi)))
    assert ((out - expected).abs().max()).item() < 1e-9
    # Normal incidence: uniform amplitude and phase k z.
    flat = angular_spectrum(torch.ones(n, n, dtype=torch.complex128), DX, WAVE, z, pad_factor=1)
    k = 2 * math.pi / WAVE
    torch.testing.assert_close(flat, torch.full_like(flat, complex(math.cos(k * z), math.sin(k * z))))


def test_propagation_is_reversible() -> None:
    field = _gaussian().to(torch.complex128)
    back = angular_spectrum(angular_spectrum(field, DX, WAVE, 0.11), DX, WAVE, -0.11)
    assert ((back - field).norm() / field.norm()).item() < 1e-6


def test_transfer_function_built_in_float64_avoids_the_precision_trap() -> None:
    """Three 11 cm hops in complex64 agree with complex128 (docs/PHYSICS.md: 27 % error if built in float32)."""
    gen = torch.Generator().manual_seed(1)
    phases = [torch.rand(N, N, generator=gen, dtype=torch.float64) * 2 * math.pi for _ in range(3)]
    field = _gaussian().to(torch.complex128)
    f64, f32 = field, field.to(torch.complex64)
    for phase in phases:
        f64 = angular_spectrum(f64 * torch.exp(1j * phase), DX, WAVE, 0.11)
        f32 = angular_spectrum(f32 * torch.exp(1j * phase).to(torch.complex64), DX, WAVE, 0.11)
    assert ((f32.to(torch.complex128) - f64).norm() / f64.norm()).item() < 1e-4


def test_transfer_functions_are_cached() -> None:
    _transfer_function_cpu64.cache_clear()
    a = transfer_function(N, DX, WAVE, 0.11)
    b = transfer_function(N, DX, WAVE, 0.11)
    info = _transfer_function_cpu64.cache_info()
    assert info.hits == 1 and info.misses == 1
    assert a.shape == (2 * N, 2 * N) and torch.equal(a, b)


def test_band_limit_inactive_at_11cm_but_active_far_away() -> None:
    assert not band_limit_active(N, DX, WAVE, 0.11)
    field = _gaussian().to(torch.complex128)
    plain = angular_spectrum(field, DX, WAVE, 0.11)
    limited = angular_spectrum(field, DX, WAVE, 0.11, band_limit=True)
    assert torch.equal(plain, limited)
    # With padding wide enough for the spread (see check_padding) the limit never cuts; it does
    # when a long hop is attempted on a window too small for it.
    assert band_limit_active(N, DX, WAVE, 2.0, pad_factor=2)
    h = transfer_function(N, DX, WAVE, 2.0, pad_factor=2, band_limit=True)
    assert (h == 0).any() and (h.abs() == 1).any()


def test_gradients_flow_through_propagation() -> None:
    phase = torch.zeros(N, N, dtype=torch.float64, requires_grad=True)
    field = _gaussian().to(torch.complex128) * torch.exp(1j * phase)
    out = angular_spectrum(field, DX, WAVE, 0.11)
    out.abs().pow(2)[190:210, 200:220].sum().backward()
    assert phase.grad is not None and torch.isfinite(phase.grad).all() and phase.grad.abs().sum() > 0
    small = torch.zeros(32, 32, dtype=torch.float64, requires_grad=True)
    rs = rayleigh_sommerfeld(torch.exp(1j * small), 5e-6, WAVE, 2e-3)
    rs.abs().pow(2)[10:14, 10:14].sum().backward()
    assert small.grad is not None and torch.isfinite(small.grad).all() and small.grad.abs().sum() > 0
