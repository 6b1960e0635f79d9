"""Training: the linearity-theorem batch equals brute force, it learns, it resumes exactly."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from odnn.network import DiffractiveNetwork, NetworkConfig
from odnn.regions import RegionLayout
from odnn.sensor import PistonSensor, SensorResponse
from odnn.telescope import TelescopeConfig
from odnn.training import TrainConfig, batch_loss, cpu_model, load_checkpoint, machine_description, train

SMALL_TEL = TelescopeConfig(grid_n=100)
SMALL_NET = NetworkConfig(pad_factor=4.0, regions=RegionLayout(size_px=6, radius_px=20), pixels="point", subpixels=1)


@pytest.mark.parametrize("loss", ["ce", "mse"])
def test_linearity_batch_equals_brute_force_per_sample(loss: str) -> None:
    net = DiffractiveNetwork(SMALL_TEL, SMALL_NET, torch.Generator().manual_seed(0))
    sensor = PistonSensor(net, dtype=torch.complex128)
    gen = torch.Generator().manual_seed(1)
    groups = 3
    aberr = sensor.telescope.random_aberrations(groups, 0.05, gen)
    waves = torch.rand(12, generator=gen, dtype=torch.float64) - 0.5
    labels = torch.randint(0, 10, (12,), generator=gen)
    group = torch.arange(12) % groups
    outputs = net(sensor.telescope.subaperture_fields(aberr))
    cfg = TrainConfig(loss=loss, edge_weight=0.0)  # the edge term is tested on its own below
    value, energies = batch_loss(sensor, outputs, 2 * math.pi * waves, labels, group, cfg)
    brute = sensor.region_energies(waves * sensor.wavelength_m, aberr[group])
    assert ((energies - brute).norm() / brute.norm()).item() < 1e-5
    # The loss itself from brute-force per-sample fields.
    out = sensor.output_field(waves * sensor.wavelength_m, aberr[group])
    if loss == "mse":
        intensity = out.abs() ** 2
        intensity = intensity / intensity.sum(dim=(-2, -1), keepdim=True)
        masks = net.region_masks.double()
        target = masks[labels] / masks[labels].sum(dim=(-2, -1), keepdim=True)
        expected = (((intensity - target) ** 2).sum(dim=(-2, -1)) / (target**2).sum(dim=(-2, -1))).mean()
    else:
        e = net.region_energies(out)
        logits = cfg.ce_temperature * e / e.sum(-1, keepdim=True)
        expected = torch.nn.functional.cross_entropy(logits, labels) - cfg.efficiency_weight * torch.log(
            e.sum(-1)).mean()
    assert abs(value.item() - expected.item()) < 1e-5 * abs(expected.item())


@pytest.mark.slow
def test_small_network_trains_past_90_percent() -> None:
    result = train(SMALL_TEL, SMALL_NET, TrainConfig(epochs=8, samples_per_subrange=300),
                   device="cpu", progress=False)
    assert result.history[-1]["test_accuracy_no_aberration"] > 0.90
    assert result.history[-1]["loss"] < result.history[0]["loss"]


def test_resume_continues_to_the_identical_network(tmp_path: Path) -> None:
    cfg = TrainConfig(epochs=2, samples_per_subrange=40, batch_size=32, aberration_waves=0.05,
                      aberration_groups=2)
    full = train(SMALL_TEL, SMALL_NET, cfg, device="cpu", progress=False)
    ckpt = tmp_path / "run.ckpt"
    with pytest.raises(_Stop):  # interrupted after the first epoch's checkpoint
        train(SMALL_TEL, SMALL_NET, cfg, device="cpu", progress=False, checkpoint=ckpt,
              on_epoch=lambda r: _stop_after(r, 0))
    state = load_checkpoint(ckpt)
    assert state["epoch"] == 0
    resumed = train(SMALL_TEL, SMALL_NET, cfg, device="cpu", progress=False, checkpoint=ckpt, resume=True)
    assert torch.equal(resumed.network.phase, full.network.phase)
    assert [h["epoch"] for h in resumed.history] == [0, 1]


class _Stop(Exception):
    pass


def _stop_after(record: dict, epoch: int) -> None:
    if record["epoch"] == epoch:
        raise _Stop


def test_edge_offset_loss_vanishes_for_the_ideal_sensor_and_measures_a_shift() -> None:
    from odnn.sensor import SensorResponse
    from odnn.training import edge_offset_loss

    def response(shift_waves: float) -> SensorResponse:
        theta = 2 * math.pi * (-0.45 + 0.1 * torch.arange(10, dtype=torch.float64) + shift_waves)
        a = torch.full((1, 10), 0.05, dtype=torch.float64)
        return SensorResponse(a, 0.8 * a * torch.cos(theta), 0.8 * a * torch.sin(theta))

    assert edge_offset_loss(response(0.0)).item() < 1e-20
    # Every crossing moves by 0.004 wave = 0.04 bin; the loss is Cauchy-saturated at 0.1 bin.
    expected = 0.1**2 * math.log1p((0.04 / 0.1) ** 2)
    assert edge_offset_loss(response(0.004)).item() == pytest.approx(expected, rel=0.02)


def test_edge_common_loss_sees_a_common_shift_and_not_what_gains_undo() -> None:
    from odnn.sensor import SensorResponse
    from odnn.training import edge_common_loss, edge_offset_loss

    theta = 2 * math.pi * (-0.45 + 0.1 * torch.arange(10, dtype=torch.float64))
    a = torch.full((1, 10), 0.05, dtype=torch.float64)
    shifted = SensorResponse(a, 0.8 * a * torch.cos(theta + 0.025), 0.8 * a * torch.sin(theta + 0.025))
    # every edge moved the same way: the common part is the whole shift
    assert edge_common_loss(shifted).item() == pytest.approx(edge_offset_loss(shifted).item(), rel=1e-9)
    # channel gains move the edges against each other (their ratios multiply to one around the ring)
    h = torch.tensor([1.04, 0.97, 1.0, 1.03, 0.95, 1.02, 0.99, 1.05, 0.98, 0.97], dtype=torch.float64)
    skewed = SensorResponse(a * h, 0.8 * a * h * torch.cos(theta), 0.8 * a * h * torch.sin(theta))
    assert edge_offset_loss(skewed).item() > 1e-3
    assert edge_common_loss(skewed).item() < 1e-2 * edge_offset_loss(skewed).item()


def test_same_seed_trains_bit_identical_sensors() -> None:
    cfg = TrainConfig(epochs=1, samples_per_subrange=30, batch_size=20, aberration_waves=0.05, aberration_groups=2)
    a = train(SMALL_TEL, SMALL_NET, cfg, device="cpu", progress=False)
    b = train(SMALL_TEL, SMALL_NET, cfg, device="cpu", progress=False)
    c = train(SMALL_TEL, SMALL_NET, TrainConfig(**{**cfg.__dict__, "seed": 1}), device="cpu", progress=False)
    assert torch.equal(a.network.phase, b.network.phase)
    assert torch.equal(a.network.level_maps(), b.network.level_maps())
    assert not torch.equal(a.network.phase, c.network.phase)


def test_machine_line_names_the_processor_and_the_kernels_that_decide_the_last_bits() -> None:
    # a run is bit-identical on one machine (above) but not across instruction sets, so a file says which it had
    line = machine_description()
    assert f"({cpu_model()})" in line and cpu_model()
    assert f"({torch.backends.cpu.get_cpu_capability()} kernels)" in line
    assert f"{torch.get_num_threads()} threads" in line


def _one_draw_batch() -> tuple[DiffractiveNetwork, PistonSensor, torch.Generator, torch.Tensor, torch.Tensor,
                               torch.Tensor]:
    """A random small network, its sensor, and 16 pistons with labels sharing the unaberrated bench."""
    net = DiffractiveNetwork(SMALL_TEL, SMALL_NET, torch.Generator().manual_seed(0))
    sensor = PistonSensor(net, dtype=torch.complex128)
    gen = torch.Generator().manual_seed(2)
    waves = torch.rand(16, generator=gen, dtype=torch.float64) - 0.5
    labels = torch.randint(0, 10, (16,), generator=gen)
    return net, sensor, gen, waves, labels, torch.zeros(16, dtype=torch.long)


def test_gains_weigh_the_cross_entropy_and_the_edge_term_only() -> None:
    """batch_loss with gains is the loss of the weighted energies g_k E_k; the light term reads the light."""
    from odnn.sensor import SensorResponse
    from odnn.training import edge_offset_loss, region_logits

    net, sensor, gen, waves, labels, group = _one_draw_batch()
    outputs = net(sensor.subaperture_fields())
    cfg = TrainConfig()
    gains = 1 + torch.rand(10, generator=gen, dtype=torch.float64)
    plain, energies = batch_loss(sensor, outputs, 2 * math.pi * waves, labels, group, cfg)
    equal, _ = batch_loss(sensor, outputs, 2 * math.pi * waves, labels, group, cfg, gains=torch.ones(10))
    weighted, same = batch_loss(sensor, outputs, 2 * math.pi * waves, labels, group, cfg, gains=gains)
    assert torch.equal(same, energies) and equal.item() == pytest.approx(plain.item(), rel=1e-12)
    r = sensor.response_from_outputs(outputs)
    expected = (torch.nn.functional.cross_entropy(region_logits(energies * gains, cfg.ce_temperature).float(), labels)
                - cfg.efficiency_weight * torch.log(energies.sum(-1)).mean()
                + cfg.edge_weight * edge_offset_loss(SensorResponse(r.a * gains, r.b * gains, r.c * gains)))
    assert weighted.item() == pytest.approx(expected.item(), rel=1e-6)
    assert abs(weighted.item() - plain.item()) > 1e-3
    # the common-edge term adds its weight times edge_common_loss of the same weighted response
    from odnn.training import edge_common_loss

    common_cfg = TrainConfig(edge_common_weight=500.0)
    with_common, _ = batch_loss(sensor, outputs, 2 * math.pi * waves, labels, group, common_cfg, gains=gains)
    extra = 500.0 * edge_common_loss(SensorResponse(r.a * gains, r.b * gains, r.c * gains))
    assert extra.item() > 0
    assert with_common.item() == pytest.approx((expected + extra).item(), rel=1e-6)
    with pytest.raises(ValueError, match="train_gains needs loss='ce'"):
        TrainConfig(loss="mse", train_gains=True)


def test_trained_gains_reach_the_network_its_record_and_a_resume(tmp_path: Path) -> None:
    from odnn.training import accuracy_no_aberration

    cfg = TrainConfig(epochs=2, samples_per_subrange=40, batch_size=32, train_gains=True, gain_learning_rate=0.01)
    full = train(SMALL_TEL, SMALL_NET, cfg, device="cpu", progress=False)
    gains = full.network.config.regions.gains
    assert gains is not None and len(gains) == 10
    assert math.prod(gains) == pytest.approx(1.0, rel=1e-9) and max(abs(g - 1) for g in gains) > 1e-3
    data = __import__("odnn.data", fromlist=["make_dataset"]).make_dataset(40, 0.8, 10, cfg.seed)
    assert full.history[-1]["test_accuracy_no_aberration"] == accuracy_no_aberration(
        PistonSensor(full.network), data.test_waves, data.test_labels)
    ckpt = tmp_path / "run.ckpt"
    with pytest.raises(_Stop):
        train(SMALL_TEL, SMALL_NET, cfg, device="cpu", progress=False, checkpoint=ckpt,
              on_epoch=lambda r: _stop_after(r, 0))
    assert load_checkpoint(ckpt)["log_gains"].shape == (10,)
    resumed = train(SMALL_TEL, SMALL_NET, cfg, device="cpu", progress=False, checkpoint=ckpt, resume=True)
    assert torch.equal(resumed.network.phase, full.network.phase)
    assert resumed.network.config.regions.gains == gains
    # Without train_gains the layout keeps equal gains.
    plain = train(SMALL_TEL, SMALL_NET, TrainConfig(epochs=1, samples_per_subrange=40, batch_size=32), device="cpu",
                  progress=False)
    assert plain.network.config.regions.gains is None


def _training_aberrations(monkeypatch: pytest.MonkeyPatch, **config) -> list[torch.Tensor]:
    """The aberrations (one tensor per batch) that a small one-epoch training run with ``config`` draws."""
    seen: list[torch.Tensor] = []
    original = PistonSensor.subaperture_fields

    def record(self, aberrations_m=None, *args, **kwargs):
        if aberrations_m is not None:  # the training draws (the epoch's test reads the clean bench)
            seen.append(aberrations_m.clone())
        return original(self, aberrations_m, *args, **kwargs)

    monkeypatch.setattr(PistonSensor, "subaperture_fields", record)
    cfg = TrainConfig(epochs=1, samples_per_subrange=40, batch_size=20, aberration_waves=0.05, aberration_groups=4,
                      **config)
    train(SMALL_TEL, SMALL_NET, cfg, device="cpu", progress=False)
    monkeypatch.setattr(PistonSensor, "subaperture_fields", original)
    return seen


def test_uniform_aberration_rms_spans_the_clean_bench_to_the_set_rms(monkeypatch: pytest.MonkeyPatch) -> None:
    seen = {u: _training_aberrations(monkeypatch, aberration_rms_uniform=u) for u in (False, True)}
    rms = {u: torch.cat(seen[u]).norm(dim=-1) / SMALL_TEL.wavelength_m for u in seen}
    assert torch.allclose(rms[False], torch.full_like(rms[False], 0.05))  # the default: exactly the set RMS
    scale = rms[True] / 0.05
    assert scale.max() < 1 and scale.min() < 0.2 and scale.max() > 0.8  # 64 draws spread over [0, 1)
    assert torch.allclose(scale[:, 0], scale[:, 1], rtol=1e-12)  # one factor per realisation, both sub-apertures
    # the modes are the fixed-RMS stream's, only their strength is drawn on top of it
    first, first_uniform = seen[False][0], seen[True][0]
    assert torch.allclose(first_uniform, first * scale[:4, :1, None], rtol=1e-12, atol=0)


def test_a_share_of_the_realisations_keeps_the_full_rms(monkeypatch: pytest.MonkeyPatch) -> None:
    seen = _training_aberrations(monkeypatch, aberration_rms_uniform=True, aberration_rms_uniform_fraction=0.5)
    scale = (torch.cat(seen).norm(dim=-1) / SMALL_TEL.wavelength_m / 0.05)[:, 0]
    full = torch.isclose(scale, torch.ones_like(scale), rtol=1e-12)
    assert 16 <= int(full.sum()) <= 48 and scale[~full].max() < 1  # about half of 64 at the full RMS, the rest drawn


def test_uniform_aberration_rms_needs_an_rms() -> None:
    with pytest.raises(ValueError, match="aberration_rms_uniform needs aberration_waves > 0"):
        TrainConfig(aberration_rms_uniform=True)
    with pytest.raises(ValueError, match="aberration_rms_uniform_fraction < 1 needs aberration_rms_uniform"):
        TrainConfig(aberration_waves=0.05, aberration_rms_uniform_fraction=0.5)
    with pytest.raises(ValueError, match="aberration_rms_uniform_fraction"):
        TrainConfig(aberration_waves=0.05, aberration_rms_uniform=True, aberration_rms_uniform_fraction=0.0)


def _interferometer(light: float, modulation: float, offset_rad: float = 0.01) -> SensorResponse:
    """Ten regions ``E_k = light (1 + V cos(phi - theta_k)) / 10``, ``theta_k`` near the bin centres."""
    theta = 2 * math.pi * (-0.45 + 0.1 * torch.arange(10, dtype=torch.float64)) + offset_rad
    a = torch.full((1, 10), light / 10, dtype=torch.float64)
    return SensorResponse(a, modulation * a * torch.cos(theta), modulation * a * torch.sin(theta))


def test_crb_loss_is_the_log_of_the_evaluations_cramer_rao_ratio() -> None:
    from odnn.readout import cramer_rao_rms_waves
    from odnn.training import crb_loss

    # Full modulation: I(phi) = sum_k (1 - cos(phi - theta_k)) / 10 = light exactly, so the ratio is 1 / sqrt(light)
    for light in (1.0, 0.2):
        assert crb_loss(_interferometer(light, 1.0)).item() == pytest.approx(-0.5 * math.log(light), abs=1e-12)
    # Half the modulation raises the bound; the light term cannot see it
    assert crb_loss(_interferometer(0.2, 0.5)).item() > crb_loss(_interferometer(0.2, 1.0)).item() + 0.5
    # A random network's response: the bound that `piston evaluate-odnn` reports (crb_ratio), per draw and averaged
    _, sensor, *_ = _one_draw_batch()
    aberr = sensor.telescope.random_aberrations(3, 0.05, torch.Generator().manual_seed(4))
    r = sensor.calibrate(aberr)
    ratios = [cramer_rao_rms_waves(SensorResponse(r.a[i:i + 1], r.b[i:i + 1], r.c[i:i + 1]), 1.0) * 2 * math.pi
              for i in range(3)]
    assert len({round(x, 3) for x in ratios}) == 3  # the draws differ
    assert crb_loss(r).item() == pytest.approx(sum(math.log(x) for x in ratios) / 3, rel=1e-9)


def test_crb_weight_adds_its_term_to_the_batch_loss_and_its_gradient_lowers_the_bound() -> None:
    from odnn.training import crb_loss

    net, sensor, _, waves, labels, group = _one_draw_batch()
    fields = sensor.subaperture_fields()
    plain, _ = batch_loss(sensor, net(fields), 2 * math.pi * waves, labels, group, TrainConfig())
    with_crb, _ = batch_loss(sensor, net(fields), 2 * math.pi * waves, labels, group, TrainConfig(crb_weight=2.0))
    term = crb_loss(sensor.response_from_outputs(net(fields)))
    assert with_crb.item() == pytest.approx(plain.item() + 2.0 * term.item(), rel=1e-9)
    # A small step down the term's gradient lowers the bound (continuous phases: a small step moves no level)
    net.quantized = False
    term = crb_loss(sensor.response_from_outputs(net(fields)))
    term.backward()
    with torch.no_grad():
        net.phase -= 1e-3 * net.phase.grad / net.phase.grad.abs().max()
        after = crb_loss(sensor.response_from_outputs(net(fields))).item()
    assert after < term.item() - 1e-4
    with pytest.raises(ValueError, match="crb_weight"):
        TrainConfig(crb_weight=-1.0)


def _advanced(calibration: SensorResponse, delta: torch.Tensor) -> SensorResponse:
    """Benches ``(len(delta), K)`` whose response is ``calibration``'s advanced by each ``delta``:
    ``E'(phi) = E(phi + delta)``, so the continuous readout reads ``delta`` at zero piston."""
    cos, sin = torch.cos(delta)[:, None], torch.sin(delta)[:, None]
    a, b, c = calibration.a, calibration.b, calibration.c
    return SensorResponse(a.expand(len(delta), -1), b * cos + c * sin, c * cos - b * sin)


