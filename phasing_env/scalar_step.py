"""The single environment's step on Python floats: :meth:`PistonKernel.step` transcribed for
``n = 1`` (numpy only).

Each numpy call on a 10-element array costs a fixed overhead, so the batched path would spend most
of a single environment's step in call overhead (docs/PERFORMANCE.md times both paths against
CartPole). :class:`ScalarPath` runs the same frame on Python
floats: each line is the operation of :func:`phasing_env.actuator.advance`,
:func:`phasing_env.exposure.fringe_average`, :func:`phasing_env.photodiodes.poisson_from_normal`
and :func:`phasing_env.photodiodes.read_out`, in the same order. ``+ - * /``, ``sqrt``, ``floor``
and round-half-even are exact in both; ``cos`` and ``sin`` are the C library's in both, which
:func:`libm_matches_numpy` checks once (the kernel takes the batched path where they differ).
Its contract is the test that checks it bit for bit against the batched path
(``tests/phasing_env/test_determinism.py``; with a two-wavelength sensor, ``test_two_band.py``): a
two-wavelength sensor's frame is the same with each band's fringe at its own phase. While an episode
has dim light with photon noise (exact Poisson draws) or ``brute_force`` is set, the kernel takes the
batched path.
"""

from __future__ import annotations

import functools
import math
from typing import TYPE_CHECKING

import numpy as np

from .exposure import TINY_HALF_SPAN

if TYPE_CHECKING:
    from .kernel import PistonKernel

_HALF_PI = 0.5 * math.pi


@functools.cache
def libm_matches_numpy() -> bool:
    """Whether ``math.cos``/``math.sin`` equal ``np.cos``/``np.sin`` bit for bit on this machine
    (numpy builds with their own vectorised float64 sine and cosine may differ by an ulp)."""
    x = np.random.default_rng(0).uniform(-8.0, 8.0, 4096)
    x[:8] = (0.0, -0.0, 1e-300, -1e-300, 0.5 * math.pi, math.pi, 1e-12, -7.9)
    cos, sin = np.cos(x), np.sin(x)
    return all(math.cos(v) == c and math.sin(v) == s for v, c, s in zip(x.tolist(), cos.tolist(), sin.tolist(),
                                                                       strict=True))


