"""Two wavelengths: material dispersion, the second band's optics, unwrapping, the fringe-order evaluation."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from odnn.dispersion import MATERIALS, phase_scale, refractive_index, synthetic_wavelength_m
from odnn.network import DiffractiveNetwork, NetworkConfig
from odnn.perturbation import Perturbation
from odnn.readout import unwrap_two_wavelength
from odnn.regions import RegionLayout
from odnn.sensor import PistonSensor
from odnn.sensor_io import load_network, save_network
from odnn.telescope import TelescopeConfig
from odnn.two_wavelength import FringeEvalConfig, clopper_pearson, evaluate_two_wavelength

SMALL_TEL = TelescopeConfig(grid_n=100)
DUAL_NET = NetworkConfig(pad_factor=4.0, regions=RegionLayout(size_px=6, radius_px=20), pixels="point", subpixels=1,
                         material="fused_silica", second_wavelength_m=560e-9)


@pytest.fixture(scope="module")
def dual_sensor() -> PistonSensor:
    return PistonSensor(DiffractiveNetwork(SMALL_TEL, DUAL_NET, torch.Generator().manual_seed(4)),
                        dtype=torch.complex128)


@pytest.mark.parametrize(("material", "wavelength_nm", "index"), [
    ("fused_silica", 587.6, 1.45846),  # the d line (Malitson's table)
    ("fused_silica", 632.8, 1.45702),
    ("fused_silica", 486.1, 1.46313),  # F line
    ("n-bk7", 587.6, 1.51680),  # Schott's nd
    ("n-bk7", 486.1, 1.52238),  # Schott's nF
])
def test_sellmeier_indices_match_the_published_values(material: str, wavelength_nm: float, index: float) -> None:
    assert refractive_index(material, wavelength_nm * 1e-9) == pytest.approx(index, abs=3e-5)


def test_phase_scale_is_one_over_lambda_without_a_material_and_dispersive_with_one() -> None:
    assert phase_scale(None, 640e-9, 600e-9) == pytest.approx(600 / 640, rel=1e-15)
    silica = phase_scale("fused_silica", 560e-9, 600e-9)
    n560, n600 = refractive_index("fused_silica", 560e-9), refractive_index("fused_silica", 600e-9)
    assert silica == pytest.approx((n560 - 1) / (n600 - 1) * 600 / 560, rel=1e-12)
    assert silica > 600 / 560  # normal dispersion: the index rises towards the blue
    assert silica == pytest.approx(1.0748, abs=1e-4)  # docs/PHYSICS.md, "Two wavelengths"
    assert phase_scale("fused_silica", 600e-9, 600e-9) == 1.0


def test_bad_materials_and_bands_are_refused_with_the_fix() -> None:
    with pytest.raises(ValueError, match="no dispersion data; use one of fused_silica, n-bk7"):
        NetworkConfig(material="unobtainium")
    with pytest.raises(ValueError, match="outside 210-3710 nm"):
        refractive_index("fused_silica", 5e-6)
    with pytest.raises(ValueError, match="needs the layers' material"):
        NetworkConfig(second_wavelength_m=640e-9)
    small = replace(DUAL_NET, second_wavelength_m=600e-9)
    with pytest.raises(ValueError, match="equals the telescope's wavelength"):
        DiffractiveNetwork(SMALL_TEL, small)
    with pytest.raises(ValueError, match=r"synthetic wavelength of only 1\.67 waves"):
        DiffractiveNetwork(SMALL_TEL, replace(DUAL_NET, second_wavelength_m=1500e-9))
    with pytest.raises(ValueError, match="are equal"):
        synthetic_wavelength_m(600e-9, 600e-9)
    assert sorted(MATERIALS) == ["fused_silica", "n-bk7"]


def test_the_second_band_sees_the_layers_scaled_by_the_dispersion(dual_sensor: PistonSensor) -> None:
    net = dual_sensor.network
    design = net.layer_phases()
    second = net.layer_phases(dual_sensor.band_perturbation(1))
    ratio = phase_scale("fused_silica", 560e-9, 600e-9)
    assert torch.allclose(second, design * ratio, rtol=1e-6, atol=1e-6)
    # a detuned bench stays detuned in the second band
    detuned = dual_sensor.band_perturbation(1, Perturbation(wavelength_m=601e-9))
    assert detuned.wavelength_m == pytest.approx(561e-9, rel=1e-12)
    assert dual_sensor.band_perturbation(0) is net.perturbation
    with pytest.raises(ValueError, match="band 2 does not exist"):
        dual_sensor.band_perturbation(2)


def test_linearity_theorem_holds_in_the_second_band(dual_sensor: PistonSensor) -> None:
    """The second band's two-pass response gives its brute-force energies at every piston (in metres)."""
    aberr = dual_sensor.telescope.random_aberrations(1, 0.05, torch.Generator().manual_seed(1))
    piston_m = torch.tensor([-2.3, -0.4, 0.0, 0.7, 3.1], dtype=torch.float64) * 600e-9
    bench = dual_sensor.band_perturbation(1)
    response = dual_sensor.calibrate_bands(aberr)[1]
    fast = response.energies(2 * math.pi * piston_m / 560e-9)
    slow = dual_sensor.region_energies(piston_m, aberr.expand(5, -1, -1), bench)
    assert ((fast - slow).norm() / slow.norm()).item() < 1e-9
    # and it is not the first band's response
    first = dual_sensor.calibrate_bands(aberr)[0].energies(2 * math.pi * piston_m / 600e-9)
    assert ((first - slow).norm() / slow.norm()).item() > 1e-2


