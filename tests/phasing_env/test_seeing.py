"""The physical seeing (:mod:`phasing_env.disturbances.seeing`): the theory against closed forms, the
environment's synthesis against the theory, and bad parameters."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import special

import phasing_env
from phasing_env import DisturbanceConfig
from phasing_env.disturbances.seeing import (
    R0_WAVELENGTH_M,
    SeeingConfig,
    levinson,
    seeing_autocovariance,
    seeing_statistics,
)

from . import open_loop_m

RAD2_TO_M2 = (R0_WAVELENGTH_M / (2 * math.pi)) ** 2


def von_karman_structure_rad2(r: float, r0: float, outer: float) -> float:
    """The von Karman phase structure function at 500 nm in closed form (Bessel K_5/6)."""
    x = 2 * math.pi * r / outer
    return 0.17253 * (outer / r0) ** (5 / 3) * (
        1 - 2 * math.pi ** (5 / 6) / math.gamma(5 / 6) * (r / outer) ** (5 / 6) * special.kv(5 / 6, x))


@pytest.mark.parametrize(("baseline", "outer"), [(0.02, 25.0), (0.5, 25.0), (0.02, 0.5)])
def test_point_apertures_give_the_phase_structure_function(baseline: float, outer: float) -> None:
    cfg = SeeingConfig(baseline_m=baseline, aperture_diameter_m=baseline * 1e-3, outer_scale_m=outer)
    variance = seeing_autocovariance(0.0, cfg)[0] / RAD2_TO_M2
    assert variance == pytest.approx(von_karman_structure_rad2(baseline, cfg.r0_m, outer), rel=2e-3)


def test_an_infinite_outer_scale_gives_kolmogorov() -> None:
    # D(B) = 6.88 (B / r0)^(5/3) (1 - 1.485 (B / L0)^(1/3) + ...): 0.1 % off at L0 = 2e8 B
    cfg = SeeingConfig(aperture_diameter_m=2e-5, outer_scale_m=4e6)
    variance = seeing_autocovariance(0.0, cfg)[0] / RAD2_TO_M2
    assert variance == pytest.approx(6.88 * (cfg.baseline_m / cfg.r0_m) ** (5 / 3), rel=3e-3)


def test_theory_scales_as_r0_and_averages_over_the_aperture() -> None:
    base = SeeingConfig()
    rms, tau = seeing_statistics(base)
    assert seeing_statistics(SeeingConfig(r0_m=0.2))[0] == pytest.approx(rms * 2 ** (-5 / 6), rel=1e-9)
    point = seeing_statistics(SeeingConfig(aperture_diameter_m=1e-5))[0]
    assert rms < point  # aperture averaging removes the small scales
    # Frozen flow: the time scale is the baseline over the wind speed, and only the wind along it counts.
    assert seeing_statistics(SeeingConfig(wind_speed_m_per_s=20.0))[1] == pytest.approx(tau / 2, rel=1e-3)
    across = seeing_autocovariance(1e-3, SeeingConfig(wind_direction_rad=math.pi / 2))[0]
    assert across != pytest.approx(seeing_autocovariance(1e-3, base)[0], rel=0.05, abs=0)


def test_preset_seeing_in_the_environment_matches_the_theory() -> None:
    # 256 x 2000 frames: the estimates scatter by 0.3 % (RMS), 0.003 (autocorrelation) and 1.5 % (1/e time)
    # over seeds, measured with the synthesis alone
    n, steps = 256, 2000
    d = open_loop_m("seeing", n, steps, 3, aberration_rms_waves=0.0)[0]
    cfg = phasing_env.PRESETS["seeing"].seeing
    theory = seeing_autocovariance(np.arange(11) / 1000.0, cfg)
    assert np.sqrt(np.mean(d**2)) == pytest.approx(math.sqrt(theory[0]), rel=0.02)  # stationary from frame 0
    assert np.sqrt(np.mean(d[0] ** 2)) == pytest.approx(math.sqrt(theory[0]), rel=0.15)  # 256 samples
    var = np.mean(d**2)
    for lag in (1, 2, 4, 10):
        acf = np.mean(d[:-lag] * d[lag:]) / var
        assert acf == pytest.approx(theory[lag] / theory[0], abs=0.012), lag
    # the 1/e time from the simulated autocorrelation, interpolated between frames
    acf = np.array([np.mean(d[:-k] * d[k:]) / var if k else 1.0 for k in range(8)])
    k = int(np.argmax(acf < math.exp(-1)))
    tau = (k - 1 + (acf[k - 1] - math.exp(-1)) / (acf[k - 1] - acf[k])) / 1000.0
    assert tau == pytest.approx(seeing_statistics(cfg)[1], rel=0.05)


def test_levinson_reproduces_the_autocovariance() -> None:
    gamma = seeing_autocovariance(np.arange(13) / 1000.0, SeeingConfig())
    phi, err = levinson(gamma)
    toeplitz = gamma[np.abs(np.subtract.outer(np.arange(12), np.arange(12)))]
    assert np.allclose(toeplitz @ phi, gamma[1:], rtol=1e-10, atol=0)  # the Yule-Walker equations
    assert err == pytest.approx(gamma[0] - phi @ gamma[1:], rel=1e-10)


@pytest.mark.parametrize(("fields", "message"), [
    ({"r0_m": 0.0}, "r0_m must be > 0"),
    ({"wind_speed_m_per_s": -1.0}, "wind_speed_m_per_s must be > 0"),
    ({"outer_scale_m": 0.0}, "outer_scale_m must be > 0"),
    ({"aperture_diameter_m": 0.0}, "aperture_diameter_m must be > 0"),
    ({"baseline_m": -0.02}, "baseline_m must be > 0"),
    ({"aperture_diameter_m": 0.03}, "aperture_diameter_m must be <= baseline_m"),
])
def test_bad_seeing_parameters(fields: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        DisturbanceConfig(seeing=fields)


def test_seeing_and_generic_turbulence_are_exclusive() -> None:
    with pytest.raises(ValueError, match="turbulence_rms_m must be 0 when seeing is given"):
        DisturbanceConfig(seeing=SeeingConfig(), turbulence_rms_m=1e-8)
    with pytest.raises(TypeError, match="the fields of SeeingConfig"):
        DisturbanceConfig(seeing={"r0": 0.1})
