"""The seeing theory against a moving hcipy phase screen.

What is validated: :func:`phasing_env.disturbances.seeing.seeing_autocovariance` for the default
:class:`SeeingConfig` (r0 = 0.10 m at 500 nm, L0 = 25 m, v = 10 m/s along the baseline, B = 20 mm,
D = 10 mm), i.e. the variance of the atmospheric differential piston and its autocorrelation at lags of
0.5, 1, 2 and 4 times ``B / v``.

Why it is independent: the theory is a Hankel integral, in Fourier space, of the von Karman spectrum
times the Airy filter of the apertures, with the lags entering through ``C_p(|B +- v tau|)``. Here an
hcipy :class:`InfiniteAtmosphericLayer` (hcipy's own r0 -> Cn^2 conversion and its real-space
Bessel-K covariance) is blown across two circular apertures made with ``make_circular_aperture`` on its
pupil grid; each piston is the aperture-weighted mean of the pixels and the lags are the frozen-flow
translation of the screen. Only the physical parameters are shared. The fast test computes the expected
value of the screen's statistics exactly (pixel-sampled apertures, hcipy's covariance) and also pins the
pixel size; the slow one measures them on the screen.

How the screen is set up, and why:

* ``stencil_length`` is the whole grid width. hcipy's default stencil (two columns and a few random
  pixels further back) is a Markov approximation. On a grid of pupil size it lacks power beyond about
  ten pixels. With the default stencil on the 30 mm x 10 mm grid the measured phase structure function
  was 0.61 of von Karman at 0.1 m and 0.19 at 2 m. The variance of the differential piston came out
  0.954 +- 0.010 of the theory, and the autocorrelation was 0.78 / 0.40 / 0.07 / 0.00 against
  0.84 / 0.58 / 0.38 / 0.26. When each new column is conditioned on the whole window of ``W`` columns,
  the joint law of any ``W + 1`` consecutive columns is exact: by induction, since the Gaussian
  conditional is exact. Every second moment measured here spans at most ``5 B + D = 0.11 m < W``.
  Scales beyond ``W`` are only approximate, which changes the sampling error but not the expected values.
* The pixel is ``D / 8``. The pixel-sampled expectation differs from the continuous theory by 0.1 %, and
  a finer grid moves it by less than 0.2 % (down to ``D / 32``). Finer *screens* are numerically
  unusable at L0 = 25 m with the whole-window stencil. hcipy inverts the stencil covariance directly:
  its condition number is 2.5e9 at ``D / 8`` and 1.1e10 / 3.2e10 at ``D / 12`` / ``D / 16``. The
  innovation variance of a new column then comes out 1.0016 / 1.034 / 1.19 times a well-conditioned
  reference, and the differential-piston variance 1.09 / 1.54 times the theory. ``D / 10`` is still
  clean (0.9993). :func:`_innovation_trace_ratio` guards this.
* The screen moves by whole pixels and ``use_interpolation`` is off, so the frozen flow is exact. The
  layer is read every ``nx - 4`` columns; the overlap with the previous read is asserted to be an exact
  shift. The strip of columns is then slid under the aperture weights: this is the weighted mean of
  the screen at each one-pixel time step.
* The statistical tolerances are 3 standard errors. The errors come from 7 seeds of this length, which
  agree with the batch means over 20 segments (they are reported on failure). The variance has a
  standard error of 1.5 %, and the autocorrelation at 0.5, 1, 2 and 4 ``B / v`` has 0.0022, 0.0055,
  0.008 and 0.009. The differential piston over 20 mm still has a long correlation tail from scales
  up to L0 (the integral of rho^2 is 3.1 ``B / v``), so 500 m of screen gives only about 4000
  independent samples.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from scipy import linalg

from phasing_env.disturbances.seeing import R0_WAVELENGTH_M, SeeingConfig, seeing_autocovariance

hcipy = pytest.importorskip("hcipy")

CONFIG = SeeingConfig()
#: Lags, in units of the baseline crossing time ``B / v``.
LAG_CROSSINGS = (0.5, 1.0, 2.0, 4.0)
PIXELS_PER_DIAMETER = 8
#: Width of the screen (x, along the wind): more than the ``5 B + D`` the statistics span.
WINDOW_M = 0.12
#: Screen columns (one time step each) kept, after the burn-in: 500 m of screen, 25,000 ``B``.
COLUMNS = 400_000
BURN_IN_COLUMNS = 8_000
SEGMENTS = 20
SEED = 1
VARIANCE_TOLERANCE = 0.045  # 3 x 1.5 %
ACF_TOLERANCE = (0.007, 0.017, 0.024, 0.027)  # 3 x (0.0022, 0.0055, 0.008, 0.009), absolute


def _grid(pixels_per_diameter: int):
    """The pupil grid: ``WINDOW_M`` wide, one aperture diameter high, centred on the baseline."""
    px = CONFIG.aperture_diameter_m / pixels_per_diameter
    nx = round(WINDOW_M / px)
    return hcipy.make_pupil_grid([nx, pixels_per_diameter], [nx * px, pixels_per_diameter * px]), px


def _difference_weights(grid) -> np.ndarray:
    """Weights whose dot with a phase screen is the piston at ``+B/2`` minus the piston at ``-B/2``."""
    half = CONFIG.baseline_m / 2
    plus = hcipy.make_circular_aperture(CONFIG.aperture_diameter_m, center=[half, 0.0])(grid)
    minus = hcipy.make_circular_aperture(CONFIG.aperture_diameter_m, center=[-half, 0.0])(grid)
    return np.asarray(plus / plus.sum() - minus / minus.sum())


def _lag_pixels(px: float) -> np.ndarray:
    lags = np.array([0.0, *LAG_CROSSINGS]) * CONFIG.baseline_m / px
    assert np.allclose(lags, lags.round()), "the lags must be whole pixels of frozen-flow translation"
    return lags.round().astype(int)


def _pixel_sampled_autocovariance(pixels_per_diameter: int) -> np.ndarray:
    """Exact autocovariance (m^2) of the pixel-sampled differential piston at the test's lags. It uses
    hcipy's von Karman phase covariance in real space, so it is what the screen should give on average."""
    grid, px = _grid(pixels_per_diameter)
    w = _difference_weights(grid)
    used = w != 0
    x, y, w = grid.x[used], grid.y[used], w[used]
    covariance = hcipy.phase_covariance_von_karman(CONFIG.r0_m, CONFIG.outer_scale_m)
    out = []
    for shift in _lag_pixels(px) * px:
        dx = (x[:, None] - x[None, :] - shift).ravel()
        dy = (y[:, None] - y[None, :]).ravel()
        c = np.asarray(covariance(hcipy.CartesianGrid(hcipy.UnstructuredCoords((dx, dy))))).reshape(x.size, x.size)
        out.append(w @ c @ w)
    return np.array(out) * (R0_WAVELENGTH_M / (2 * math.pi)) ** 2


