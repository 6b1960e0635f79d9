"""The seeing theory against a moving hcipy phase screen.

What is validated: :func:`phasing_env.disturbances.seeing.seeing_autocovariance` for the default
:class:`SeeingConfig` (r0 = 0.10 m at 500 nm, L0 = 25 m, v = 10 m/s along the baseline, B = 20 mm,
D = 10 mm), i.e. the variance of the atmospheric differential piston and its autocorrelation at lags of
0.5, 1, 2 and 4 times ``B / v``.

Why it is independent: the theory is a Hankel integral, in Fourier space, of the von Karman spectrum
times the Airy filter of the apertures, with the lags entering through ``C_p(|B +- v tau|)``. Here an
hcipy ``InfiniteAtmosphericLayer`` (hcipy's own r0 -> Cn^2 conversion and its real-space Bessel-K
covariance) is blown across two circular apertures made with ``make_circular_aperture`` on its pupil
grid. Each piston is the aperture-weighted mean of the pixels, and the lags are the frozen-flow
translation of the screen. Only the physical parameters are shared.

There are three levels:

1. fast: the exact statistics of the pixel-sampled apertures under hcipy's covariance equal the theory;
2. slow, deterministic: the stationary statistics that the layer's extrusion matrices imply equal (1);
3. slow, statistical: the differential piston measured on 500 m of moving screen equals the theory.

How the screen is set up, and why:

* ``stencil_length`` is the whole grid width. hcipy's default stencil (two columns and a few random
  pixels further back) is a Markov approximation. On a grid of pupil size it lacks power beyond about
  ten pixels. On the 30 mm x 10 mm grid, the measured phase structure function was 0.61 of von Karman
  at 0.1 m and 0.19 at 2 m. The differential-piston variance was 0.954 +- 0.010 of the theory, and the
  autocorrelation was 0.78 / 0.40 / 0.07 / 0.00 against 0.84 / 0.58 / 0.38 / 0.26. When each new
  column is conditioned on the whole window of ``W`` columns, the joint law of ``W + 1`` consecutive
  columns is exact in exact arithmetic (by induction, since the Gaussian conditional is exact). Every
  second moment measured here spans at most ``5 B + D = 0.11 m < W``. Scales beyond ``W`` are only
  approximate, which changes the sampling error but not the expected values.
* The pixel is ``D / 8``. The pixel-sampled expectation is within 0.11 % of the continuous theory,
  and a finer aperture sampling moves it by less than 0.2 % (checked down to ``D / 32``). Finer
  *screens* are limited by hcipy's numerics at L0 = 25 m. It inverts the stencil covariance directly,
  whose condition number is 2.5e9, 5.6e9 and 1.1e10 at ``D / 8``, ``D / 10`` and ``D / 12``. Level 2
  then gives a stationary variance of 1.0053, 0.9839 and 1.087 times the exact one, and single 500 m
  runs measured 1.006 +- 0.006 (7 seeds), 0.981 +- 0.007 (5 seeds) and 1.090 +- 0.016 (1 seed).
  ``D / 16`` gave 1.54. Level 2 guards this bias (it must stay below 1 %).
* The screen moves by whole pixels and ``use_interpolation`` is off, so the frozen flow is exact. The
  layer is read every ``nx - 4`` columns, and its overlap with the previous read is asserted to be an
  exact shift. The stitched strip is then slid under the aperture weights, which gives the weighted
  mean of the screen at every one-pixel time step. The last sample is checked against the layer.
* The statistical tolerances are 3 standard errors. The errors come from 7 seeds of this length, which
  agree with the batch means over 20 segments (reported on failure). The variance has a standard
  error of 1.5 %, and the autocorrelation at 0.5, 1, 2 and 4 ``B / v`` has 0.0022, 0.0055, 0.008 and
  0.009. The differential piston over 20 mm keeps a long correlation tail from scales up to L0 (the
  integral of rho^2 is 3.1 ``B / v``), so 500 m of screen is only about 4000 independent samples.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from phasing_env.disturbances.seeing import R0_WAVELENGTH_M, SeeingConfig, seeing_autocovariance

hcipy = pytest.importorskip("hcipy")

CONFIG = SeeingConfig()
#: Lags, in units of the baseline crossing time ``B / v``.
LAG_CROSSINGS = (0.5, 1.0, 2.0, 4.0)
PIXELS_PER_DIAMETER = 8
#: Width of the screen along the wind: more than the ``5 B + D`` that the statistics span.
WINDOW_M = 0.12
#: Screen columns (one time step each) kept after the burn-in: 500 m of screen, 25,000 ``B``.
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
    """``(ny, nx)`` weights whose sum against a screen is the piston at ``+B/2`` minus that at ``-B/2``."""
    half = CONFIG.baseline_m / 2
    plus = hcipy.make_circular_aperture(CONFIG.aperture_diameter_m, center=[half, 0.0])(grid)
    minus = hcipy.make_circular_aperture(CONFIG.aperture_diameter_m, center=[-half, 0.0])(grid)
    return np.asarray(plus / plus.sum() - minus / minus.sum()).reshape(grid.shape)


def _lag_pixels(px: float) -> np.ndarray:
    """Lags 0 and ``LAG_CROSSINGS`` in whole pixels of frozen-flow translation."""
    lags = np.array([0.0, *LAG_CROSSINGS]) * CONFIG.baseline_m / px
    assert np.allclose(lags, lags.round()), "the lags must be whole pixels"
    return lags.round().astype(int)


def _theory(px: float) -> np.ndarray:
    return seeing_autocovariance(_lag_pixels(px) * px / CONFIG.wind_speed_m_per_s, CONFIG)


def _pixel_sampled_autocovariance(pixels_per_diameter: int) -> np.ndarray:
    """Exact autocovariance (m^2) of the pixel-sampled differential piston at the test's lags, from
    hcipy's von Karman phase covariance in real space."""
    grid, px = _grid(pixels_per_diameter)
    w = _difference_weights(grid).ravel()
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
    theory = _theory(CONFIG.aperture_diameter_m / PIXELS_PER_DIAMETER)
    coarse = _pixel_sampled_autocovariance(PIXELS_PER_DIAMETER)
    fine = _pixel_sampled_autocovariance(2 * PIXELS_PER_DIAMETER)
    for sampled in (coarse, fine):
        assert sampled[0] / theory[0] == pytest.approx(1.0, abs=0.005)
        np.testing.assert_allclose(sampled[1:] / sampled[0], theory[1:] / theory[0], atol=0.002)
    assert fine[0] / coarse[0] == pytest.approx(1.0, abs=0.01), "the pixel does not resolve the aperture"


