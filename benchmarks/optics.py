"""One pass of the paper's three-layer network, three ways, on the identical network.

Contenders, for batches of 1 and 16 focal fields, forward and forward + backward (the gradient
of the total region energy with respect to the phases):

* ``odnn``: :class:`~odnn.network.DiffractiveNetwork` (batched, transfer functions cached as
  buffers, complex64);
* ``per-sample``: a straightforward implementation written here, independent of ``odnn``'s
  propagation code: the textbook transfer function ``exp(i kz d)`` built once per gap (float64,
  then complex64), applied sample by sample in a Python loop;
* ``torchoptics``: the public library ``torchoptics`` (a ``System`` of ``PhaseModulator``\\ s at
  ``z = 0, d, 2 d`` and propagation to ``3 d`` by its angular-spectrum method with the same
  padding), in its default double precision and in single precision.

Agreement: each contender's output intensity against ``odnn``'s complex128 pass (validated in
``tests/test_propagation.py`` against direct Rayleigh-Sommerfeld integration to ~1e-13), as the
relative L2 error of the intensity and the largest relative error of the ten region energies.
A fast wrong answer shows up there.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import partial

import torch

from odnn.network import DiffractiveNetwork, NetworkConfig
from odnn.propagation import minimum_pad_factor
from odnn.regions import RegionLayout
from odnn.telescope import Telescope, TelescopeConfig

from .timing import Record, median_spread, round_robin

#: Batches timed.
BATCHES = (1, 16)


def paper_network(n: int, device: torch.device, pixels: str = "point", subpixels: int = 1) -> DiffractiveNetwork:
    """The paper's geometry (three layers 11 cm apart, 15 um neurons, 8 levels) on an ``n`` grid, in
    the paper's point model (what the other implementations compute) or with physical pixels."""
    tel = TelescopeConfig(grid_n=n)
    pad = minimum_pad_factor(subpixels * n, tel.focal_pitch_m / subpixels, tel.wavelength_m, 0.11,
                             at_least=2.0 if pixels == "point" else 1.0)
    cfg = NetworkConfig(pad_factor=pad, regions=RegionLayout.for_grid(n), pixels=pixels, subpixels=subpixels)
    return DiffractiveNetwork(tel, cfg, torch.Generator().manual_seed(0)).to(device)