def test_pixel_sampled_expectation_matches_theory() -> None:
    """The expectation of the screen's statistics (at the test's pixel and twice finer) is the theory."""
    px = CONFIG.aperture_diameter_m / PIXELS_PER_DIAMETER
    lags = _lag_pixels(px)
    theory = seeing_autocovariance(lags * px / CONFIG.wind_speed_m_per_s, CONFIG)
    coarse = _pixel_sampled_autocovariance(PIXELS_PER_DIAMETER)
    fine = _pixel_sampled_autocovariance(2 * PIXELS_PER_DIAMETER)
    for sampled in (coarse, fine):
        assert sampled[0] / theory[0] == pytest.approx(1.0, abs=0.005)
        np.testing.assert_allclose(sampled[1:] / sampled[0], theory[1:] / theory[0], atol=0.002)
    assert fine[0] / coarse[0] == pytest.approx(1.0, abs=0.01), "the pixel does not resolve the aperture"


def _innovation_trace_ratio(layer) -> float:
    """Trace of hcipy's innovation covariance of a new column, over a well-conditioned reference.

    The reference is the same Gaussian conditional, written in differences from one stencil pixel. Its
    entries are then structure-function values, so the piston variance (about ``(L0 / r0)^(5/3)``) no
    longer swamps the pixel-scale terms. hcipy works with Cn^2 = 1 at a wavelength of 1 m.
    """
    grid = layer.input_grid
    x = np.concatenate([grid.x[layer.stencil_left], layer.new_grid_left.x])
    y = np.concatenate([grid.y[layer.stencil_left], layer.new_grid_left.y])
    m = int(layer.num_stencils_horizontal)
    r0 = hcipy.fried_parameter_from_Cn_squared(1, 1)
    separations = hcipy.CartesianGrid(hcipy.UnstructuredCoords(((x[:, None] - x[None]).ravel(),
                                                                (y[:, None] - y[None]).ravel())))
    d = np.asarray(hcipy.phase_structure_function_von_karman(r0, layer.L0)(separations)).reshape(x.size, x.size)
    d[np.eye(x.size, dtype=bool)] = 0.0
    origin = hcipy.CartesianGrid(hcipy.UnstructuredCoords((np.zeros(1), np.zeros(1))))
    s = 0.5 * (d[0][:, None] + d[0][None, :] - d)  # cov(phi_i - phi_0, phi_j - phi_0)
    s[0, :] = s[:, 0] = -0.5 * d[0]  # cov(phi_0, phi_j - phi_0)
    s[0, 0] = hcipy.phase_covariance_von_karman(r0, layer.L0)(origin)[0]
    conditional = s[m:, m:] - s[:m, m:].T @ linalg.cho_solve(linalg.cho_factor(s[:m, :m]), s[:m, m:])
    return float(np.trace(layer.B_horizontal @ layer.B_horizontal.T) / np.trace(conditional))


