"""The diffractive network: linearity theorem, quantisation, gradients, misalignment."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
import torch

from odnn.network import DiffractiveNetwork, NetworkConfig, quantize_phase, straight_through_quantize
from odnn.perturbation import Perturbation
from odnn.propagation import angular_spectrum
from odnn.regions import RegionLayout
from odnn.sensor import PistonSensor
from odnn.telescope import TelescopeConfig

SMALL_TEL = TelescopeConfig(grid_n=100)
SMALL_NET = NetworkConfig(pad_factor=4.0, regions=RegionLayout(size_px=6, radius_px=20), pixels="point", subpixels=1)


@pytest.fixture(scope="module")
def paper_sensor64() -> PistonSensor:
    net = DiffractiveNetwork(generator=torch.Generator().manual_seed(3))
    return PistonSensor(net, dtype=torch.complex128)


def test_linearity_theorem_matches_brute_force_on_paper_network(paper_sensor64: PistonSensor) -> None:
    """Two passes per aberration realisation give every piston's region energies exactly."""
    gen = torch.Generator().manual_seed(0)
    aberr = paper_sensor64.telescope.random_aberrations(1, 0.05, gen)
    pistons_waves = torch.tensor([-0.47, 0.05, 0.33], dtype=torch.float64)  # three brute-force passes
    fast = paper_sensor64.calibrate(aberr).energies(2 * math.pi * pistons_waves)
    slow = paper_sensor64.region_energies(pistons_waves * paper_sensor64.wavelength_m, aberr.expand(3, -1, -1))
    rel = ((fast - slow).norm() / slow.norm()).item()
    assert rel < 1e-5


def test_linearity_theorem_in_complex64_training_precision() -> None:
    net = DiffractiveNetwork(SMALL_TEL, SMALL_NET, torch.Generator().manual_seed(1))
    sensor = PistonSensor(net)
    p = torch.linspace(-0.5, 0.5, 9, dtype=torch.float64)
    fast = sensor.calibrate().energies(2 * math.pi * p)
    slow = sensor.region_energies(p * sensor.wavelength_m).double()
    assert ((fast - slow).norm() / slow.norm()).item() < 1e-5


def test_forward_equals_explicit_layer_by_layer_propagation() -> None:
    net = DiffractiveNetwork(SMALL_TEL, SMALL_NET, torch.Generator().manual_seed(2))
    gen = torch.Generator().manual_seed(0)
    field = torch.randn(100, 100, dtype=torch.complex128, generator=gen)
    expected = field
    phases = quantize_phase(net.phase.detach().double(), 8)
    for i in range(3):
        expected = angular_spectrum(expected * torch.exp(1j * phases[i]), 15e-6, 600e-9, 0.11, pad_factor=4.0)
    got = net(field)
    # Layer phases are float32 (levels 2 pi q / 8 to ~1e-7 rad); everything else is float64.
    assert ((got - expected).norm() / expected.norm()).item() < 1e-6


def test_quantisation_gives_exactly_the_stated_levels() -> None:
    phase = torch.linspace(-20, 20, 10001)
    for levels in (2, 4, 8, 16):
        q = quantize_phase(phase, levels)
        values = torch.unique(torch.round(q / (2 * math.pi / levels)).long())
        assert values.tolist() == list(range(levels))
        assert (q >= 0).all() and (q < 2 * math.pi).all()
    net = DiffractiveNetwork(SMALL_TEL, SMALL_NET, torch.Generator().manual_seed(0))
    seen = torch.unique(torch.round(net.layer_phases().detach() / (math.pi / 4)).long())
    assert seen.tolist() == list(range(8))
    assert net.level_maps().dtype == torch.uint8 and net.level_maps().max() == 7


def test_straight_through_passes_gradient_and_quantises_forward() -> None:
    phase = torch.tensor([0.1, 1.0, 3.0, 6.2], requires_grad=True)
    q = straight_through_quantize(phase, 8)
    torch.testing.assert_close(q.detach(), quantize_phase(phase.detach(), 8))
    q.sum().backward()
    torch.testing.assert_close(phase.grad, torch.ones(4))


@pytest.mark.parametrize("amplitude", [False, True])
def test_gradients_reach_every_layer(amplitude: bool) -> None:
    cfg = NetworkConfig(pad_factor=4.0, regions=RegionLayout(size_px=6, radius_px=20), amplitude=amplitude,
                        pixels="point", subpixels=1)
    net = DiffractiveNetwork(SMALL_TEL, cfg, torch.Generator().manual_seed(0))
    sensor = PistonSensor(net)
    energies = sensor.response_from_outputs(sensor.subaperture_outputs()).energies(torch.tensor([0.3, -1.2]))
    (energies[:, 3].sum() - energies[:, 7].sum()).backward()
    params = [net.phase] + ([net.amplitude_logit] if amplitude else [])
    for p in params:
        assert p.grad is not None and torch.isfinite(p.grad).all()
        for layer in range(3):
            assert p.grad[layer].abs().sum() > 0, f"no gradient reaches layer {layer}"