class PerSample:
    """Straightforward reference implementation: per-sample loop, textbook transfer functions."""

    def __init__(self, net: DiffractiveNetwork, phases: torch.Tensor) -> None:
        tel, cfg = net.telescope, net.config
        self.n = tel.grid_n
        self.p = round(self.n * cfg.pad_factor)
        fx = torch.fft.fftfreq(self.p, d=tel.focal_pitch_m, dtype=torch.float64)
        kx, ky = torch.meshgrid(2 * math.pi * fx, 2 * math.pi * fx, indexing="ij")
        k = 2 * math.pi / tel.wavelength_m
        kz = torch.sqrt((k**2 - kx**2 - ky**2).to(torch.complex128))
        device = phases.device
        self.h = [torch.exp(1j * kz * d).to(torch.complex64).to(device) for d in net.gaps_m]
        self.phases = phases
        self.masks = net.region_masks

    def hop(self, x: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        before = (self.p - self.n) // 2
        padded = torch.nn.functional.pad(x, (before, self.p - self.n - before, before, self.p - self.n - before))
        out = torch.fft.fftshift(torch.fft.ifft2(torch.fft.fft2(torch.fft.ifftshift(padded)) * h))
        return out[before:before + self.n, before:before + self.n]

    def __call__(self, fields: torch.Tensor) -> torch.Tensor:
        outs = []
        for x in fields:  # one sample at a time
            for phase, h in zip(self.phases, self.h, strict=True):
                x = self.hop(x * torch.exp(1j * phase), h)
            outs.append(x)
        return torch.stack(outs)


class TorchOptics:
    """The identical network in ``torchoptics`` (imported lazily: an optional dependency)."""

    def __init__(self, net: DiffractiveNetwork, phases: torch.Tensor, dtype: torch.dtype) -> None:
        import torchoptics
        from torchoptics.elements import PhaseModulator

        self.torchoptics = torchoptics
        self.dtype = dtype
        tel, cfg = net.telescope, net.config
        self.n = tel.grid_n
        self.pad = (round(self.n * cfg.pad_factor) - self.n) // 2
        self.spacing = tel.focal_pitch_m
        self.wavelength = tel.wavelength_m
        gaps = net.gaps_m
        self.z = [sum(gaps[:i]) for i in range(len(gaps) + 1)]  # layers at 0, d, 2d; detector at 3d
        with self._precision():
            self.system = torchoptics.System(*[
                PhaseModulator(torch.nn.Parameter(phases[i].detach().to(dtype).clone()), z=self.z[i],
                               spacing=self.spacing) for i in range(len(gaps))
            ]).to(phases.device)
        self.parameters = list(self.system.parameters())  # the trainable phases (torchoptics copies them)

    def _precision(self) -> _DefaultDtype:
        return _DefaultDtype(self.torchoptics, self.dtype)

    def __call__(self, fields: torch.Tensor) -> torch.Tensor:
        with self._precision():
            field = self.torchoptics.Field(fields, wavelength=self.wavelength, z=0.0, spacing=self.spacing)
            out = self.system(field, propagation_method="ASM", asm_pad=(self.pad, self.pad))
            return out.propagate_to_z(self.z[-1], propagation_method="ASM", asm_pad=(self.pad, self.pad)).data


class _DefaultDtype:
    """Set torch's and torchoptics' default float dtype inside a ``with`` block."""

    def __init__(self, torchoptics: object, dtype: torch.dtype) -> None:
        self.torchoptics, self.dtype = torchoptics, dtype

    def __enter__(self) -> None:
        self.saved = torch.get_default_dtype(), self.torchoptics.get_default_dtype()
        torch.set_default_dtype(self.dtype)
        self.torchoptics.set_default_dtype(self.dtype)

    def __exit__(self, *exc: object) -> None:
        torch.set_default_dtype(self.saved[0])
        self.torchoptics.set_default_dtype(self.saved[1])


def _agreement(intensity: torch.Tensor, reference: torch.Tensor, masks: torch.Tensor) -> dict[str, float]:
    i, r = intensity.double(), reference.double()
    e = torch.einsum("byx,kyx->bk", i, masks.double())
    er = torch.einsum("byx,kyx->bk", r, masks.double())
    return {"intensity relative L2 vs float64": ((i - r).norm() / r.norm()).item(),
            "region energies max relative error": ((e - er).abs() / er.abs().clamp_min(1e-30)).max().item()}


def run(grids: tuple[int, ...], repeats: int, device: torch.device, log: Callable[[Record], None]) -> list[Record]:
    """Time the contenders at each grid size; returns the records (and logs each as it is made)."""
    records: list[Record] = []
    try:
        import torchoptics  # noqa: F401
        have_torchoptics = True
    except ImportError:
        have_torchoptics = False
        print("optics: torchoptics is not installed (pip install 'torchoptics>=1.0'); its rows are left out")
    for n in grids:
        records += _grid(n, repeats, device, have_torchoptics, log)
    return records


def _pass(fn: Callable[[torch.Tensor], torch.Tensor], x: torch.Tensor, params: list[torch.Tensor],
          weights: torch.Tensor, backward: bool) -> None:
    """One pass; with ``backward``, also the gradient of the region energy ``sum(weights |E|^2)``."""
    if not backward:
        with torch.no_grad():
            fn(x)
        return
    for p in params:
        p.grad = None
    out = fn(x)
    (out.abs() ** 2 * weights.to(out.real.dtype)).sum().backward()


def _grid(n: int, repeats: int, device: torch.device, have_torchoptics: bool,
          log: Callable[[Record], None]) -> list[Record]:
    """Every contender, batch and pass on an ``n`` grid."""
    records: list[Record] = []
    net = paper_network(n, device)
    tel = Telescope(net.telescope, device=device)
    gen = torch.Generator().manual_seed(1)
    pistons = ((torch.rand(max(BATCHES), 2, generator=gen, dtype=torch.float64) - 0.5) * tel.config.wavelength_m
               ).to(device)
    fields = tel.focal_field(pistons)
    phases = net.layer_phases().detach()
    with torch.no_grad():  # complex128 pass with the float64 transfer functions
        reference = net(Telescope(net.telescope, dtype=torch.complex128, device=device).focal_field(pistons)).abs() ** 2
    straight = PerSample(net, phases.clone().requires_grad_(True))
    contenders: dict[str, tuple[Callable[[torch.Tensor], torch.Tensor], list[torch.Tensor]]] = {
        "odnn": (net, [net.phase]), "per-sample": (straight, [straight.phases])}
    if have_torchoptics:
        for name, dtype in (("torchoptics float64", torch.float64), ("torchoptics float32", torch.float32)):
            impl = TorchOptics(net, phases, dtype)
            contenders[name] = (impl, impl.parameters)
    masks = net.region_masks
    weights = masks.sum(0)
    for batch in BATCHES:
        x = fields[:batch]
        inputs = {name: (x.to(torch.complex128) if name == "torchoptics float64" else x) for name in contenders}
        with torch.no_grad():
            agreement = {name: _agreement(fn(inputs[name]).abs() ** 2, reference[:batch], masks)
                         for name, (fn, _) in contenders.items()}
        for backward in (False, True):
            calls = {name: partial(_pass, fn, inputs[name], params, weights, backward)
                     for name, (fn, params) in contenders.items()}
            times = round_robin(calls, repeats, device)
            mode = "forward + backward" if backward else "forward"
            base = times["odnn"]
            for name, ts in times.items():
                med, spread = median_spread(ts, 1e3)
                kwargs = {}
                if name != "odnn":
                    rmed, rspread = median_spread([t / b for t, b in zip(ts, base, strict=True)])
                    kwargs = {"baseline": "odnn", "baseline_value": median_spread(base, 1e3)[0], "ratio": rmed,
                              "ratio_spread": rspread, "ratio_meaning": "time / odnn's time"}
                rec = Record("optics", f"{name}, {mode}", med, "ms/pass", spread,
                             params={"grid": n, "batch": batch}, extra=dict(agreement[name]), **kwargs)
                records.append(rec)
                log(rec)
    return records
