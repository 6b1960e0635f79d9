"""Image motion of each sub-aperture: the tilt phasor against analytic answers, and the Chebyshev
series of the fast path against direct propagation at the same image positions."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from odnn.image_motion import MAX_TILT_DEGREE, TiltSeries, tilt_series, tilt_weights
from odnn.network import DiffractiveNetwork, NetworkConfig
from odnn.perturbation import Perturbation
from odnn.regions import RegionLayout
from odnn.sensor import PistonSensor
from odnn.telescope import Telescope, TelescopeConfig

SMALL_TEL = TelescopeConfig(grid_n=100)


@pytest.fixture(scope="module")
def sensor64() -> PistonSensor:
    net = DiffractiveNetwork(SMALL_TEL, NetworkConfig(pad_factor=4.0, regions=RegionLayout(size_px=6, radius_px=20),
                                                      pixels="point", subpixels=1), torch.Generator().manual_seed(1))
    return PistonSensor(net, dtype=torch.complex128)


def _centroid(intensity: torch.Tensor) -> tuple[float, float]:
    grid = torch.arange(intensity.shape[0], dtype=torch.float64)
    total = intensity.sum()
    return float((intensity.sum(1) * grid).sum() / total), float((intensity.sum(0) * grid).sum() / total)


def test_a_tilt_moves_its_sub_aperture_image_by_the_shift(telescope64: Telescope) -> None:
    """The envelope of the tilted sub-aperture moves by (dy, dx) neurons; the other stays."""
    still = telescope64.subaperture_fields()[0].abs() ** 2
    shift = torch.tensor([[[0.0, 0.0], [1.5, -2.0]]], dtype=torch.float64)
    moved = telescope64.subaperture_fields(None, None, tilt_weights(telescope64, shift))[0].abs() ** 2
    y0, x0 = _centroid(still[1])
    y1, x1 = _centroid(moved[1])
    assert y1 - y0 == pytest.approx(1.5, abs=0.03) and x1 - x0 == pytest.approx(-2.0, abs=0.03)
    assert torch.allclose(moved[0], still[0])
    assert float(moved.sum()) == pytest.approx(float(still.sum()), rel=1e-12)  # a phase: energy kept


def test_common_tilt_is_a_pointing_error_minus_its_differential_piston(telescope64: Telescope) -> None:
    """Translating the whole image by s (a pointing error) is both sub-apertures tilted by s about their
    own centres, each times the piston phasor exp(i 2 pi s . c_j / (lambda f)) (exact identity)."""
    cfg = telescope64.config
    s = (0.7, -1.3)  # (dy, dx) neurons
    pitch = cfg.focal_pitch_m
    translated = telescope64.subaperture_fields(None, (s[0] * pitch, s[1] * pitch))
    both = torch.tensor([[s, s]], dtype=torch.float64)
    tilted = telescope64.subaperture_fields(None, None, tilt_weights(telescope64, both))
    for j, (cx, cy) in enumerate(cfg.aperture_centers_m):
        phase = 2 * math.pi * (s[0] * pitch * cy + s[1] * pitch * cx) / (cfg.wavelength_m * cfg.focal_length_m)
        expected = tilted[0, j] * complex(math.cos(phase), math.sin(phase))
        assert torch.allclose(translated[0, j], expected, atol=1e-12 * float(translated.abs().max()))


def test_series_bound_holds_for_the_pupil_weight(telescope64: Telescope) -> None:
    """The truncated series of the phasor stays within its stated bound at random image positions."""
    series = TiltSeries(1.5, 4)
    weights = series.weights(telescope64).to(torch.complex128)  # (Q, 2, n_c, n_c)
    inside = telescope64.pupil > 0
    bound = series.bound(telescope64)
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(8):
        s = rng.uniform(-1.5, 1.5, (2, 2))
        exact = tilt_weights(telescope64, torch.tensor(s[None]))[0].to(torch.complex128)
        t0, t1 = series.chebyshev(s[0]), series.chebyshev(s[1])
        approx = torch.stack([torch.einsum("q,qyx->yx", torch.as_tensor(t).to(torch.complex128), weights[:, j])
                              for j, t in enumerate((t0, t1))])
        worst = max(worst, float((approx - exact).abs()[inside].max()))
    assert 0 < worst <= bound
    assert TiltSeries(1.5, 5).bound(telescope64) < bound / 5  # the tail falls fast with the degree


def test_tilt_series_picks_the_lowest_degree_within_tolerance(telescope64: Telescope) -> None:
    series = tilt_series(1.0, telescope64, tolerance=1e-4)
    assert series.bound(telescope64) <= 1e-4 < TiltSeries(1.0, series.degree - 1).bound(telescope64)
    assert series.size == (series.degree + 1) * (series.degree + 2) // 2
    with pytest.raises(ValueError, match="needs a Chebyshev degree above"):
        tilt_series(200.0, telescope64)
    with pytest.raises(ValueError, match="degree"):
        TiltSeries(1.0, MAX_TILT_DEGREE + 1)


def test_series_response_matches_direct_propagation(sensor64: PistonSensor) -> None:
    """The fast path's region responses at any image positions in the square, against a direct
    calibration with the sub-apertures tilted there: relative error below 1e-4 (issue target 1e-3)."""
    radius = 1.5
    series = tilt_series(radius, sensor64.telescope)
    aberr = sensor64.telescope.random_aberrations(2, 0.05, torch.Generator().manual_seed(0))
    bench = Perturbation(layer_shifts_neurons=((0, 0), (0, 1), (0, 0)))  # a misaligned bench as well
    tables = sensor64.image_motion_response(series, aberr, bench)
    rng = np.random.default_rng(1)
    positions = [rng.uniform(-radius, radius, (2, 2)) for _ in range(4)] + [np.array([[radius, -radius]] * 2)]
    worst = 0.0
    for row in (0, 1):
        for s in positions:
            first, second, b, c = tables.response(np.array([row]), s[None, 0], s[None, 1]).transpose(1, 0, 2)
            a = first + second
            p = Perturbation(layer_shifts_neurons=bench.layer_shifts_neurons,
                             subaperture_tilts_neurons=(tuple(s[0]), tuple(s[1])))
            direct = sensor64.calibrate(aberr[row:row + 1], p)
            scale = float(direct.a.max())
            for fast, slow in ((a, direct.a), (b, direct.b), (c, direct.c)):
                worst = max(worst, float(np.abs(fast - slow.numpy()).max()) / scale)
            with torch.no_grad():
                alone = sensor64.network.region_energies(sensor64.subaperture_outputs(aberr[row:row + 1], p)[:, 1])
            assert np.allclose(second, alone.numpy(), rtol=0, atol=1e-4 * scale)
    assert worst < 1e-4
    still = sensor64.calibrate(aberr[:1], bench)
    forms = tables.response(np.array([0]), np.zeros((1, 2)), np.zeros((1, 2)))[0]
    for fast, slow in ((forms[0] + forms[1], still.a), (forms[2], still.b), (forms[3], still.c)):
        assert np.allclose(fast, slow.numpy(), rtol=0, atol=1e-5 * float(still.a.max()))  # no motion: still


def test_positions_outside_the_square_are_refused() -> None:
    series = TiltSeries(0.5, 3)
    with pytest.raises(ValueError, match=r"outside the \+-0.5 neurons"):
        series.chebyshev(np.array([[0.2, -0.51]]))


def test_bad_tilts_are_refused(sensor64: PistonSensor) -> None:
    with pytest.raises(ValueError, match="one \\(dy, dx\\) per sub-aperture"):
        sensor64.calibrate(None, Perturbation(subaperture_tilts_neurons=((0.1, 0.0),)))
    with pytest.raises(ValueError, match="pair"):
        Perturbation(subaperture_tilts_neurons=((0.1, 0.0, 0.2), (0, 0)))
    with pytest.raises(ValueError, match="shape"):
        tilt_weights(sensor64.telescope, torch.zeros(1, 3, 2))
    with pytest.raises(ValueError, match="NaN"):
        tilt_weights(sensor64.telescope, torch.tensor([[[math.nan, 0.0], [0.0, 0.0]]]))