def test_zero_point_loss_is_the_readouts_zero_less_the_predicted_bias() -> None:
    from odnn.training import zero_point_loss

    cal = _interferometer(0.2, 0.8)
    delta = torch.tensor([0.0, 0.02, -0.05, 0.3], dtype=torch.float64)  # radians: 0 to 48 mwaves
    benches = _advanced(cal, delta)
    error_bins = delta / (2 * math.pi) * 10
    expected = (0.01 * torch.log1p((error_bins / 0.1) ** 2)).mean()  # saturated as the edge terms
    assert zero_point_loss(benches, cal).item() == pytest.approx(expected.item(), rel=1e-9)
    assert zero_point_loss(_advanced(cal, delta[:1]), cal).item() == pytest.approx(0.0, abs=1e-20)
    # a bench state that predicts the piston bias it reads costs nothing, across the wrap too
    assert zero_point_loss(benches, cal, delta / (2 * math.pi)).item() == pytest.approx(0.0, abs=1e-18)
    wrapped = _advanced(cal, torch.tensor([2 * math.pi * 0.48], dtype=torch.float64))
    bias = torch.tensor([-0.52], dtype=torch.float64)
    assert zero_point_loss(wrapped, cal, bias).item() == pytest.approx(0.0, abs=1e-18)


