"""Training throughput: the linearity theorem against per-sample propagation.

A training step on a batch of pistons costs two network passes with the linearity theorem (the
sub-aperture fields, combined exactly for every piston) and one pass per sample when each
sample's combined field is propagated (here in a loop, one field at a time, the gradients
accumulating: on a CPU that is faster than one autograd batch of them). Both compute the same
loss and gradient; the record carries their agreement.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch

from odnn.sensor import PistonSensor
from odnn.training import TrainConfig, batch_loss, region_logits

from .optics import paper_network
from .timing import Record, median_spread, paired


def run(grids: tuple[int, ...], batch: int, repeats: int, device: torch.device,
        log: Callable[[Record], None]) -> list[Record]:
    """Samples per second of both training steps at each grid size, then the physical-pixel step
    against the point model's at the largest grid that is at most the paper's."""
    records = []
    for n in grids:
        records.append(_grid(n, batch, repeats, device))
        log(records[-1])
    records.append(pixels(max(g for g in grids if g <= 400), batch, repeats, device))
    log(records[-1])
    return records


def pixels(n: int, batch: int, repeats: int, device: torch.device, subpixels: int = 2) -> Record:
    """A training step (two passes, loss, gradient) with square pixels at ``subpixels`` against the same
    step in the paper's point model: the price of the physical model."""
    cfg = TrainConfig()
    gen = torch.Generator().manual_seed(1)
    waves = torch.rand(batch, generator=gen, dtype=torch.float64) - 0.5
    labels = torch.randint(0, 10, (batch,), generator=gen).to(device)
    group = torch.zeros(batch, dtype=torch.long, device=device)
    steps = {}
    for name, net in (("square", paper_network(n, device, "square", subpixels)), ("point", paper_network(n, device))):
        sensor = PistonSensor(net, device=device)
        fields = sensor.subaperture_fields()

        def step(net=net, sensor=sensor, fields=fields) -> None:
            net.zero_grad(set_to_none=True)
            loss, _ = batch_loss(sensor, net(fields), (2 * math.pi * waves).to(device), labels, group, cfg)
            loss.backward()

        steps[name] = step
    st, pt, ratios = paired(steps["square"], steps["point"], 1, 3, repeats, device)
    med, spread = median_spread([batch / t for t in st])
    rmed, rspread = median_spread(ratios)
    return Record("training", f"training step, square pixels (m = {subpixels})", med, "samples/s", spread,
                  baseline="training step, point model (same layers)",
                  baseline_value=median_spread([batch / t for t in pt])[0], ratio=rmed, ratio_spread=rspread,
                  ratio_meaning="time / point model's time", params={"grid": n, "batch": batch,
                                                                      "subpixels": subpixels})


def _grid(n: int, batch: int, repeats: int, device: torch.device) -> Record:
    """Both training steps on an ``n`` grid."""
    net = paper_network(n, device)
    sensor = PistonSensor(net, device=device)
    # The edge term is a function of the calibrated response, which per-sample propagation does
    # not form; both sides use the region cross-entropy and the efficiency term.
    cfg = TrainConfig(edge_weight=0.0)
    gen = torch.Generator().manual_seed(1)
    waves = torch.rand(batch, generator=gen, dtype=torch.float64) - 0.5
    labels = torch.randint(0, 10, (batch,), generator=gen).to(device)
    group = torch.zeros(batch, dtype=torch.long, device=device)
    fields = sensor.telescope.subaperture_fields()
    result: dict[str, torch.Tensor] = {}

    def linear_step() -> None:
        net.zero_grad(set_to_none=True)
        loss, _ = batch_loss(sensor, net(fields), (2 * math.pi * waves).to(device), labels, group, cfg)
        loss.backward()
        result["linear"] = loss.detach()

    def brute_step() -> None:  # each sample's combined field propagated alone; gradients accumulate
        net.zero_grad(set_to_none=True)
        total = 0.0
        for i in range(batch):
            energies = sensor.region_energies(waves[i:i + 1] * sensor.wavelength_m).double()
            ce = torch.nn.functional.cross_entropy(region_logits(energies, cfg.ce_temperature).float(), labels[i:i + 1])
            loss = (ce - cfg.efficiency_weight * torch.log(energies.sum())) / batch
            loss.backward()
            total += loss.item()
        result["brute"] = torch.tensor(total)

    # The per-sample gradient is checked once, outside the timing.
    linear_step()
    lin_grad = net.phase.grad.clone()
    brute_step()
    grad_diff = ((net.phase.grad - lin_grad).norm() / lin_grad.norm()).item()
    lt, bt, ratios = paired(linear_step, brute_step, 1, 1, max(1, repeats // 2) if n >= 800 else repeats, device)
    rates = [batch / t for t in lt]
    med, spread = median_spread(rates)
    rmed, rspread = median_spread([1 / r for r in ratios])
    return Record("training", "training step, linearity theorem", med, "samples/s", spread,
                  baseline="training step, per-sample propagation (a loop)",
                  baseline_value=median_spread([batch / t for t in bt])[0], ratio=rmed, ratio_spread=rspread,
                  ratio_meaning="samples/s / per-sample samples/s",
                  params={"grid": n, "batch": batch},
                  extra={"loss, linearity theorem": result["linear"].item(),
                         "loss, per-sample": result["brute"].item(),
                         "gradient relative difference": grad_diff})