@pytest.mark.parametrize("second_nm", [560.0, 640.0])
def test_unwrapping_recovers_every_piston_within_half_a_synthetic_wavelength(second_nm: float) -> None:
    first, second = 600e-9, second_nm * 1e-9
    half = synthetic_wavelength_m(first, second) / 2
    piston = np.linspace(-0.999 * half, 0.999 * half, 5001)
    wrap = lambda x: np.remainder(x + math.pi, 2 * math.pi) - math.pi  # noqa: E731
    estimate, order, coarse = unwrap_two_wavelength(wrap(2 * math.pi * piston / first),
                                                    wrap(2 * math.pi * piston / second), first, second)
    np.testing.assert_allclose(estimate, piston, atol=1e-15)
    np.testing.assert_allclose(coarse, piston, atol=1e-15)
    np.testing.assert_array_equal(order, np.floor(piston / first + 0.5))
    # beyond the range the reading aliases by one synthetic wavelength
    beyond = np.array([1.2 * half])
    estimate, _, _ = unwrap_two_wavelength(wrap(2 * math.pi * beyond / first), wrap(2 * math.pi * beyond / second),
                                           first, second)
    assert estimate[0] == pytest.approx(beyond[0] - 2 * half, abs=1e-15)
    # torch in, torch out
    t = torch.tensor(piston[:5])
    out = unwrap_two_wavelength(2 * math.pi * t / first, 2 * math.pi * t / second, first, second)[0]
    assert isinstance(out, torch.Tensor) and torch.allclose(out, t, atol=1e-15)


def test_clopper_pearson_matches_the_rule_of_three_and_the_exact_interval() -> None:
    low, high = clopper_pearson(0, 3000)
    assert low == 0.0 and high == pytest.approx(-math.log(0.025) / 3000, rel=2e-3)
    low, high = clopper_pearson(5, 100)
    assert (low, high) == pytest.approx((0.01643, 0.11284), abs=1e-4)  # exact binomial 95 % interval


def test_fringe_order_evaluation_is_exact_without_noise_and_fails_past_the_range(dual_sensor: PistonSensor) -> None:
    clean = evaluate_two_wavelength(dual_sensor, FringeEvalConfig(samples=400, photons=0, aberration_waves=0))
    assert clean["fringe_order_errors"] == 0
    assert clean["piston_rmse_waves"] < 1e-9
    assert clean["unambiguous_range_waves"] == pytest.approx(7.0)
    assert [b["wavelength_m"] for b in clean["bands"]] == [600e-9, 560e-9]
    # past half a synthetic wavelength (+-7 waves) the pistons alias: about (10 - 7) / 10 of them are wrong
    wide = evaluate_two_wavelength(dual_sensor, FringeEvalConfig(samples=400, range_waves=10, photons=0,
                                                                 aberration_waves=0))
    assert 0.2 < wide["fringe_order_error_rate"] < 0.4
    assert set(wide["fringe_order_slips"]) == {-14, 14}
    noisy = evaluate_two_wavelength(dual_sensor, FringeEvalConfig(samples=400, photons=1e3, aberration_waves=0.05,
                                                                  pistons_per_aberration=200))
    assert noisy["piston_rmse_waves"] > clean["piston_rmse_waves"]
    with pytest.raises(ValueError, match="needs a two-wavelength sensor"):
        one_band = DiffractiveNetwork(SMALL_TEL, replace(DUAL_NET, second_wavelength_m=None))
        evaluate_two_wavelength(PistonSensor(one_band))


def test_a_calibration_in_place_reads_aberrated_benches_exactly(dual_sensor: PistonSensor) -> None:
    # 0.3 waves of aberration: the design's calibration misreads many orders, each bench's own reads all
    bench = {"samples": 400, "photons": 0, "aberration_waves": 0.3, "pistons_per_aberration": 50, "seed": 3}
    design = evaluate_two_wavelength(dual_sensor, FringeEvalConfig(**bench))
    in_place = evaluate_two_wavelength(dual_sensor, FringeEvalConfig(**bench, calibration="in-place"))
    assert design["fringe_order_errors"] > 0 and design["config"]["calibration"] == "design"
    assert in_place["fringe_order_errors"] == 0 and in_place["piston_rmse_waves"] < 1e-9
    with pytest.raises(ValueError, match="calibration = 'lab' is not one of"):
        FringeEvalConfig(calibration="lab")


def test_sensor_files_keep_the_bands_and_one_band_files_read_as_before(tmp_path, dual_sensor: PistonSensor) -> None:
    path = tmp_path / "dual.pt"
    save_network(dual_sensor.network, path)
    back = load_network(path)
    assert back.config.material == "fused_silica" and back.wavelengths_m == (600e-9, 560e-9)
    payload = torch.load(path, weights_only=True)
    assert payload["network"]["second_wavelength_m"] == 560e-9
    single = DiffractiveNetwork(SMALL_TEL, replace(DUAL_NET, material=None, second_wavelength_m=None))
    save_network(single, tmp_path / "one.pt")
    keys = torch.load(tmp_path / "one.pt", weights_only=True)["network"]
    assert "material" not in keys and "second_wavelength_m" not in keys