class ScalarPath:
    """Environment 0 of a one-environment kernel, stepped on floats.

    Its frame's state stays in floats (``pending``) until something reads the kernel's arrays,
    which :meth:`publish` then updates.

    Attributes:
        ready: Whether :meth:`step` may run (one environment, bright or noise-free light, no
            brute force, a C library that matches numpy).
        counts: The last frame's photoelectron counts (a list of ``K``).
    """

    def __init__(self, kernel: PistonKernel) -> None:
        self.kernel = kernel
        self.ready = False
        self.counts: list[float] = []
        #: command, mirror, residual, psi, loss of lock, saturation of the frame not yet published.
        self.pending: tuple[float, float, float, float, bool, bool] | None = None
        self._block: tuple[list[list[float]], ...] | None = None
        self._episode: tuple[list[float], list[float], list[float], float, float] | None = None

    def block_changed(self) -> None:
        """A new block of noise was drawn."""
        self._block = None

    def episode_changed(self, ok: bool) -> None:
        """A reset changed the episode's constants; ``ok``: the kernel's conditions for this path."""
        self._episode = None
        self.ready = ok and libm_matches_numpy()

    def publish(self) -> None:
        """Write the pending frame's state into the kernel's arrays."""
        if self.pending is not None:
            self.kernel.set_state(*self.pending)
            self.pending = None

    def step(self, action: float) -> tuple[np.ndarray, float, bool, tuple]:
        """:meth:`PistonKernel.step <phasing_env.kernel.PistonKernel.step>` of the only environment,
        on floats where :attr:`ready`, else through the batched path.

        Args:
            action: The action, already finite and clipped to ``[-1, 1]``.

        Returns:
            The observation ``(obs_dim,)`` float32 (a new array), the reward, the termination, and
            the frame's residual, disturbance, mirror position, command (metres), photoelectron
            counts (a list of ``K``), loss of lock and saturation.
        """
        kern = self.kernel
        if not self.ready:
            obs, reward, terminated = kern.step(np.array([action]))
            frame = (kern.residual_m.item(0), kern.disturbance_m.item(0), kern.mirror_m.item(0),
                     kern.command_m.item(0), kern.counts_e[0].tolist(), kern.loss_of_lock.item(0),
                     kern.saturated.item(0))
            return obs[0], reward.item(0), terminated.item(0), frame
        row = kern.row + 1
        if row == len(kern.disturbance.values) or not kern.block_valid:
            row = kern.next_row()
        else:
            kern.row = row
        if self._episode is None:
            bands = None if kern.band_phase is None else kern.band_phase[0].tolist()
            self._episode = (kern.alpha[0].tolist(), kern.kb[0].tolist(), kern.kc[0].tolist(), kern.dn_clip.item(0),
                             kern.obs_scale.item(0), bands)
        alpha, kb, kc, dn_clip, scale, bands = self._episode
        # 1. Actuator.
        k = kern.act
        if self.pending is not None:
            command, mirror, _, psi0, _, _ = self.pending
        else:
            command, mirror, psi0 = kern.command_m.item(0), kern.mirror_m.item(0), kern.psi.item(0)
        command = max(min(command + action * k.max_step, k.stroke), -k.stroke)
        if k.inv_dac_step is None:
            drive = command
        else:  # np.rint keeps the sign of a zero, Python's round does not
            level = round(command * k.inv_dac_step)
            drive = level * k.dac_step if level else math.copysign(0.0, command)
        if k.latency:
            slot = kern.queue_slot
            kern.queue_slot = (slot + 1) % k.latency
            drive, kern.queue[0, slot] = kern.queue.item(0, slot), drive
        mirror = drive + (mirror - drive) * k.lag_decay if k.lag_decay != 0.0 else drive
        # 2. Disturbance and residual at the end of the frame.
        disturbance = kern.disturbance.values.item(row, 0)
        residual = disturbance - mirror
        psi = residual * kern.half_k
        # 3. Exposure: the frame average of exp(i phi) (of each band's phase, for a two-wavelength sensor), one
        # (real, imaginary) pair per photodiode, so that both sensors read their photodiodes in one loop.
        if bands is None:
            half = max(abs(psi - psi0), TINY_HALF_SPAN)
            sinc = math.sin(half) / half
            n_pd = len(alpha)
            frs, fis = [math.cos(psi + psi0) * sinc] * n_pd, [math.sin(psi + psi0) * sinc] * n_pd
        else:
            frs, fis, k_band = [], [], len(alpha) // len(bands)
            for factor in bands:
                p1, p0 = psi * factor, psi0 * factor
                half = max(abs(p1 - p0), TINY_HALF_SPAN)
                sinc = math.sin(half) / half
                frs += [math.cos(p1 + p0) * sinc] * k_band
                fis += [math.sin(p1 + p0) * sinc] * k_band
        # 4. Photodiodes: expected count, Poisson (Giles's expansion), read noise, ADC.
        pd = kern.photodiodes
        counts = []
        obs = []
        sqrt, floor = math.sqrt, math.floor
        inv_gain = 1.0 / pd.gain_e_per_dn
        max_dn, saturated = pd.max_dn, False
        if self._block is None:
            self._block = kern.noise.first_env_rows()
        block = self._block
        terms = zip(alpha, kb, kc, frs, fis, block[0][row], block[1][row], block[2][row], block[3][row], block[4][row],
                    strict=True)
        if pd.photon_noise and pd.read_noise_e and inv_gain == 1.0:  # the default photodiodes
            for al, b, c, fr, fi, wk, s0, s1, s2, re in terms:
                mean = b * fr + al + c * fi
                root = sqrt(mean)
                n_e = floor((((s2 / root + s1) / root + s0) + mean) + root * wk)
                if n_e < 0:
                    n_e = 0
                counts.append(n_e)
                dn = round(n_e + re)
                if dn >= dn_clip:  # dn_clip <= the ADC's full scale: saturation is only possible here
                    saturated = saturated or dn >= max_dn
                    dn = dn_clip
                elif dn < 0:
                    dn = 0
                obs.append(dn * scale)
        else:
            for al, b, c, fr, fi, wk, s0, s1, s2, re in terms:
                n_e = mean = b * fr + al + c * fi
                if pd.photon_noise:
                    root = sqrt(mean)
                    n_e = floor((((s2 / root + s1) / root + s0) + mean) + root * wk)
                    if n_e < 0:
                        n_e = 0
                counts.append(n_e)
                electrons = n_e + re if pd.read_noise_e else n_e
                dn = round(electrons * inv_gain if inv_gain != 1.0 else electrons)
                if dn >= dn_clip:
                    saturated = saturated or dn >= max_dn
                    dn = dn_clip
                elif dn < 0:
                    dn = 0
                obs.append(dn * scale)
        if kern.config.observe_command:
            obs.append(action)
        # 5. Reward and loss of lock.
        strehl = math.cos(psi)
        lost = abs(psi) > _HALF_PI
        self.pending = (command, mirror, residual, psi, lost, saturated)
        kern.counts_e, self.counts = None, counts
        kern.frames += 1
        return (np.array(obs, dtype=np.float32), strehl * strehl, lost and kern.config.terminate_on_loss_of_lock,
                (residual, disturbance, mirror, command, counts, lost, saturated))