def test_zero_point_weight_adds_its_term_and_its_gradient_lowers_the_zero_point() -> None:
    from odnn.readout import lock_bias_waves
    from odnn.training import zero_point_loss

    net, sensor, gen, waves, labels, _ = _one_draw_batch()
    aberr = sensor.telescope.random_aberrations(3, 0.05, gen)
    fields, design = sensor.subaperture_fields(aberr), sensor.subaperture_fields()
    group = torch.arange(16) % 3
    cfg = TrainConfig(zero_point_weight=500.0)
    plain, _ = batch_loss(sensor, net(fields), 2 * math.pi * waves, labels, group, TrainConfig(), 0.5)
    cal = sensor.response_from_outputs(net(design))
    with_term, _ = batch_loss(sensor, net(fields), 2 * math.pi * waves, labels, group, cfg, 0.5, calibration=cal)
    term = zero_point_loss(sensor.response_from_outputs(net(fields)), cal)
    assert term.item() > 0
    assert with_term.item() == pytest.approx(plain.item() + 500.0 * 0.5 * term.item(), rel=1e-9)
    with pytest.raises(ValueError, match="zero_point_weight needs the design bench's response"):
        batch_loss(sensor, net(fields), 2 * math.pi * waves, labels, group, cfg)
    # A step down the term's gradient (through the draws and the calibration) moves the zero points in
    net.quantized = False

    def zero_points() -> torch.Tensor:
        return lock_bias_waves(sensor.response_from_outputs(net(fields)), sensor.response_from_outputs(net(design)))

    before = zero_points().detach()
    zero_point_loss(sensor.response_from_outputs(net(fields)), sensor.response_from_outputs(net(design))).backward()
    with torch.no_grad():
        net.phase -= 1e-2 * net.phase.grad / net.phase.grad.abs().max()
        after = zero_points()
    assert after.pow(2).mean() < 0.9 * before.pow(2).mean()
    with pytest.raises(ValueError, match="zero_point_weight"):
        TrainConfig(zero_point_weight=-1.0)


def test_training_hands_the_zero_point_term_the_design_and_each_draws_predicted_bias(
        monkeypatch: pytest.MonkeyPatch) -> None:
    import odnn.training as training

    seen = []

    def spy(response: SensorResponse, calibration: SensorResponse, bias_waves: torch.Tensor | None = None
            ) -> torch.Tensor:
        seen.append((response.a.shape, calibration.a.shape, bias_waves))
        return real(response, calibration, bias_waves)

    real = training.zero_point_loss
    monkeypatch.setattr(training, "zero_point_loss", spy)
    cfg = TrainConfig(epochs=1, samples_per_subrange=8, batch_size=16, aberration_waves=0.05, aberration_groups=2,
                      shift_neurons=1.0, perturbation_probability=1.0, zero_point_weight=100.0, seed=3)
    train(SMALL_TEL, SMALL_NET, cfg, device="cpu", progress=False)
    assert len(seen) == 4  # 64 training pistons, 16 a step
    for shape, cal_shape, bias in seen:
        assert shape == (2, 10) and cal_shape == (1, 10) and bias.shape == (2,)
    # every draw shifts layer 1 (probability 1), along the baseline too: the biases it predicts, not zero
    assert any(bias.abs().max() > 0.01 for *_, bias in seen)