def _screen_model_autocovariance(layer, weights: np.ndarray, lags: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The differential piston's autocovariance (hcipy units) at in-window lags, in two versions.

    The first is the stationary value implied by the layer's extrusion, ``window' = T window + noise``
    (the Lyapunov sum, by doubling). This is exactly what the moving screen gives on average. The
    second is from the exact window covariance.
    """
    ny, nx = weights.shape
    m = nx * ny
    assert layer.num_stencils_horizontal == m, "the stencil must be the whole window"
    used = np.flatnonzero(np.abs(weights).sum(axis=0))
    pair = weights[:, used[0]:used[-1] + 1]
    probes = np.zeros((lags.size, ny, nx))
    for i, k in enumerate(lags):
        probes[i, :, k:k + pair.shape[1]] = pair
    probes = probes.reshape(lags.size, m)
    index = np.arange(m).reshape(ny, nx)  # the layer's row-major order; the new column enters at 0
    power = np.zeros((m, m))
    power[index[:, 0]] = layer.A_horizontal
    power[index[:, 1:].ravel(), index[:, :-1].ravel()] = 1.0
    noise = np.zeros((m, m))
    noise[np.ix_(index[:, 0], index[:, 0])] = layer.B_horizontal @ layer.B_horizontal.T
    for _ in range(10):  # 1024 steps (1.3 m of screen), far past the window's 0.3 m memory
        noise = noise + power @ noise @ power.T
        power = power @ power
    exact = layer.cov_matrix_horizontal[:m, :m]
    stationary = power @ exact @ power.T + noise
    return probes @ stationary @ probes[0], probes @ exact @ probes[0]


def _moving_screen(layer, px: float) -> np.ndarray:
    """Blow the layer across its grid and return the stitched strip ``(ny, columns)`` of optical path (m).
    Strip column ``j + c`` is screen column ``c`` after ``j`` one-pixel steps (up to a fixed offset)."""
    nx = layer.input_grid.dims[0]
    step = nx - 4  # columns per read; the 4 left over check the shift
    previous = np.array(layer.phase_for(R0_WAVELENGTH_M).shaped)
    columns = []
    for i in range(1, -(-(COLUMNS + BURN_IN_COLUMNS + nx) // step) + 1):
        layer.evolve_until(i * step * px / CONFIG.wind_speed_m_per_s)
        screen = np.array(layer.phase_for(R0_WAVELENGTH_M).shaped)
        if not np.array_equal(screen[:, :nx - step], previous[:, step:]):
            raise AssertionError(f"read {i}: the layer did not move by exactly {step} whole pixels")
        columns.append(screen[:, nx - step:])
        previous = screen
    return np.hstack(columns) * (R0_WAVELENGTH_M / (2 * math.pi))


@pytest.mark.slow
def test_differential_piston_on_a_moving_hcipy_screen() -> None:
    """Variance and autocorrelation of the differential piston measured on the screen are the theory's."""
    state = np.random.get_state()  # noqa: NPY002  (checked unchanged: hcipy must use its own generator)
    start = time.perf_counter()
    grid, px = _grid(PIXELS_PER_DIAMETER)
    nx = grid.dims[0]
    layer = hcipy.InfiniteAtmosphericLayer(
        grid, hcipy.Cn_squared_from_fried_parameter(CONFIG.r0_m, R0_WAVELENGTH_M), CONFIG.outer_scale_m,
        CONFIG.wind_speed_m_per_s, use_interpolation=False, seed=SEED, stencil_length=nx)
    weights = _difference_weights(grid)
    lags = _lag_pixels(px)
    theory = _theory(px)

    model, exact = _screen_model_autocovariance(layer, weights, lags)
    model_report = (f"screen model: variance {model[0] / exact[0]:.4f} x exact, "
                    f"acf {np.round(model[1:] / model[0], 4)} vs {np.round(exact[1:] / exact[0], 4)}")
    assert model[0] / exact[0] == pytest.approx(1.0, abs=0.01), f"hcipy's stencil inversion is biased: {model_report}"
    np.testing.assert_allclose(model[1:] / model[0], exact[1:] / exact[0], atol=0.002, err_msg=model_report)

    strip = _moving_screen(layer, px)
    n = strip.shape[1] - nx + 1
    piston = np.zeros(n)
    for j in np.flatnonzero(np.abs(weights).sum(axis=0)):
        piston += weights[:, j] @ strip[:, j:j + n]
    last = float(np.sum(weights * np.asarray(layer.phase_for(R0_WAVELENGTH_M)).reshape(grid.shape)))
    assert piston[-1] == pytest.approx(last * R0_WAVELENGTH_M / (2 * math.pi), rel=1e-9)
    piston = piston[BURN_IN_COLUMNS:BURN_IN_COLUMNS + COLUMNS]

    def autocovariance(p: np.ndarray) -> np.ndarray:  # the process has zero mean: none is removed
        return np.array([np.mean(p[:p.size - k] * p[k:]) for k in lags])

    measured = autocovariance(piston)
    segments = np.array([autocovariance(s) for s in np.array_split(piston, SEGMENTS)])
    se_var = np.std(segments[:, 0] / theory[0], ddof=1) / math.sqrt(SEGMENTS)
    se_acf = np.std(segments[:, 1:] / segments[:, :1], axis=0, ddof=1) / math.sqrt(SEGMENTS)
    ratio = measured[0] / theory[0]
    acf, acf_theory = measured[1:] / measured[0], theory[1:] / theory[0]
    report = (f"variance screen/theory {ratio:.4f} +- {se_var:.4f} (batch SE); acf at {LAG_CROSSINGS} B/v: "
              f"screen {np.round(acf, 4)} +- {np.round(se_acf, 4)}, theory {np.round(acf_theory, 4)}; "
              f"{model_report}; {time.perf_counter() - start:.1f} s")
    print(report)

    assert abs(ratio - 1) <= VARIANCE_TOLERANCE, report
    for lag, got, want, tol in zip(LAG_CROSSINGS, acf, acf_theory, ACF_TOLERANCE, strict=True):
        assert abs(got - want) <= tol, f"lag {lag} B/v: {report}"
    after = np.random.get_state()  # noqa: NPY002
    assert all(np.array_equal(a, b) for a, b in zip(state, after, strict=True)), "hcipy used numpy's global RNG"
