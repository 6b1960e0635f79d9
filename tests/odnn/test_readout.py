"""Continuous readout: exact without noise, efficient under photon noise, metrics arithmetic."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from odnn.data import bin_center_waves, label_of, make_dataset, wrap_waves
from odnn.evaluation import BIN_FLOOR_RMSE_WAVES, classification_metrics
from odnn.readout import (
    cramer_rao_rms_waves,
    fisher_information,
    fit_phase,
    fit_region_gains,
    gain_accuracy,
    poisson_weights,
)
from odnn.regions import RegionLayout
from odnn.sensor import SensorResponse


def symmetric_response(modulation: float = 1.0, efficiency: float = 0.8) -> SensorResponse:
    """The ideal 10-step phase-shifting sensor of docs/PHYSICS.md."""
    theta = 2 * math.pi * (-0.45 + 0.1 * torch.arange(10, dtype=torch.float64))
    a = torch.full((1, 10), efficiency / 10, dtype=torch.float64)
    return SensorResponse(a, a * modulation * torch.cos(theta), a * modulation * torch.sin(theta))


def test_symmetric_design_classifies_every_piston_and_has_the_stated_contrast() -> None:
    r = symmetric_response()
    waves = torch.linspace(-0.4999, 0.4999, 2001, dtype=torch.float64)
    e = r.energies(2 * math.pi * waves)
    assert (e.argmax(-1) == label_of(waves)).all()
    centre = r.energies(torch.tensor([2 * math.pi * 0.05], dtype=torch.float64))[0] / 0.8
    assert centre.max().item() == pytest.approx(0.2)
    assert sorted(centre.tolist())[-2] == pytest.approx(0.1 * (1 + math.cos(math.radians(36))))


def test_fit_is_exact_without_noise() -> None:
    gen = torch.Generator().manual_seed(0)
    r = SensorResponse(torch.rand(1, 10, generator=gen, dtype=torch.float64) + 0.5,
                       torch.randn(1, 10, generator=gen, dtype=torch.float64) * 0.3,
                       torch.randn(1, 10, generator=gen, dtype=torch.float64) * 0.3)
    phi = torch.linspace(-3.1, 3.1, 50, dtype=torch.float64)
    energies = r.energies(phi) * 1234.5  # any flux scale
    torch.testing.assert_close(fit_phase(energies, r), phi, atol=1e-10, rtol=0)


def test_fit_reaches_the_cramer_rao_bound_under_photon_noise() -> None:
    r = symmetric_response(modulation=0.8)
    photons = 1e5
    gen = torch.Generator().manual_seed(1)
    phi = (torch.rand(20000, generator=gen, dtype=torch.float64) - 0.5) * 2 * math.pi
    counts = torch.poisson(r.energies(phi) * photons, generator=gen)
    est = fit_phase(counts, r, poisson_weights(counts))
    rms_waves = (wrap_waves((est - phi) / (2 * math.pi))).pow(2).mean().sqrt().item()
    bound = cramer_rao_rms_waves(r, photons)
    # Efficient to within 10 %; the lower slack is the Monte Carlo error of 20000 draws (~0.5 %).
    assert 0.98 * bound <= rms_waves < 1.1 * bound
    # Small-modulation limit of the bound: sqrt(2) / (m sqrt(N_detected)) rad (docs/PHYSICS.md: ~1 / (m sqrt N)).
    low = symmetric_response(modulation=0.05)
    expected = math.sqrt(2) / (0.05 * math.sqrt(0.8 * photons)) / (2 * math.pi)
    assert cramer_rao_rms_waves(low, photons) == pytest.approx(expected, rel=0.01)


def test_fisher_information_scales_with_photons() -> None:
    r = symmetric_response()
    phi = torch.tensor([0.3], dtype=torch.float64)
    assert fisher_information(r, phi, 2e4).item() == pytest.approx(2 * fisher_information(r, phi, 1e4).item())


def test_bin_centre_metrics_and_the_rmse_floor() -> None:
    waves = torch.linspace(-0.5, 0.5, 100001, dtype=torch.float64)[:-1]
    k = label_of(waves)
    perfect = torch.nn.functional.one_hot(k, 10).double()
    m = classification_metrics(waves, perfect)
    assert m["accuracy"] == 1.0
    assert m["rmse_waves"] == pytest.approx(BIN_FLOOR_RMSE_WAVES, rel=1e-3)
    assert m["mae_waves"] == pytest.approx(0.025, rel=1e-3)
    # A P9 piston read as P0: 0.9 wave plain, 0.1 wave wrapped.
    one = classification_metrics(torch.tensor([0.45], dtype=torch.float64),
                                 torch.nn.functional.one_hot(torch.tensor([0]), 10).double())
    assert one["mae_waves"] == pytest.approx(0.9)
    assert one["mae_wrapped_waves"] == pytest.approx(0.1)
    assert one["confusion_matrix"][9][0] == 1


def test_labels_bins_and_dataset() -> None:
    assert label_of(torch.tensor([-0.5, -0.41, -0.05, 0.0, 0.45, 0.5, 0.95])).tolist() == [0, 0, 4, 5, 9, 0, 4]
    assert bin_center_waves(torch.tensor([9, 0])).tolist() == pytest.approx([0.45, -0.45])
    d = make_dataset()
    assert d.train_waves.numel() == 8000 and d.test_waves.numel() == 2000
    assert (torch.bincount(d.train_labels) == 800).all() and (torch.bincount(d.test_labels) == 200).all()
    assert (label_of(d.train_waves) == d.train_labels).all()
    again = make_dataset()
    assert torch.equal(d.train_waves, again.train_waves)


def test_region_gains_undo_known_channel_gains() -> None:
    # The ideal sensor read through channels of unequal gain h: its edges move, and the fitted gains
    # put them back (g proportional to 1 / h, up to the grid's resolution).
    ideal = symmetric_response()
    h = torch.tensor([1.04, 0.97, 1.0, 1.03, 0.95, 1.02, 0.99, 1.05, 0.98, 0.97], dtype=torch.float64)
    skewed = SensorResponse(ideal.a * h, ideal.b * h, ideal.c * h)
    assert gain_accuracy(ideal) == 1.0
    assert gain_accuracy(skewed) < 0.95
    gains = torch.tensor(fit_region_gains(skewed), dtype=torch.float64)
    assert gain_accuracy(skewed, gains.numpy()) >= 0.998
    assert math.prod(gains.tolist()) == pytest.approx(1.0)
    expected = (1 / h) / (1 / h).log().mean().exp()
    torch.testing.assert_close(gains, expected, atol=5e-3, rtol=0)


def test_gain_accuracy_is_the_argmax_accuracy_of_the_energies() -> None:
    gen = torch.Generator().manual_seed(3)
    r = symmetric_response()
    r = SensorResponse(r.a * (1 + 0.1 * torch.rand(1, 10, generator=gen, dtype=torch.float64)), r.b, r.c)
    gains = torch.tensor(fit_region_gains(r), dtype=torch.float64)
    waves = (torch.arange(2000, dtype=torch.float64) + 0.5) / 2000 - 0.5
    brute = ((r.energies(2 * math.pi * waves) * gains).argmax(-1) == label_of(waves)).double().mean().item()
    assert gain_accuracy(r, gains.numpy()) == pytest.approx(brute, abs=1e-12)
    # never worse than equal gains; a quarter-wave zero point (E'(phi) = E(phi - pi / 2): the device reads
    # the piston minus a quarter wave) fails every piston until the labels carry the bias
    assert gain_accuracy(r, gains.numpy()) >= gain_accuracy(r)
    turned = SensorResponse(r.a, -r.c, r.b)
    assert gain_accuracy(turned, gains.numpy()) < 0.1
    assert gain_accuracy(turned, gains.numpy(), bias_waves=-0.25) == pytest.approx(
        gain_accuracy(r, gains.numpy()), abs=1e-12)


def test_region_layout_checks_its_gains() -> None:
    assert RegionLayout(gains=[1.0] * 10).gains == (1.0,) * 10
    with pytest.raises(ValueError, match="one value per region"):
        RegionLayout(gains=(1.0, 2.0))
    with pytest.raises(ValueError, match=r"gains\[9\] must be > 0"):
        RegionLayout(gains=(1.0,) * 9 + (0.0,))
    with pytest.raises(TypeError, match="gains must be a sequence of numbers"):
        RegionLayout(gains=1.0)


def test_lock_bias_is_the_phase_offset_of_each_bench_whatever_its_throughput() -> None:
    """A bench whose response is the calibration's advanced by ``delta`` (``E'(phi) = s E(phi + delta)``)
    reads ``delta`` at zero piston: its zero-point error is ``delta / 2 pi`` waves for any throughput ``s``."""
    from odnn.readout import lock_bias_waves

    gen = torch.Generator().manual_seed(4)
    base = symmetric_response(0.8)
    jitter = 1 + 0.3 * torch.rand(3, 1, 10, generator=gen, dtype=torch.float64)  # an asymmetric sensor
    cal = SensorResponse(base.a * jitter[0], base.b * jitter[1], base.c * jitter[2])
    delta = torch.tensor([0.0, 0.3, -1.1, 2.9], dtype=torch.float64)
    s = torch.tensor([1.0, 0.7, 1.2, 0.95], dtype=torch.float64)[:, None]
    cos, sin = torch.cos(delta)[:, None], torch.sin(delta)[:, None]
    benches = SensorResponse(s * cal.a.expand(4, 10), s * (cal.b * cos + cal.c * sin), s * (cal.c * cos - cal.b * sin))
    assert torch.allclose(lock_bias_waves(benches, cal), delta / (2 * math.pi), atol=1e-12)


def test_bootstrap_interval_of_an_rms_holds_it_and_repeats() -> None:
    from odnn.evaluation import bootstrap_rms_interval

    x = torch.randn(250, generator=torch.Generator().manual_seed(1), dtype=torch.float64) * 0.004
    low, high = bootstrap_rms_interval(x, seed=3)
    rms = x.pow(2).mean().sqrt().item()
    assert low < rms < high and (high - low) < 0.4 * rms  # about +-9 % for 250 normal draws
    assert bootstrap_rms_interval(x, seed=3) == [low, high]


def test_edge_crossings_of_the_ideal_sensor_are_the_design_edges() -> None:
    from odnn.readout import edge_crossings_waves

    edges = bin_center_waves(torch.arange(10)).numpy() + 0.05
    crossings = edge_crossings_waves(symmetric_response(0.8))
    assert crossings.shape == (1, 10)
    assert np.allclose(np.remainder(crossings[0] - edges + 0.5, 1.0) - 0.5, 0.0, atol=1e-12)


def test_edge_crossings_match_the_argmax_on_a_fine_grid_with_gains() -> None:
    """Independent method: where ``argmax(g_k E_k, g_{k+1} E_{k+1})`` changes hands on a grid of 200 000
    pistons, for an asymmetric sensor and uneven gains."""
    from odnn.readout import edge_crossings_waves

    gen = torch.Generator().manual_seed(7)
    base = symmetric_response(0.7)
    jitter = 1 + 0.2 * torch.rand(3, 1, 10, generator=gen, dtype=torch.float64)
    r = SensorResponse(base.a * jitter[0], base.b * jitter[1], base.c * jitter[2])
    gains = np.exp(0.1 * np.sin(np.arange(10.0)))
    crossings = edge_crossings_waves(r, gains)[0]
    waves = (np.arange(200_000) + 0.5) / 200_000 - 0.5
    e = r.energies(torch.as_tensor(2 * math.pi * waves)).numpy() * gains  # (n, K)
    for k in range(10):
        upper = e[:, (k + 1) % 10] > e[:, k]
        hands = np.flatnonzero(~upper & np.roll(upper, -1))  # k brighter here, k + 1 at the next piston
        assert hands.size == 1
        found = waves[hands[0]] + 0.5 / 200_000
        assert abs(np.remainder(found - crossings[k] + 0.5, 1.0) - 0.5) < 1e-5


def test_edge_crossings_follow_a_phase_advance_and_report_regions_that_never_cross() -> None:
    from odnn.evaluation import edge_shift_metrics
    from odnn.readout import edge_crossings_waves

    cal = symmetric_response(0.8)
    delta = np.array([0.01, -0.02, 0.03]) * 2 * math.pi  # advances of 10, -20 and 30 mwaves
    cos, sin = torch.as_tensor(np.cos(delta))[:, None], torch.as_tensor(np.sin(delta))[:, None]
    benches = SensorResponse(0.9 * cal.a.expand(3, 10), 0.9 * (cal.b * cos + cal.c * sin),
                             0.9 * (cal.c * cos - cal.b * sin))
    shift = np.remainder(edge_crossings_waves(benches) - edge_crossings_waves(cal) + 0.5, 1.0) - 0.5
    assert np.allclose(shift, -delta[:, None] / (2 * math.pi), atol=1e-12)
    m = edge_shift_metrics(benches, cal, np.ones(10))
    rms = math.sqrt(np.mean(delta**2)) / (2 * math.pi)
    assert m["edge_shift_rms_waves"] == pytest.approx(rms, abs=1e-12)
    assert m["edge_shift_common_rms_waves"] == pytest.approx(rms, abs=1e-12)
    assert m["edge_misplacement_rms_waves"] == pytest.approx(0.0, abs=1e-12)
    assert m["edge_crossings_missing"] == 0
    bright = SensorResponse(cal.a.clone(), cal.b, cal.c)
    bright.a[0, 3] = 1.0  # region 3 always the brightest: edges 2 and 3 never cross
    crossings = edge_crossings_waves(bright)[0]
    assert np.isnan(crossings[[2, 3]]).all() and np.isfinite(np.delete(crossings, [2, 3])).all()
    assert edge_shift_metrics(bright, cal, np.ones(10))["edge_crossings_missing"] == 2
    with pytest.raises(ValueError, match="gains must be 10 positive"):
        edge_crossings_waves(cal, np.r_[np.ones(9), 0.0])


def test_a_bench_misreads_the_pistons_between_its_edges_and_their_crossings() -> None:
    """On a noise-free bench whose neighbours decide every edge, the argmax misreads exactly the
    fraction ``sum_k |crossing_k - edge_k|`` of the pistons (the grid accuracy, an independent count)."""
    from odnn.readout import edge_crossings_waves

    gen = torch.Generator().manual_seed(11)
    base = symmetric_response(0.7)
    jitter = 1 + 0.08 * torch.rand(3, 4, 10, generator=gen, dtype=torch.float64)
    benches = SensorResponse(base.a * jitter[0], base.b * jitter[1], base.c * jitter[2])
    gains = np.exp(0.05 * np.cos(np.arange(10.0)))
    edges = bin_center_waves(torch.arange(10)).numpy() + 0.05
    off = np.abs(np.remainder(edge_crossings_waves(benches, gains) - edges + 0.5, 1.0) - 0.5).sum(1)
    assert off.min() > 0.02  # the jitter moves the edges
    for i in range(4):
        error = 1 - gain_accuracy(benches.rows(np.array([i])), gains, n=100_000)
        assert error == pytest.approx(off[i], abs=1e-4)  # each of ten edges counted to a grid step, 1e-5


def test_gains_calibrated_on_each_bench_undo_its_channel_gains_and_leave_its_common_shift() -> None:
    """Benches that differ from the design by channel gains (what a gain can undo) read every piston
    again with gains calibrated on each. A bench advanced by ``delta`` misreads the ``10 |delta|`` of the
    pistons that a common edge shift of ``delta`` misreads, whatever its zero (around the ring of ten
    edges the gain ratios multiply to one: gains cannot move every edge the same way), and reads every
    piston once re-zeroed by that shift."""
    from odnn.evaluation import in_place_per_bench_metrics

    gen = torch.Generator().manual_seed(5)
    ideal = symmetric_response(0.9)
    h = 1 + 0.06 * (torch.rand(3, 10, generator=gen, dtype=torch.float64) - 0.5)  # three benches
    benches = SensorResponse(ideal.a * h, ideal.b * h, ideal.c * h)
    waves = (torch.arange(3000, dtype=torch.float64) + 0.5) / 3000 - 0.5
    owner = torch.arange(3000) % 3
    phase = 2 * math.pi * waves[:, None]
    energies = benches.a[owner] + benches.b[owner] * torch.cos(phase) + benches.c[owner] * torch.sin(phase)
    assert (energies.argmax(-1) == label_of(waves)).double().mean().item() < 0.95  # the design's gains misread
    m = in_place_per_bench_metrics(energies, waves, owner, benches, torch.zeros(3, dtype=torch.float64))
    assert m["accuracy_in_place_per_bench"] >= 0.997 and m["accuracy_in_place_per_bench_rezeroed"] >= 0.997
    assert m["edge_common_in_place_rms_waves"] < 2e-4
    low, high = m["accuracy_in_place_per_bench_ci"]
    assert low <= m["accuracy_in_place_per_bench"] <= high
    # one bench, the ideal sensor advanced by delta: E'(phi) = E(phi + delta), every edge at -delta
    delta = 0.2
    advanced = SensorResponse(ideal.a, ideal.b * math.cos(delta) + ideal.c * math.sin(delta),
                              ideal.c * math.cos(delta) - ideal.b * math.sin(delta))
    e = advanced.energies(2 * math.pi * waves)
    one = torch.zeros(3000, dtype=torch.long)
    shift = delta / (2 * math.pi)
    for zero_point in (0.0, shift):  # the true zero, or where the bench reads zero
        m = in_place_per_bench_metrics(e, waves, one, advanced, torch.tensor([zero_point]))
        assert m["accuracy_in_place_per_bench"] == pytest.approx(1 - 10 * shift, abs=2e-3), zero_point
        assert m["accuracy_in_place_per_bench_rezeroed"] >= 0.997
        assert m["edge_common_in_place_rms_waves"] == pytest.approx(shift, abs=2e-4)


def test_edge_shifts_split_into_odd_and_even_orders_and_into_the_two_terms() -> None:
    """The field is analytic in the aberration: halving a small aberration halves the odd part of the
    edge shifts and quarters the even part; the odd and even parts add up to the shift; and at small
    aberration the shifts of the mean energies alone and of the fringe terms alone add up to it (first
    order in the response's change)."""
    from odnn.evaluation import edge_shift_orders, edge_shift_parts
    from odnn.sensor import PistonSensor
    from odnn.sensor_io import load_network

    sensor = PistonSensor(load_network("paper-model"), dtype=torch.complex128)
    aberr = sensor.telescope.random_aberrations(3, 0.01, torch.Generator().manual_seed(3)).double()
    big, small = edge_shift_orders(sensor, aberr), edge_shift_orders(sensor, aberr / 2)
    assert big["edge_shift_odd_rms_waves"] > 5e-5 and big["edge_shift_even_rms_waves"] > 5e-6
    assert small["edge_shift_odd_rms_waves"] / big["edge_shift_odd_rms_waves"] == pytest.approx(0.5, rel=0.05)
    assert small["edge_shift_even_rms_waves"] / big["edge_shift_even_rms_waves"] == pytest.approx(0.25, rel=0.05)
    parts = edge_shift_parts(sensor, aberr / 2)
    whole = parts[""]
    assert np.isfinite(whole).all()
    np.testing.assert_allclose(parts["_odd"] + parts["_even"], whole, rtol=0, atol=1e-15)
    terms = parts["_mean_term"] + parts["_fringe_terms"]
    assert np.sqrt(np.mean((terms - whole) ** 2)) < 0.02 * np.sqrt(np.mean(whole**2))
    assert parts["light"].shape == (3,)


def test_edge_orders_script_prints_and_writes_its_figures(tmp_path, capsys) -> None:
    import importlib.util
    import json
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "scripts" / "edge_orders.py"
    spec = importlib.util.spec_from_file_location("edge_orders", path)
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    out = tmp_path / "orders.json"
    assert script.main(["--sensor", "paper-model", "--benches", "2", "--json", str(out)]) == 0
    figures = json.loads(out.read_text())
    assert figures["edge_shift_rms_waves"] > 0 and figures["light_on_regions_design"] > 0
    assert "odd orders" in capsys.readouterr().out
    for bad in (["--benches", "0"], ["--aberration-waves", "0"], ["--sensor", str(tmp_path / "none.pt")]):
        with pytest.raises(SystemExit) as exc:
            script.main(bad)
        assert exc.value.code == 2