def _screen_strip() -> tuple[np.ndarray, np.ndarray, float, float]:
    """Blow the layer across the grid. Returns the optical-path strip ``(ny, columns)`` in metres, the
    difference weights, the pixel, and the innovation check."""
    grid, px = _grid(PIXELS_PER_DIAMETER)
    nx = grid.dims[0]
    layer = hcipy.InfiniteAtmosphericLayer(
        grid, hcipy.Cn_squared_from_fried_parameter(CONFIG.r0_m, R0_WAVELENGTH_M), CONFIG.outer_scale_m,
        CONFIG.wind_speed_m_per_s, use_interpolation=False, seed=SEED, stencil_length=nx)
    innovation = _innovation_trace_ratio(layer)
    step = nx - 4  # columns per read; the 4 left over check the shift
    to_path = R0_WAVELENGTH_M / (2 * math.pi)
    previous = np.array(layer.phase_for(R0_WAVELENGTH_M).shaped)
    reads = -(-(COLUMNS + BURN_IN_COLUMNS + nx) // step)
    columns = []
    for i in range(1, reads + 1):
        layer.evolve_until(i * step * px / CONFIG.wind_speed_m_per_s)
        screen = np.array(layer.phase_for(R0_WAVELENGTH_M).shaped)
        if not np.array_equal(screen[:, :nx - step], previous[:, step:]):
            raise AssertionError(f"read {i}: the layer did not move by exactly {step} whole pixels")
        columns.append(screen[:, nx - step:])
        previous = screen
    strip = np.hstack(columns) * to_path  # strip column j + c is screen column c after j one-pixel steps
    weights = _difference_weights(grid).reshape(grid.shape)
    # The last screen is the last nx columns of the strip: its weighted mean is the last sample.
    last = float(weights.ravel() @ (np.asarray(layer.phase_for(R0_WAVELENGTH_M)) * to_path))
    assert float(np.sum(weights * strip[:, -nx:])) == pytest.approx(last, rel=1e-9, abs=1e-15)
    return strip, weights, px, innovation


@pytest.mark.slow
def test_differential_piston_on_a_moving_hcipy_screen() -> None:
    """Variance and autocorrelation of the measured differential piston are the theory's."""
    state = np.random.get_state()  # noqa: NPY002  (checked unchanged: hcipy must use its own generator)
    start = time.perf_counter()
    strip, weights, px, innovation = _screen_strip()
    assert innovation == pytest.approx(1.0, abs=0.01), "hcipy's stencil inversion has lost precision"

    nx = weights.shape[1]
    n = strip.shape[1] - nx + 1
    piston = np.zeros(n)
    for j in np.flatnonzero(np.abs(weights).sum(axis=0)):
        piston += weights[:, j] @ strip[:, j:j + n]
    piston = piston[BURN_IN_COLUMNS:BURN_IN_COLUMNS + COLUMNS]

    lags = _lag_pixels(px)
    theory = seeing_autocovariance(lags * px / CONFIG.wind_speed_m_per_s, CONFIG)

    def autocovariance(p: np.ndarray) -> np.ndarray:  # the process has zero mean: no mean is removed
        return np.array([np.mean(p[:p.size - k] * p[k:]) for k in lags])

    measured = autocovariance(piston)
    segments = np.array([autocovariance(s) for s in np.array_split(piston, SEGMENTS)])
    se_var = np.std(segments[:, 0] / theory[0], ddof=1) / math.sqrt(SEGMENTS)
    se_acf = np.std(segments[:, 1:] / segments[:, :1], axis=0, ddof=1) / math.sqrt(SEGMENTS)
    ratio = measured[0] / theory[0]
    acf, acf_theory = measured[1:] / measured[0], theory[1:] / theory[0]
    report = (f"variance ratio {ratio:.4f} +- {se_var:.4f} (batch); acf at {LAG_CROSSINGS} B/v: "
              f"screen {np.round(acf, 4)} +- {np.round(se_acf, 4)}, theory {np.round(acf_theory, 4)}; "
              f"innovation check {innovation:.4f}; {time.perf_counter() - start:.1f} s")
    print(report)

    assert abs(ratio - 1) <= VARIANCE_TOLERANCE, report
    for lag, got, want, tol in zip(LAG_CROSSINGS, acf, acf_theory, ACF_TOLERANCE, strict=True):
        assert abs(got - want) <= tol, f"lag {lag} B/v: {report}"
    after = np.random.get_state()  # noqa: NPY002
    assert all(np.array_equal(a, b) for a, b in zip(state, after, strict=True)), "hcipy used numpy's global RNG"