def test_regions_are_disjoint_and_of_stated_size() -> None:
    layout = RegionLayout()
    masks = layout.masks(400)
    assert masks.shape == (10, 400, 400)
    assert (masks.sum(0) <= 1).all()
    assert (masks.sum(dim=(1, 2)) == 24 * 24).all()
    assert RegionLayout.for_grid(400) == layout
    assert RegionLayout.for_grid(100) == RegionLayout(size_px=6, radius_px=20)
    assert RegionLayout.for_grid(64, size_px=5) == RegionLayout(size_px=5, radius_px=13)
    with pytest.raises(ValueError, match="regions overlap"):
        RegionLayout(size_px=40, radius_px=50)
    with pytest.raises(ValueError, match="decrease radius_px"):
        RegionLayout(radius_px=190).masks(400)


def test_lateral_shift_moves_the_plate_and_gap_errors_change_the_transfer_functions() -> None:
    net = DiffractiveNetwork(SMALL_TEL, SMALL_NET, torch.Generator().manual_seed(4))
    before = net.layer_transmissions().detach().clone()
    other = net.clone()
    other.set_perturbation(Perturbation(layer_shifts_neurons=((0, 0), (0, 1), (0, 0)),
                                        gap_errors_m=(1.25e-3, 1.25e-3, 0.0)))
    after = other.layer_transmissions().detach()
    torch.testing.assert_close(after[1][:, 1:], before[1][:, :-1])
    assert (after[1][:, 0] == 0).all()  # the plate moved in its opaque holder: what it left is dark
    torch.testing.assert_close(after[0], before[0])
    longer = DiffractiveNetwork(SMALL_TEL, replace(SMALL_NET, layer_spacing_m=0.11125, output_distance_m=0.11))
    torch.testing.assert_close(other.transfer_functions(), longer.transfer_functions())
    assert net.perturbation.is_nominal  # the original is untouched
    field = torch.ones(100, 100, dtype=torch.complex64)
    assert not torch.allclose(net(field), other(field))


def test_network_rejects_bad_input() -> None:
    net = DiffractiveNetwork(SMALL_TEL, SMALL_NET)
    with pytest.raises(ValueError, match=r"field must end in \(100, 100\)"):
        net(torch.zeros(1, 64, 64, dtype=torch.complex64))
    with pytest.raises(TypeError, match="complex"):
        net(torch.zeros(100, 100))
    with pytest.raises(ValueError, match="gap_errors_m has 1 entries but the network has 3 layers"):
        net.set_perturbation(Perturbation(gap_errors_m=(0.0,)))
    with pytest.raises(ValueError, match="is not a multiple of 1 neuron"):
        net.set_perturbation(Perturbation(layer_shifts_neurons=((0, 0.5), (0, 0), (0, 0))))
    with pytest.raises(ValueError, match="leaves the 100-neuron grid"):
        net.set_perturbation(Perturbation(layer_shifts_neurons=((0, 0), (0, 100), (0, 0))))
    with pytest.raises(ValueError, match="increase pad_factor"):
        DiffractiveNetwork(SMALL_TEL, NetworkConfig(pad_factor=2.0, regions=RegionLayout(size_px=6, radius_px=20),
                                                    pixels="point", subpixels=1))
    for kwargs, match in [({"n_layers": 0}, r"n_layers must be an integer in \[1, 16\], got 0"),
                          ({"layer_spacing_m": -0.1}, "layer_spacing_m"),
                          ({"phase_levels": 1}, r"phase_levels must be an integer in \[2, 256\], got 1"),
                          ({"pad_factor": 0.5}, "pad_factor"), ({"pixels": "round"}, "pixels must be one of"),
                          ({"subpixels": 0}, r"subpixels must be an integer in \[1, 16\], got 0"),
                          ({"pixels": "point", "subpixels": 2}, "the point model samples each neuron once")]:
        with pytest.raises(ValueError, match=match):
            NetworkConfig(**kwargs)


@pytest.mark.parametrize("dtype", [torch.complex64, torch.complex128])
def test_gradient_free_cpu_pass_in_chunks_is_bit_identical_to_one_batch(dtype: torch.dtype,
                                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    import odnn.network as network

    net = DiffractiveNetwork(SMALL_TEL, SMALL_NET, torch.Generator().manual_seed(5))
    gen = torch.Generator().manual_seed(6)
    field = torch.randn(3, 4, 100, 100, dtype=dtype, generator=gen)
    padded_bytes = 400 * 400 * field.element_size()
    monkeypatch.setattr(network, "CPU_CHUNK_BYTES", 5 * padded_bytes)  # chunks of 5 samples, the last of 2
    assert net._cpu_chunk(field.device, 400, field.element_size()) == 5
    with torch.no_grad():
        chunked = net(field)
    whole = net(field).detach()  # autograd on: one batch
    assert chunked.shape == field.shape
    assert torch.equal(chunked, whole)
