"""Training throughput: the linearity theorem against per-sample propagation.

A training step on a batch of pistons costs two network passes with the linearity theorem (the
sub-aperture fields, combined exactly for every piston) and one pass per sample when each
sample's combined field is propagated (here in a loop, one field at a time, the gradients
accumulating: on a CPU that is faster than one autograd batch of them). Both compute the same
loss and gradient; the record carries their agreement.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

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
    paper = max(g for g in grids if g <= 400)
    records.append(pixels(paper, batch, repeats, device))
    log(records[-1])
    records.append(square_pass(paper, batch, repeats, device))
    log(records[-1])
    if device.type == "cpu" and sys.platform.startswith("linux"):  # transparent huge pages: Linux CPU memory
        records.append(huge_pages(paper, batch, repeats))
        log(records[-1])
    return records


def _training_step(net: torch.nn.Module, batch: int, device: torch.device,
                   network_pass: Callable[[torch.Tensor], torch.Tensor] | None = None) -> Callable[[], float]:
    """One training step of ``net`` (the two passes of the linearity theorem, the default loss and its gradient)
    on a seeded batch, the same in every figure of this module that times one; ``network_pass`` replaces
    ``net``'s forward (e.g. its plain formulation). The step returns its loss."""
    cfg = TrainConfig()
    gen = torch.Generator().manual_seed(1)
    waves = (torch.rand(batch, generator=gen, dtype=torch.float64) - 0.5).to(device)
    labels = torch.randint(0, 10, (batch,), generator=gen).to(device)
    group = torch.zeros(batch, dtype=torch.long, device=device)
    sensor = PistonSensor(net, device=device)
    fields = sensor.subaperture_fields()
    forward = net if network_pass is None else network_pass

    def step() -> float:
        net.zero_grad(set_to_none=True)
        loss, _ = batch_loss(sensor, forward(fields), 2 * math.pi * waves, labels, group, cfg)
        loss.backward()
        return loss.item()

    return step


def pixels(n: int, batch: int, repeats: int, device: torch.device, subpixels: int = 2) -> Record:
    """A training step (two passes, loss, gradient) with square pixels at ``subpixels`` against the same
    step in the paper's point model: the price of the physical model."""
    square = _training_step(paper_network(n, device, "square", subpixels), batch, device)
    point = _training_step(paper_network(n, device), batch, device)
    st, pt, ratios = paired(square, point, 1, 3, repeats, device)
    med, spread = median_spread([batch / t for t in st])
    rmed, rspread = median_spread(ratios)
    return Record("training", f"training step, square pixels (m = {subpixels})", med, "samples/s", spread,
                  baseline="training step, point model (same layers)",
                  baseline_value=median_spread([batch / t for t in pt])[0], ratio=rmed, ratio_spread=rspread,
                  ratio_meaning="time / point model's time", params={"grid": n, "batch": batch,
                                                                      "subpixels": subpixels})


def square_pass(n: int, batch: int, repeats: int, device: torch.device, subpixels: int = 2) -> Record:
    """The square-pixel training step through the network's pass (no field rolled, the spectra cropped and padded
    in autograd functions of their own) against the same step through its plain formulation
    (``DiffractiveNetwork.square_pass_reference``, which the tests hold it equal to)."""
    net = paper_network(n, device, "square", subpixels)
    fast, plain = _training_step(net, batch, device), _training_step(net, batch, device, net.square_pass_reference)
    ft, rt, ratios = paired(fast, plain, 1, 1, repeats, device)
    med, spread = median_spread([batch / t for t in ft])
    rmed, rspread = median_spread([1 / r for r in ratios])
    return Record("training", f"training step, square pixels (m = {subpixels}), the network's pass", med, "samples/s",
                  spread, baseline="the same step through the plain formulation (square_pass_reference)",
                  baseline_value=median_spread([batch / t for t in rt])[0], ratio=rmed, ratio_spread=rspread,
                  ratio_meaning="time of the plain formulation / time of the pass",
                  params={"grid": n, "batch": batch, "subpixels": subpixels},
                  extra={"loss, pass": fast(), "loss, plain formulation": plain()})


def huge_pages(n: int, batch: int, repeats: int, subpixels: int = 2, steps: int = 3) -> Record:
    """The square-pixel training step with transparent huge pages for torch's CPU buffers (what importing odnn
    sets, odnn/__init__.py) against the same step without them. The setting is read once per process, so each
    side runs in its own process (with this process's torch threads), the two alternating; each reports the
    median of ``steps`` timed steps after a warm-up, and its loss (the same arithmetic: the record carries
    their difference). Linux only."""
    root = Path(__file__).resolve().parent.parent
    code = (f"from benchmarks.training import _huge_page_worker; _huge_page_worker({n}, {batch}, {subpixels}, "
            f"{steps}, {torch.get_num_threads()})")
    times: dict[str, list[float]] = {"1": [], "0": []}
    losses: dict[str, float] = {}
    path = os.pathsep.join(filter(None, [str(root), os.environ.get("PYTHONPATH", "")]))
    for _ in range(repeats):
        for flag in ("1", "0"):
            env = {**os.environ, "THP_MEM_ALLOC_ENABLE": flag, "PYTHONPATH": path}
            done = subprocess.run([sys.executable, "-c", code], cwd=root, env=env, capture_output=True, text=True,
                                  check=False)
            if done.returncode:
                raise RuntimeError(f"the huge-page benchmark's worker (THP_MEM_ALLOC_ENABLE={flag}) failed with "
                                   f"status {done.returncode}:\n{done.stderr[-2000:]}")
            result = json.loads(done.stdout.strip().splitlines()[-1])
            times[flag].append(result["seconds"])
            losses[flag] = result["loss"]
    ratios = [off / on for on, off in zip(times["1"], times["0"], strict=True)]
    med, spread = median_spread([batch / t for t in times["1"]])
    rmed, rspread = median_spread(ratios)
    thp = Path("/sys/kernel/mm/transparent_hugepage/enabled")
    return Record("training", f"training step, square pixels (m = {subpixels}), huge pages", med, "samples/s", spread,
                  baseline="the same step without huge pages (THP_MEM_ALLOC_ENABLE=0)",
                  baseline_value=median_spread([batch / t for t in times["0"]])[0], ratio=rmed, ratio_spread=rspread,
                  ratio_meaning="time without / time with", params={"grid": n, "batch": batch, "subpixels": subpixels},
                  extra={"loss with": losses["1"], "loss difference without - with": losses["0"] - losses["1"],
                         "kernel transparent_hugepage": thp.read_text().strip() if thp.exists() else "absent"})


def _huge_page_worker(n: int, batch: int, subpixels: int, steps: int, threads: int) -> None:
    """One side of :func:`huge_pages`, in its own process: prints ``{"seconds": median step, "loss": ...}``."""
    import statistics
    import time

    torch.set_num_threads(threads)
    step = _training_step(paper_network(n, torch.device("cpu"), "square", subpixels), batch, torch.device("cpu"))
    seconds, loss = [], None
    for i in range(steps + 1):
        t0 = time.perf_counter()
        loss = step()
        if i:  # the first step warms up
            seconds.append(time.perf_counter() - t0)
    print(json.dumps({"seconds": statistics.median(seconds), "loss": loss}))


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
