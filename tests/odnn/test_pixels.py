"""Physical pixels: the square model against analytic answers, the block model and brute force."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from odnn.data import label_of
from odnn.evaluation import draw_test_pistons, measured_piston_bias_waves
from odnn.network import DiffractiveNetwork, NetworkConfig, subpixel_weights
from odnn.perturbation import Perturbation, predicted_piston_bias_waves
from odnn.regions import RegionLayout
from odnn.sensor import PistonSensor
from odnn.sensor_io import load_network
from odnn.telescope import Telescope, TelescopeConfig

SMALL_TEL = TelescopeConfig(grid_n=64)
# 3 cm gaps keep the steep light of a 64-neuron grid inside a modest window.
SMALL_REGIONS = RegionLayout(size_px=4, radius_px=13)


def _small(pixels: str, m: int, pad: float = 3.0, seed: int = 0) -> DiffractiveNetwork:
    cfg = NetworkConfig(layer_spacing_m=0.03, pad_factor=pad, regions=SMALL_REGIONS, pixels=pixels, subpixels=m)
    return DiffractiveNetwork(SMALL_TEL, cfg, torch.Generator().manual_seed(seed))


def _flat(net: DiffractiveNetwork) -> DiffractiveNetwork:
    with torch.no_grad():
        net.phase.zero_()
    return net


def test_flat_layers_give_the_same_output_in_every_pixel_model() -> None:
    """Without structure there are no pixels: every model sees the same free-space propagation.

    The output intensity binned to neurons agrees to 0.2 % (block) and 0.8 % (square) in relative L2
    with the point model's; the rest is the point model's own artefact: its focal field is periodic
    over the 6 mm layer, so the PSF's far wings fold back onto the plate instead of meeting the holder
    (0.24 % of the light, which the square model loses and the point model keeps).
    """
    ref = None
    for pixels, m, pad, tol in (("point", 1, 2.0, 0.0), ("square", 1, 1.5, 0.01), ("square", 2, 1.75, 0.01),
                                ("block", 2, 1.75, 0.003), ("block", 3, 2.25, 0.003)):
        net = _flat(DiffractiveNetwork(TelescopeConfig(), NetworkConfig(pixels=pixels, subpixels=m, pad_factor=pad)))
        intensity = PistonSensor(net).subaperture_outputs()[0].abs() ** 2  # (2, mN, mN)
        if pixels != "point":
            w = subpixel_weights(400, m, pixels).float()
            intensity = torch.einsum("iy,aij,jx->ayx", w, intensity, w)  # binned to neurons
        if ref is None:
            ref = intensity
        assert ((intensity - ref).norm() / ref.norm()).item() <= tol + 1e-12, (pixels, m)
        assert intensity.sum().item() == pytest.approx(1.0, abs=0.01)


def test_random_pixelated_plate_keeps_the_sinc_squared_share_in_the_central_zone() -> None:
    """A plate of random 8-level squares keeps (integral of sinc^2 over |u| < 1/2)^2 = 0.599 of its
    power at the angles a neuron grid carries; the point model keeps all of it."""
    from scipy.integrate import quad

    central = quad(lambda u: float(np.sinc(u)) ** 2, -0.5, 0.5)[0] ** 2
    assert central == pytest.approx(0.5986, abs=1e-4)
    n = 200
    tel = TelescopeConfig(grid_n=n)

    def central_share(pixels: str, m: int) -> float:
        cfg = NetworkConfig(pad_factor=2.0, layer_spacing_m=0.01, pixels=pixels, subpixels=m,
                            regions=RegionLayout.for_grid(n))
        net = DiffractiveNetwork(tel, cfg, torch.Generator().manual_seed(3))
        t = net.layer_transmissions()[0].to(torch.complex128)
        if pixels == "square":  # FFT order on the product grid over a window of n_l neurons
            n_l = net.window_neurons
            k = torch.fft.fftfreq(t.shape[-1], dtype=torch.float64) * t.shape[-1]
            spectrum = torch.fft.fft2(t)
            total = n * n * (2 * m) ** 2  # |t| = 1 on every neuron, in product-grid samples
        else:
            n_l = n
            k = torch.fft.fftfreq(t.shape[-1], dtype=torch.float64) * t.shape[-1]
            spectrum = torch.fft.fft2(torch.fft.ifftshift(t))
            total = (t.abs() ** 2).sum().item()
        zone = (k >= -n_l / 2) & (k < n_l / 2)  # |u| < 1 / (2 dx), one side of the Nyquist row
        inside = zone[:, None] & zone[None, :]
        return ((spectrum.abs() ** 2)[inside].sum() / t.shape[-1] ** 2 / total).item()

    assert central_share("point", 1) == pytest.approx(1.0, abs=1e-9)
    assert central_share("square", 2) == pytest.approx(central, abs=0.01)  # 40 000 neurons: ~0.3 % spread
    assert central_share("square", 1) == pytest.approx(central, abs=0.01)
    block = central_share("block", 8)
    assert block == pytest.approx(central, abs=0.03)  # the blocks' Dirichlet kernel tends to sinc as m grows


def test_square_model_fast_path_matches_brute_force_with_aberration_and_bench_errors() -> None:
    net = _small("square", 2, seed=4)
    net.set_perturbation(Perturbation(layer_shifts_neurons=((0.3, -0.7), (1.25, 0.0), (0.0, 0.5)),
                                      gap_errors_m=(1e-3, -5e-4, 2e-4), image_shift_neurons=(0.2, -0.4),
                                      level_scale=(1.02, 0.99, 1.0), phase_noise_rad=0.05, phase_noise_seed=9))
    sensor = PistonSensor(net, dtype=torch.complex128)
    aberr = sensor.telescope.random_aberrations(1, 0.05, torch.Generator().manual_seed(1))
    waves = torch.tensor([-0.41, -0.05, 0.12, 0.37], dtype=torch.float64)
    fast = sensor.calibrate(aberr).energies(2 * math.pi * waves)
    slow = sensor.region_energies(waves * sensor.wavelength_m, aberr.expand(4, -1, -1))
    assert ((fast - slow).norm() / slow.norm()).item() < 1e-5


def test_square_model_pass_without_rolls_is_the_rolled_pass_with_its_gradient() -> None:
    """The pass keeps every field centred and crops and pads the spectra in autograd functions of their own: the
    same output and the same gradient of the phases as the plain formulation (fields in complex128), on a bench
    with shifted layers."""
    net = _small("square", 2, seed=6)
    net.set_perturbation(Perturbation(layer_shifts_neurons=((0.3, -0.7), (1.25, 0.0), (0.0, 0.5))))
    sensor = PistonSensor(net, dtype=torch.complex128)
    field = sensor.subaperture_fields(sensor.telescope.random_aberrations(1, 0.05, torch.Generator().manual_seed(2)))
    weights = torch.rand(net.output_sampling.n, net.output_sampling.n, generator=torch.Generator().manual_seed(3),
                         dtype=torch.float64)
    results = []
    for run in (net, net.square_pass_reference):
        net.zero_grad(set_to_none=True)
        out = run(field)
        (weights * out.abs() ** 2).sum().backward()
        results.append((out.detach(), net.phase.grad.clone()))
    (fast, fast_grad), (plain, plain_grad) = results
    # the plates are built in complex64 (float32 phases), rolled or not: their rounding differs at 1e-7
    assert ((fast - plain).norm() / plain.norm()).item() < 1e-6
    assert ((fast_grad - plain_grad).norm() / plain_grad.norm()).item() < 1e-5
    # one bench state per aberration draw, as training passes them: each draw's output is the reference's
    draws = [Perturbation(layer_shifts_neurons=((0.0, 0.4), (0.0, 0.0), (-0.6, 0.0)), gap_errors_m=(1e-3, 0.0, 0.0)),
             Perturbation(level_scale=(1.02, 0.99, 1.0))]
    fields = sensor.subaperture_fields(sensor.telescope.random_aberrations(2, 0.05, torch.Generator().manual_seed(4)),
                                       draws)
    net.zero_grad(set_to_none=True)
    out = net(fields, draws)
    (weights * out.abs() ** 2).sum().backward()
    batched_grad = net.phase.grad.clone()
    net.zero_grad(set_to_none=True)
    plain = torch.cat([net.square_pass_reference(fields[i:i + 1], d) for i, d in enumerate(draws)])
    (weights * plain.abs() ** 2).sum().backward()
    assert ((out.detach() - plain.detach()).norm() / plain.norm()).item() < 1e-6
    assert ((batched_grad - net.phase.grad).norm() / net.phase.grad.norm()).item() < 1e-5
    # the functions' gradients are the adjoints of their forward maps
    from odnn.network import _BandToGrid, _GridToBand

    u = torch.randn(2, 16, 16, dtype=torch.complex128, requires_grad=True)
    s = torch.randn(2, 8, 8, dtype=torch.complex128, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: _GridToBand.apply(x, 8), (u,))
    assert torch.autograd.gradcheck(lambda x: _BandToGrid.apply(x, 16), (s,))
    with pytest.raises(ValueError, match="square model's"):
        _small("block", 2).square_pass_reference(field)


def test_square_model_shift_is_exact_translation_and_block_model_rounds_to_its_grid() -> None:
    net = _small("square", 2, seed=5)
    m = net.subpixels
    t0 = net.layer_transmissions()
    # Half a neuron is m samples of the product grid (pitch dx / 2m): an exact circular translation.
    shifted = net.layer_transmissions(Perturbation(layer_shifts_neurons=((0.5, 0.0), (0.0, -1.0), (0.0, 0.0))))
    torch.testing.assert_close(shifted[0], torch.roll(t0[0], m, dims=-2), atol=2e-5, rtol=0)
    torch.testing.assert_close(shifted[1], torch.roll(t0[1], -2 * m, dims=-1), atol=2e-5, rtol=0)
    # Any other shift is exact too: shifting by s then by -s is the identity.
    there = net.layer_transmissions(Perturbation(layer_shifts_neurons=((0.0, 0.37),) * 3))
    spectrum = torch.fft.fft2(there[2])
    k = torch.fft.fftfreq(spectrum.shape[-1], dtype=torch.float64) * spectrum.shape[-1]
    back = torch.fft.ifft2(spectrum * torch.exp(2j * math.pi * 0.37 * k / net.window_neurons)[None, :])
    torch.testing.assert_close(back, t0[2].to(back.dtype), atol=2e-5, rtol=0)
    block = _small("block", 3, pad=4.0, seed=5)
    moved = block.layer_transmissions(Perturbation(layer_shifts_neurons=((0.0, 1 / 3), (0.0, 0.0), (0.0, 0.0))))
    torch.testing.assert_close(moved[0][:, 1:], block.layer_transmissions()[0][:, :-1])
    with pytest.raises(ValueError, match=r"not a multiple of 0\.333"):
        block.set_perturbation(Perturbation(layer_shifts_neurons=((0.0, 0.5), (0.0, 0.0), (0.0, 0.0))))


def test_region_weights_cover_each_neuron_once() -> None:
    for pixels in ("square", "block"):
        for m in (1, 2, 3, 4):
            w = subpixel_weights(10, m, pixels)  # (the first neuron's outer half sample lies off the grid)
            torch.testing.assert_close(w.sum(0)[1:], torch.full((9,), float(m), dtype=torch.float64))
            torch.testing.assert_close(w.sum(1)[m:-m], torch.ones(8 * m, dtype=torch.float64))
    assert subpixel_weights(4, 2, "square")[5].tolist() == [0.0, 0.0, 0.5, 0.5]  # a boundary sample splits


def test_image_motion_is_an_exact_shift_of_the_focal_field_and_the_lens_adds_its_quadratic_phase() -> None:
    tel = Telescope(TelescopeConfig(), dtype=torch.complex128)
    still = tel.subaperture_fields()
    moved = tel.subaperture_fields(image_shift_m=(0.0, 3 * 15e-6))
    torch.testing.assert_close(moved, torch.roll(still, 3, dims=-1), atol=1e-12, rtol=0)
    at_lens = Telescope(TelescopeConfig(pupil_distance_m=0.0), dtype=torch.complex128)
    c = at_lens.focal_coordinates_m()
    i = int(torch.argmin((c - 1e-3).abs()))
    expected = math.pi * c[i].item() ** 2 / (600e-9 * 2.0)  # k rho^2 / 2f: 2.64 rad at 1.005 mm
    assert torch.angle(at_lens.lens_phase()[200, i]).item() == pytest.approx(math.remainder(expected, 2 * math.pi))
    assert Telescope(TelescopeConfig(pupil_distance_m=2.0)).lens_phase().angle().abs().max() < 1e-6
    torch.testing.assert_close(at_lens.subaperture_fields(), still * at_lens.lens_phase())


def test_piston_bias_of_image_motion_along_the_baseline_is_a_quarter_wave_per_neuron() -> None:
    sensor = PistonSensor(load_network("paper-model"))
    tel = sensor.network.telescope
    predicted = predicted_piston_bias_waves(Perturbation(image_shift_neurons=(0.0, 1.0)), (tel.baseline_m, 0.0),
                                            tel.focal_pitch_m, tel.wavelength_m, tel.focal_length_m)
    assert predicted == pytest.approx(0.25)
    waves = draw_test_pistons(500, 10, torch.Generator().manual_seed(0))
    moved = sensor.network.clone()
    moved.set_perturbation(Perturbation(image_shift_neurons=(0.0, 1.0)))
    measured = measured_piston_bias_waves(sensor, PistonSensor(moved), waves)
    assert measured == pytest.approx(0.25, rel=0.1)
    across = sensor.network.clone()
    across.set_perturbation(Perturbation(image_shift_neurons=(1.0, 0.0)))
    assert abs(measured_piston_bias_waves(sensor, PistonSensor(across), waves)) < 0.05


@pytest.mark.slow
def test_square_model_converges_in_m_where_the_block_model_creeps() -> None:
    """The shipped paper-model layers read with physical pixels: m = 2 and 3 agree (the converged m),
    while the block model approaches the same limit from above, slowly."""
    network = load_network("paper-model")
    waves = draw_test_pistons(2000, 10, torch.Generator().manual_seed(1))
    labels = label_of(waves, 10)

    def read(pixels: str, m: int, pad: float) -> tuple[float, float]:
        net = network.clone(NetworkConfig(pixels=pixels, subpixels=m, pad_factor=pad))
        energies = PistonSensor(net).calibrate().energies(2 * math.pi * waves)
        return (energies.argmax(-1) == labels).double().mean().item(), energies.sum(-1).mean().item()

    acc2, light2 = read("square", 2, 1.75)
    acc3, light3 = read("square", 3, 2.25)
    assert abs(acc3 - acc2) < 0.005 and abs(light3 / light2 - 1) < 0.05
    block = [read("block", m, pad) for m, pad in ((2, 1.75), (3, 2.25), (4, 2.5))]
    assert block[0][0] > block[1][0] > block[2][0] > acc3  # from above, towards the square model
    assert block[0][1] > block[1][1] > block[2][1] > light3


def test_shared_aberration_realisations_are_exact_for_each_of_their_pistons() -> None:
    """``pistons_per_aberration`` k: one realisation per k pistons, calibrated once, equals brute force."""
    from odnn.evaluation import region_energies_for

    sensor = PistonSensor(_small("square", 1, seed=6), dtype=torch.complex128)
    waves = draw_test_pistons(12, 10, torch.Generator().manual_seed(3))
    fast = region_energies_for(sensor, waves, 0.05, torch.Generator().manual_seed(8), batch=4, per_aberration=4)
    gen = torch.Generator().manual_seed(8)  # the same draws, replayed
    owner = torch.randperm(12, generator=gen) // 4
    aberr = sensor.telescope.random_aberrations(3, 0.05, gen)
    slow = sensor.region_energies(waves * sensor.wavelength_m, aberr[owner]).double()
    assert ((fast - slow).norm() / slow.norm()).item() < 1e-6


def test_square_model_refuses_what_would_wrap_round_its_window_and_takes_odd_sizes() -> None:
    odd = DiffractiveNetwork(TelescopeConfig(grid_n=33), NetworkConfig(layer_spacing_m=0.01, pad_factor=3.0,
                                                                       regions=RegionLayout(size_px=2, radius_px=8),
                                                                       pixels="square", subpixels=1))
    assert odd.window_neurons % 2 == 0  # 99 rounded up: the spectra split into equal halves
    sensor = PistonSensor(odd)
    assert sensor.calibrate().a.shape == (1, 10)
    net = _small("square", 1, pad=2.5)  # 64 neurons in a 160-neuron window: 48 neurons of room each side
    net.set_perturbation(Perturbation(layer_shifts_neurons=((0.0, 40.0), (0.0, 0.0), (0.0, 0.0))))
    with pytest.raises(ValueError, match="would wrap round the 160-neuron window"):
        net.set_perturbation(Perturbation(layer_shifts_neurons=((0.0, 48.5), (0.0, 0.0), (0.0, 0.0))))
    tight = _small("square", 1, pad=1.75)  # 3 cm at 0.02 rad: 40 neurons of spread, 48 of margin
    with pytest.raises(ValueError, match="increase pad_factor"):  # plates slipped 10 neurons against each other
        tight.set_perturbation(Perturbation(layer_shifts_neurons=((0.0, 5.0), (0.0, -5.0), (0.0, 0.0))))
    with pytest.raises(ValueError, match="increase pad_factor"):  # a longer wavelength diffracts further
        _small("square", 1, pad=1.65).set_perturbation(Perturbation(wavelength_m=690e-9))


def test_evaluate_with_the_design_response_given_is_evaluate_without_it() -> None:
    from odnn.evaluation import EvalConfig, evaluate

    sensor = PistonSensor(_small("square", 2, seed=3))
    design = sensor.calibrate()
    for bench in ({}, {"shift_neurons": 1.0, "shift_layer": 1, "shift_axis": "y"},
                  {"aberration_waves": 0.05, "pistons_per_aberration": 8}):
        config = EvalConfig(samples=80, seed=2, photon_counts=(1e4,), **bench)
        plain, reused = evaluate(sensor, config).metrics, evaluate(sensor, config, design).metrics
        assert reused == plain, bench
        assert ("lock_bias_rms_waves" in plain) == ("pistons_per_aberration" in bench), bench
    assert plain["lock_bias_realisations"] == 10  # 80 pistons, 8 per realisation
    low, high = plain["lock_bias_rms_ci_waves"]
    assert 0 < low < plain["lock_bias_rms_waves"] < high
    assert 0 < plain["edge_shift_common_rms_waves"] <= plain["edge_shift_rms_waves"]  # mean^2 <= mean square
    assert 0 < plain["accuracy_in_place_per_bench"] <= 1
    assert 0 < plain["accuracy_in_place_per_bench_rezeroed"] <= 1 and plain["edge_common_in_place_rms_waves"] > 0
