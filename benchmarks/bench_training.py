"""Training throughput: the linearity theorem against per-sample propagation, in one run.

A training step on a batch of 64 pistons costs two network passes with the linearity theorem
(the sub-aperture fields, combined exactly for every piston) and 64 passes when each sample's
combined field is propagated. Both compute the same loss and gradient; this script checks
that they agree and prints samples per second of each and their ratio.

Usage: ``python benchmarks/bench_training.py [--batch 64] [--repeats 3] [--grid 400]``.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from collections.abc import Callable

import torch

from odnn.network import DiffractiveNetwork, NetworkConfig
from odnn.propagation import minimum_pad_factor
from odnn.regions import RegionLayout
from odnn.sensor import PistonSensor
from odnn.telescope import TelescopeConfig
from odnn.training import TrainConfig, batch_loss, pick_device, region_logits


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--grid", type=int, default=400)
    args = parser.parse_args()
    device = pick_device("auto")
    tel = TelescopeConfig(grid_n=args.grid)
    regions = RegionLayout.for_grid(args.grid)
    net_cfg = NetworkConfig(pad_factor=minimum_pad_factor(args.grid, 15e-6, 600e-9, 0.11), regions=regions)
    net = DiffractiveNetwork(tel, net_cfg, torch.Generator().manual_seed(0)).to(device)
    sensor = PistonSensor(net, device=device)
    # The edge term is a function of the calibrated response, which per-sample propagation does
    # not form; both sides use the region cross-entropy and the efficiency term.
    cfg = TrainConfig(edge_weight=0.0)
    gen = torch.Generator().manual_seed(1)
    waves = torch.rand(args.batch, generator=gen, dtype=torch.float64) - 0.5
    labels = torch.randint(0, 10, (args.batch,), generator=gen).to(device)
    group = torch.zeros(args.batch, dtype=torch.long, device=device)
    fields = sensor.telescope.subaperture_fields()

    def linear_step() -> torch.Tensor:
        net.zero_grad(set_to_none=True)
        loss, _ = batch_loss(sensor, net(fields), (2 * math.pi * waves).to(device), labels, group, cfg)
        loss.backward()
        return loss.detach()

    def brute_step() -> torch.Tensor:
        net.zero_grad(set_to_none=True)
        energies = sensor.region_energies(waves * sensor.wavelength_m).double()
        loss = torch.nn.functional.cross_entropy(region_logits(energies, cfg.ce_temperature).float(), labels)
        loss = loss - cfg.efficiency_weight * torch.log(energies.sum(-1)).mean()
        loss.backward()
        return loss.detach()

    def timed(fn: Callable[[], torch.Tensor]) -> tuple[list[float], torch.Tensor]:
        fn()
        times: list[float] = []
        value = torch.zeros(())
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            value = fn()
            if device.type == "cuda":
                torch.cuda.synchronize()
            times.append(time.perf_counter() - t0)
        return times, value

    lt, lv = timed(linear_step)
    lin_grad = net.phase.grad.clone()
    bt, bv = timed(brute_step)
    rel_grad = ((net.phase.grad - lin_grad).norm() / lin_grad.norm()).item()
    lin_rate = args.batch / statistics.median(lt)
    brute_rate = args.batch / statistics.median(bt)
    print(f"device {device}, grid {args.grid}, batch {args.batch}, repeats {args.repeats}")
    print(f"linearity theorem: {lin_rate:10.1f} samples/s (step {statistics.median(lt) * 1e3:.0f} ms, "
          f"{min(lt) * 1e3:.0f}..{max(lt) * 1e3:.0f})")
    print(f"per-sample:        {brute_rate:10.1f} samples/s (step {statistics.median(bt) * 1e3:.0f} ms, "
          f"{min(bt) * 1e3:.0f}..{max(bt) * 1e3:.0f})")
    print(f"speed-up {lin_rate / brute_rate:.1f}x; loss {lv.item():.6f} vs {bv.item():.6f}, "
          f"gradient relative difference {rel_grad:.1e}")


if __name__ == "__main__":
    main()
