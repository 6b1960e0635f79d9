"""The batched transition kernel of ``n`` independent co-phasing loops (numpy only).

:class:`~phasing_env.piston_env.PistonEnv` runs it with ``n = 1`` and
:class:`~phasing_env.vector_env.PistonVectorEnv` with ``n = num_envs``: the physics exists once.

One frame, in order (``T = 1 / frame_rate_hz``):

1. actuator (:mod:`phasing_env.actuator`): increment, stroke clip, DAC, latency queue, first-order lag;
2. disturbance (:mod:`phasing_env.disturbances`) at the end of the frame; residual
   ``r = disturbance - mirror``;
3. exposure: the residual is taken to move linearly from its value at the start of the frame
   ``r0`` to ``r1`` at its end (exact for the sampled disturbance, an approximation of the mirror's
   exponential approach within the frame). With ``E_k(phi) = a_k + b_k cos(phi) + c_k sin(phi)``
   the frame average is exact in closed form:
   ``<cos phi> = cos(phi_m) sinc(h)``, ``<sin phi> = sin(phi_m) sinc(h)``, with the mid-frame phase
   ``phi_m = pi (r0 + r1) / lambda``, the half-span ``h = pi (r1 - r0) / lambda`` and
   ``sinc(h) = sin(h) / h``, so the expected count is ``a_k + b_k <cos phi> + c_k <sin phi>``
   (times the photoelectrons, plus dark current);
4. photodiodes (:mod:`phasing_env.photodiodes`): Poisson counts, read noise, ADC;
5. reward ``cos^2(pi r1 / lambda)``; loss of lock when ``|r1| > lambda / 2``.

Random streams: every environment has its own ``numpy.random.Generator``. Its per-frame noise (K
photon deviates, K read-noise deviates, a walk step and a turbulence drive, all standard normal)
is drawn ahead in blocks of ``NOISE_BLOCK_FRAMES`` frames, one generator call per environment and
block, and turned into normals in bulk (:func:`~phasing_env.photodiodes.box_muller`); the
disturbance samples of the block are computed at the same time (the disturbance does not depend
on the actions). Each call of ``step`` or ``reset`` consumes one frame of every environment's
block, so all environments stay in step and a frame's noise is one contiguous row. Episode draws
at reset (offsets, phases, aberration pick) come from the generator directly. The draws of one
environment therefore depend only on its seed and on the sequence of calls it sees, not on how
many environments share the kernel: ``n`` single environments and one batch of ``n``, seeded
alike, produce identical trajectories (every operation is elementwise or runs along one
environment's own column; no BLAS product, whose rounding depends on the batch size).

Speed: a batch steps with a few dozen array operations whatever ``n``, and batches of up to
``PRECOMPUTE_MAX_ENVS`` prepare a whole block's float64 noise terms at once. A single environment
(:meth:`PistonKernel.step_one`, used by :class:`~phasing_env.piston_env.PistonEnv`) runs the same
frame on Python floats instead: a numpy call on a 10-element array costs about 0.5 us, so the
batched path would spend most of a single step in call overhead. It performs the same IEEE
operations in the same order (``+ - * /``, ``sqrt``, ``floor`` and round-half-even are exact;
``cos`` and ``sin`` are the C library's in both, which :func:`libm_matches_numpy` checks once, the
single env taking the batched path where they are not), and a test checks it bit for bit against
the batched path; dim light (exact Poisson draws) and ``brute_force`` go through the batched path.

Array layout: per-environment scalars are ``(n,)`` float64; photodiode arrays are ``(n, K)``;
the normal deviates of a block are ``(n, NOISE_BLOCK_FRAMES, 2 (K + 1))`` float32 (as drawn,
one environment after the other); the disturbance and prepared float64 terms are
``(NOISE_BLOCK_FRAMES, n, ...)``, one row per frame.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .actuator import ActuatorConfig
from .disturbances import DisturbanceConfig, disturbance_rows, frame_parameters, initial_states, pole_powers
from .photodiodes import (
    EXACT_POISSON_BELOW,
    PhotodiodeConfig,
    box_muller,
    giles_terms,
    poisson_counts,
    poisson_from_normal,
)
from .sensor_model import BRUTE_FORCE_NODES, AberrationPool, SensorModel

if TYPE_CHECKING:  # the kernel itself never touches torch
    import torch

#: Frames of noise drawn ahead per environment.
NOISE_BLOCK_FRAMES = 64
#: Batches up to this size prepare a whole block's float64 noise terms at once.
PRECOMPUTE_MAX_ENVS = 16
#: Upper bound of a normalised photodiode signal in the observation (reached only when fewer
#: than about ten photoelectrons are expected per frame, where read noise dominates).
SIGNAL_HIGH = 2.0
#: Uniforms per chunk of the Box-Muller transform (about 360 kB of float32, in cache).
_CHUNK_VALUES = 90_000
#: Smallest half-span used in ``sin(h) / h`` (its value there is 1 to double precision).
_TINY_HALF_SPAN = 1e-12
#: Residual phase ``pi r / lambda`` beyond which the loop has lost lock (``|r| > lambda / 2``).
_HALF_PI = 0.5 * math.pi


@dataclass(frozen=True)
class Settings:
    """What the kernel needs that is fixed for its lifetime (validated by the environments)."""

    actuator: ActuatorConfig
    photodiodes: PhotodiodeConfig
    frame_rate_hz: float
    aberration_rms_waves: float
    aberration_pool_size: int
    aberration_pool_seed: int
    brute_force: bool
    observe_command: bool
    terminate_on_loss_of_lock: bool


@functools.cache
def libm_matches_numpy() -> bool:
    """Whether ``math.cos``/``math.sin`` equal ``np.cos``/``np.sin`` bit for bit on this machine
    (numpy builds with their own vectorised float64 sine and cosine may differ by an ulp); where
    they do not, :meth:`PistonKernel.step_one` takes the batched path to stay bit-identical."""
    x = np.random.default_rng(0).uniform(-8.0, 8.0, 4096)
    x[:8] = (0.0, -0.0, 1e-300, -1e-300, 0.5 * math.pi, math.pi, 1e-12, -7.9)
    cos, sin = np.cos(x), np.sin(x)
    return all(math.cos(v) == c and math.sin(v) == s for v, c, s in zip(x.tolist(), cos.tolist(), sin.tolist(),
                                                                       strict=True))


def _clip(x: np.ndarray, low: float, high: float) -> np.ndarray:
    """``x`` limited to ``[low, high]``, in place."""
    np.minimum(x, high, out=x)
    return np.maximum(x, low, out=x)


class PistonKernel:
    """State and transition of ``n`` co-phasing loops.

    Args:
        n: Number of environments.
        model: The sensor.
        settings: Fixed settings.
        rngs: One generator per environment (replace them with :meth:`set_generators`).

    The state of the last frame is read through properties (``(n,)`` arrays, valid until the next
    call): ``command_m``, ``mirror_m``, ``residual_m``, ``disturbance_m``, ``loss_of_lock``,
    ``counts_e`` (``(n, K)``) and ``steps``.

    Attributes:
        aberration_index: ``(n,)`` pool index of each episode's aberration (-1: fresh draw).
    """

    def __init__(self, n: int, model: SensorModel, settings: Settings, rngs: list[np.random.Generator]) -> None:
        self.n = n
        self.model = model
        self.settings = settings
        s = settings
        act = s.actuator
        self.n_regions = k = model.n_regions
        self.obs_dim = k + (1 if s.observe_command else 0)
        self.wavelength_m = model.wavelength_m
        self._half_k = math.pi / self.wavelength_m  # phase per metre, halved (mid-phase, half-span, Strehl)
        self._frame_rate_hz = s.frame_rate_hz
        # Actuator constants.
        self._max_step_m = act.max_step_m
        self._stroke_m = act.stroke_limit_m
        self._dac_step_m = act.dac_step_m
        self._inv_dac_step = None if self._dac_step_m is None else 1.0 / self._dac_step_m
        self._lag_decay = act.lag_decay(s.frame_rate_hz)
        self._latency = act.latency_frames
        # Photodiode constants.
        pd = s.photodiodes
        self._qe = pd.quantum_efficiency
        self._dark_e = pd.dark_e_per_frame(s.frame_rate_hz)
        self._read_noise_e = pd.read_noise_e
        self._gain = pd.gain_e_per_dn
        self._inv_gain = 1.0 / pd.gain_e_per_dn
        self._max_dn = float(pd.max_dn)
        self._photon_noise = pd.photon_noise
        self._observe_command = s.observe_command
        self._terminate_on_loss = s.terminate_on_loss_of_lock
        # Aberrations.
        self._pool: AberrationPool | None = None
        if s.aberration_pool_size > 0 or s.aberration_rms_waves == 0:
            self._pool = model.pool(s.aberration_rms_waves, max(s.aberration_pool_size, 1), s.aberration_pool_seed)
        self._episode_aberrations: list[torch.Tensor | None] = [None] * n  # per env: brute force, rendering
        self.rngs = list(rngs)
        self._allocate()

    # ------------------------------------------------------------------ state
    def _allocate(self) -> None:
        n, k, b = self.n, self.n_regions, NOISE_BLOCK_FRAMES
        z = np.zeros
        self._command = z(n)
        self._mirror = z(n)
        self._residual = z(n)
        self._psi = z(n)  # residual phase pi r / lambda at the end of the last frame
        self._counts_e: np.ndarray | None = z((n, k))
        self._counts_one: list[float] = []  # step_one's counts, turned into counts_e when asked for
        self._lost = np.zeros(n, dtype=bool)
        # step_one's (command, mirror, residual, psi, lost), written to the arrays when they are next used.
        self._pending: tuple[float, float, float, float, bool] | None = None
        self._frames = 0  # step calls so far; an episode's steps are counted from its start
        self._episode_start = np.zeros(n, dtype=np.int64)
        self.aberration_index = np.full(n, -1, dtype=np.int64)
        self._queue = z((n, self._latency))  # drive signals on their way to the mirror (a ring)
        self._queue_slot = 0  # oldest entry, the one the mirror receives next
        # Per-episode sensor constants: mean_e = alpha + kb <cos phi> + kc <sin phi>, (kb, kc) = QE F (b, c).
        self.photon_flux = z(n)
        self._alpha = z((n, k))
        self._kb = z((n, k))
        self._kc = z((n, k))
        self._floor_e = np.zeros(n)  # lowest expected count of any photodiode over the episode
        self._all_bright = False  # every expected count >= EXACT_POISSON_BELOW: no exact draws
        self._obs_scale = np.ones((n, 1))  # DN -> normalised signal
        self._dn_clip = np.ones((n, 1))  # highest DN kept (ADC full scale or SIGNAL_HIGH)
        # Per-episode disturbance parameters (see disturbances.FrameParameters).
        self._p = {name: z(n) for name in ("walk_step", "turb_rms", "drive", "couple")}
        self._p["powers"] = np.ones((b, n))  # rho^1 .. rho^B of the turbulence pole (any in (0, 1] until a reset)
        self._p["vib_step"] = z((n, 0), dtype=np.complex128)
        self._vib_amp = z((n, 0))
        self._vib_rate = z((n, 0))
        self._vib_theta0 = z((n, 0))  # phase of each line at row 0 of the current block
        self._walk_end = z(n)  # states at the last row of the block (start of the next)
        self._turb_u_end = z(n)
        self._turb_v_end = z(n)
        # Noise blocks: per-env float32 uniforms, then in bulk normals in (frame, env, .) layout.
        # One generator call per environment fills its block with uniforms, which Box-Muller turns in
        # place into normal deviates: per frame the K photon deviates and the walk step (cosine half),
        # then K read-noise deviates and the turbulence drive (sine half), 2 (K + 1) adjacent values.
        self._dev = z((n, b, 2 * k + 2), dtype=np.float32)
        # Few environments: prepare the float64 noise terms of a whole block at once (fewer numpy
        # calls per step); many: per frame (cache-resident rows). The values are the same.
        self._precompute = n <= PRECOMPUTE_MAX_ENVS
        if self._precompute:
            self._w, self._t0, self._t1, self._t2, self._read_e = (z((b, n, k)) for _ in range(5))
        else:
            self._terms = (z((n, k)), z((n, k)), z((n, k)))
        self._dist = z((b, n))  # disturbance at the end of each frame
        self._row = b - 1
        self._block_valid = False
        # step_one's Python-float copies of the block's noise terms and of the episode's constants.
        self._py_block: tuple[list[list[float]], ...] | None = None
        self._py_episode: tuple[list[float], list[float], list[float], float, float] | None = None
        self._scalar_ok = False  # whether step_one may run on floats (else it takes the batched path)

    def set_generators(self, rngs: list[np.random.Generator]) -> None:
        """New generators (a seeded reset): the noise drawn ahead from the old ones is discarded."""
        if len(rngs) != self.n:
            raise ValueError(f"need {self.n} generators, got {len(rngs)}")
        self.rngs = list(rngs)
        self._block_valid = False

    def _next_row(self) -> int:
        """Advance to the next frame of noise, drawing a new block when the current one is spent."""
        self._row += 1
        if self._row == NOISE_BLOCK_FRAMES or not self._block_valid:
            self._refill()
            self._row = 0
        return self._row

    def _refill(self) -> None:
        k = self.n_regions
        for i, rng in enumerate(self.rngs):
            rng.random(out=self._dev[i], dtype=np.float32)  # (B, 2 (K + 1)) uniforms in [0, 1)
        envs = max(1, _CHUNK_VALUES // self._dev[0].size)  # environments per chunk: keep the work in cache
        for e0 in range(0, self.n, envs):
            dev = self._dev[e0:e0 + envs]
            box_muller(dev, out=(dev[..., :k + 1], dev[..., k + 1:]))  # in place
        if self._precompute:
            self._w[...] = self._dev[..., :k].transpose(1, 0, 2)  # (B, n, K)
            giles_terms(self._w, out=(self._t0, self._t1, self._t2))
            np.multiply(self._dev[..., k + 1:2 * k + 1].transpose(1, 0, 2), self._read_noise_e, out=self._read_e,
                        dtype=np.float64)
        # Continue every disturbance from the end of the previous block.
        self._vib_theta0 = np.remainder(self._vib_theta0 + self._vib_rate * NOISE_BLOCK_FRAMES, 2 * math.pi)
        self._propagate(slice(None), 0, self._walk_end, self._turb_u_end, self._turb_v_end)
        self._block_valid = True
        self._py_block = None

    def _frame_noise(self, row: int, idx: np.ndarray | None) -> tuple[np.ndarray, ...]:
        """Photon deviates of frame ``row``, their Giles terms and the read noise (electrons), each
        float64 ``(n or len(idx), K)``."""
        k = self.n_regions
        if self._precompute:
            if idx is None:
                return self._w[row], self._t0[row], self._t1[row], self._t2[row], self._read_e[row]
            return (self._w[row, idx], self._t0[row, idx], self._t1[row, idx], self._t2[row, idx],
                    self._read_e[row, idx])
        dev = self._dev[:, row] if idx is None else self._dev[idx, row]  # (., 2 (K + 1)) float32
        w = dev[:, :k].astype(np.float64)  # contiguous copies: the arithmetic below runs on flat arrays
        read = np.multiply(dev[:, k + 1:2 * k + 1], self._read_noise_e, dtype=np.float64)
        if not self._photon_noise:
            return w, w, w, w, read
        terms = giles_terms(w) if idx is not None else giles_terms(w, out=self._terms)  # reused: one frame
        return (w, *terms, read)

    def _propagate(self, idx: slice | np.ndarray, first: int, walk: np.ndarray, tu: np.ndarray,
                   tv: np.ndarray) -> None:
        """Fill disturbance rows ``first..B-1`` of environments ``idx`` by stepping from the
        given states (those of row ``first - 1``)."""
        b = NOISE_BLOCK_FRAMES
        if first >= b:
            return
        k = self.n_regions
        params = {name: arr[idx] for name, arr in self._p.items() if name != "powers"}
        params["powers"] = self._p["powers"][:, idx]  # (B, n): environments along the second axis
        dist, ends = disturbance_rows(
            params, self._vib_amp[idx], self._vib_theta0[idx], self._vib_rate[idx], walk, tu, tv,
            self._dev[idx, first:, k].T, self._dev[idx, first:, 2 * k + 1].T, first)
        self._dist[first:, idx] = dist
        self._walk_end[idx], self._turb_u_end[idx], self._turb_v_end[idx] = ends

    # ------------------------------------------------------------------ reset
    def reset(self, idx: np.ndarray | None, scenario: DisturbanceConfig, photon_flux: float,
              advance: bool = True) -> np.ndarray:
        """Start new episodes for environments ``idx`` (None: all) and return their first
        observations ``(len(idx), obs_dim)``.

        Args:
            idx: Environments to reset.
            scenario: Their disturbance.
            photon_flux: Their photons per frame entering the network.
            advance: Consume a frame of noise first (False when :meth:`step` already did).
        """
        self._publish()
        row = self._next_row() if advance else self._row
        if idx is None:
            idx = np.arange(self.n)
        fp = frame_parameters(scenario, self._frame_rate_hz, NOISE_BLOCK_FRAMES)
        n_lines = len(fp.vib_amp_m)
        self._ensure_lines(n_lines)
        m = idx.size
        # Episode draws, environment by environment from its own generator.
        uni = np.empty((m, 3 + n_lines))
        nrm = np.empty((m, 2))
        fresh_seeds = []
        for j, i in enumerate(idx):
            rng = self.rngs[i]
            uni[j] = rng.random(3 + n_lines)  # static, walk start, aberration pick, line phases
            nrm[j] = rng.standard_normal(2)  # turbulence filter states
            if self._pool is None:
                fresh_seeds.append(int(rng.integers(2**62)))
        # Disturbance parameters and initial states.
        p = self._p
        p["walk_step"][idx] = fp.walk_step_m
        p["turb_rms"][idx] = fp.turb_rms_m
        p["powers"][:, idx] = pole_powers(np.full(m, fp.turb_rho), NOISE_BLOCK_FRAMES)
        p["drive"][idx] = fp.turb_drive_gain
        p["couple"][idx] = fp.turb_couple_gain
        self._vib_amp[idx] = 0.0
        self._vib_rate[idx] = 0.0
        self._vib_amp[idx, :n_lines] = fp.vib_amp_m
        self._vib_rate[idx, :n_lines] = fp.vib_rad_per_frame
        self._p["vib_step"][idx] = np.exp(1j * self._vib_rate[idx])
        walk0, phases, tu0, tv0, d0 = initial_states(fp, uni[:, [0, 1, *range(3, 3 + n_lines)]], nrm)
        self._vib_theta0[idx] = 0.0
        self._vib_theta0[idx, :n_lines] = phases - self._vib_rate[idx, :n_lines] * row  # phase at row 0
        self._dist[row, idx] = d0
        self._walk_end[idx], self._turb_u_end[idx], self._turb_v_end[idx] = walk0, tu0, tv0
        self._propagate(idx, row + 1, walk0, tu0, tv0)
        # Sensor constants of the episode.
        if self._pool is not None:
            pick = np.minimum((uni[:, 2] * self._pool.size).astype(np.int64), self._pool.size - 1)
            a, b, c = self._pool.a[pick], self._pool.b[pick], self._pool.c[pick]
            self.aberration_index[idx] = pick
            for j, i in enumerate(idx):
                ab = self._pool.aberrations_m
                self._episode_aberrations[i] = None if ab is None else ab[pick[j]:pick[j] + 1]
        else:
            fresh = self.model.fresh(self.settings.aberration_rms_waves, fresh_seeds)
            a, b, c = fresh.a, fresh.b, fresh.c
            self.aberration_index[idx] = -1
            for j, i in enumerate(idx):
                ab = fresh.aberrations_m
                self._episode_aberrations[i] = None if ab is None else ab[j:j + 1]
        electrons = self._qe * photon_flux  # photoelectrons per frame if all the light were detected
        self.photon_flux[idx] = photon_flux
        self._alpha[idx] = electrons * a + self._dark_e
        self._kb[idx] = electrons * b
        self._kc[idx] = electrons * c
        self._floor_e[idx] = (self._alpha[idx] - np.hypot(self._kb[idx], self._kc[idx])).min(axis=1)
        self._all_bright = bool(self._floor_e.min() >= EXACT_POISSON_BELOW) and not self.settings.brute_force
        self._py_episode = None
        self._scalar_ok = (self.n == 1 and not self.settings.brute_force
                           and (self._all_bright or not self._photon_noise) and libm_matches_numpy())
        scale = self._gain / max(electrons, 1.0)  # normalise by the expected total (at least 1 e-)
        self._obs_scale[idx] = scale
        self._dn_clip[idx] = min(self._max_dn, SIGNAL_HIGH / scale * (1 - 1e-12))
        # Plant at rest, residual = disturbance.
        self._command[idx] = 0.0
        self._mirror[idx] = 0.0
        self._queue[idx] = 0.0
        self._episode_start[idx] = self._frames
        r0 = self._dist[row, idx]
        psi0 = r0 * self._half_k
        self._residual[idx] = r0
        self._psi[idx] = psi0
        # First exposure: the piston held at r0 for the frame.
        mean = self._exposure(psi0, psi0, idx)
        obs = self._read(mean, row, idx, np.zeros(m))
        self._lost[idx] = np.abs(psi0) > _HALF_PI
        return obs

    def _ensure_lines(self, n_lines: int) -> None:
        extra = n_lines - self._vib_amp.shape[1]
        if extra > 0:
            pad = np.zeros((self.n, extra))
            self._vib_amp = np.concatenate([self._vib_amp, pad], axis=1)
            self._vib_rate = np.concatenate([self._vib_rate, pad], axis=1)
            self._vib_theta0 = np.concatenate([self._vib_theta0, pad], axis=1)
            self._p["vib_step"] = np.concatenate([self._p["vib_step"], pad + 1], axis=1)

    # ------------------------------------------------------------------ step
    def step(self, action: np.ndarray, reset_idx: np.ndarray | None = None,
             scenario: DisturbanceConfig | None = None, photon_flux: float | None = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance every environment one frame; environments ``reset_idx`` start a new episode
        (with ``scenario`` and ``photon_flux``) instead.

        Args:
            action: ``(n,)`` float64 actions, already finite and clipped to ``[-1, 1]``.
            reset_idx: Environments to reset instead of stepping (their action is ignored).

        Returns:
            Observations ``(n, obs_dim)`` float32, rewards ``(n,)`` float64 and terminations
            ``(n,)`` bool (all three new arrays).
        """
        row = self._next_row()
        self._publish()
        command, mirror, psi0, disturbance = self._command, self._mirror, self._psi, self._dist[row]
        # 1. Actuator.
        command = _clip(command + action * self._max_step_m, -self._stroke_m, self._stroke_m)
        drive = command if self._inv_dac_step is None else np.rint(command * self._inv_dac_step) * self._dac_step_m
        if self._latency:
            slot = self._queue_slot
            self._queue_slot = (slot + 1) % self._latency
            drive, self._queue[:, slot] = self._queue[:, slot].copy(), drive  # the oldest entry leaves
        if self._lag_decay != 0.0:
            mirror = drive + (mirror - drive) * self._lag_decay
        else:
            mirror = drive
        # 2. Disturbance and residual at the end of the frame.
        residual = disturbance - mirror
        psi = residual * self._half_k
        # 3-4. Exposure and photodiodes.
        mean = self._exposure(psi0, psi, None)
        obs = self._read(mean, row, None, action)
        # 5. Reward and loss of lock.
        strehl = np.cos(psi)
        reward = strehl * strehl
        lost = np.abs(psi) > _HALF_PI
        self._command, self._mirror, self._residual, self._psi, self._lost = command, mirror, residual, psi, lost
        self._frames += 1
        terminated = lost.copy() if self._terminate_on_loss else np.zeros(self.n, bool)
        if reset_idx is not None and reset_idx.size:
            # The first frame of a new episode replaces the step of these environments.
            obs[reset_idx] = self.reset(reset_idx, scenario, photon_flux, advance=False)
            reward[reset_idx] = 0.0
            terminated[reset_idx] = False
        return obs, reward, terminated

    def step_one(self, action: float) -> tuple[np.ndarray, float, bool, tuple[float, float, float, float, list, bool]]:
        """:meth:`step` of the only environment (``n = 1``) on Python floats, bit for bit the same.

        Each line below is the operation of :meth:`step`, :meth:`_exposure`, :meth:`_read` and
        :func:`~phasing_env.photodiodes.poisson_from_normal` in the same order; while an episode
        has dim light with photon noise (exact Poisson draws) or ``brute_force`` is set, this
        calls :meth:`step` instead.

        Args:
            action: The action, already finite and clipped to ``[-1, 1]``.

        Returns:
            The observation ``(obs_dim,)`` float32 (a new array), the reward, the termination, and
            the frame's residual, disturbance, mirror position, command (metres), photoelectron
            counts (a list of ``K``) and loss of lock.
        """
        if not self._scalar_ok:
            obs, reward, terminated = self.step(np.array([action]))
            frame = (self.residual_m.item(0), self.disturbance_m.item(0), self.mirror_m.item(0), self.command_m.item(0),
                     self.counts_e[0].tolist(), self.loss_of_lock.item(0))
            return obs[0], reward.item(0), terminated.item(0), frame
        row = self._row + 1
        if row == NOISE_BLOCK_FRAMES or not self._block_valid:
            row = self._next_row()
        else:
            self._row = row
        alpha, kb, kc, dn_clip, scale = self._py_episode or self._scalar_episode()
        # 1. Actuator.
        state = self._pending
        command, mirror, _, psi0, _ = (state if state is not None else
                                       (self._command.item(0), self._mirror.item(0), 0.0, self._psi.item(0), False))
        command = max(min(command + action * self._max_step_m, self._stroke_m), -self._stroke_m)
        if self._inv_dac_step is None:
            drive = command
        else:  # np.rint keeps the sign of a zero, Python's round does not
            level = round(command * self._inv_dac_step)
            drive = level * self._dac_step_m if level else math.copysign(0.0, command)
        if self._latency:
            slot = self._queue_slot
            self._queue_slot = (slot + 1) % self._latency
            drive, self._queue[0, slot] = self._queue.item(0, slot), drive
        mirror = drive + (mirror - drive) * self._lag_decay if self._lag_decay != 0.0 else drive
        # 2. Disturbance and residual at the end of the frame.
        disturbance = self._dist.item(row, 0)
        residual = disturbance - mirror
        psi = residual * self._half_k
        # 3. Exposure: the frame average of exp(i phi).
        half = max(abs(psi - psi0), _TINY_HALF_SPAN)
        sinc = math.sin(half) / half
        fr = math.cos(psi + psi0) * sinc
        fi = math.sin(psi + psi0) * sinc
        # 4. Photodiodes: expected count, Poisson (Giles's expansion), read noise, ADC.
        counts = []
        obs = []
        sqrt, floor, inv_gain = math.sqrt, math.floor, self._inv_gain
        block = self._py_block or self._scalar_block()
        terms = zip(alpha, kb, kc, block[0][row], block[1][row], block[2][row], block[3][row], block[4][row],
                    strict=True)
        if self._photon_noise and self._read_noise_e and inv_gain == 1.0:  # the default photodiodes
            for al, b, c, wk, s0, s1, s2, re in terms:
                mean = b * fr + al + c * fi
                root = sqrt(mean)
                n_e = floor((((s2 / root + s1) / root + s0) + mean) + root * wk)
                if n_e < 0:
                    n_e = 0
                counts.append(n_e)
                dn = round(n_e + re)
                obs.append((0 if dn < 0 else dn_clip if dn > dn_clip else dn) * scale)
        else:
            for al, b, c, wk, s0, s1, s2, re in terms:
                n_e = mean = b * fr + al + c * fi
                if self._photon_noise:
                    root = sqrt(mean)
                    n_e = floor((((s2 / root + s1) / root + s0) + mean) + root * wk)
                    if n_e < 0:
                        n_e = 0
                counts.append(n_e)
                electrons = n_e + re if self._read_noise_e else n_e
                dn = round(electrons * inv_gain if inv_gain != 1.0 else electrons)
                obs.append((0 if dn < 0 else dn_clip if dn > dn_clip else dn) * scale)
        if self._observe_command:
            obs.append(action)
        # 5. Reward and loss of lock.
        strehl = math.cos(psi)
        lost = abs(psi) > _HALF_PI
        self._pending = (command, mirror, residual, psi, lost)
        self._counts_e, self._counts_one = None, counts
        self._frames += 1
        return (np.array(obs, dtype=np.float32), strehl * strehl, lost and self._terminate_on_loss,
                (residual, disturbance, mirror, command, counts, lost))

    def _scalar_block(self) -> tuple[list[list[float]], ...]:
        """The block's float64 noise terms of environment 0 as lists of rows (for :meth:`step_one`)."""
        self._py_block = tuple(part[:, 0].tolist() for part in (self._w, self._t0, self._t1, self._t2, self._read_e))
        return self._py_block

    def _scalar_episode(self) -> tuple[list[float], list[float], list[float], float, float]:
        """The episode's sensor and ADC constants of environment 0 as floats (for :meth:`step_one`)."""
        self._py_episode = (self._alpha[0].tolist(), self._kb[0].tolist(), self._kc[0].tolist(),
                            self._dn_clip.item(0), self._obs_scale.item(0))
        return self._py_episode

    def _publish(self) -> None:
        """Write step_one's pending state into the state arrays."""
        if self._pending is not None:
            self._command[0], self._mirror[0], self._residual[0], self._psi[0], self._lost[0] = self._pending
            self._pending = None

    @property
    def command_m(self) -> np.ndarray:
        """``(n,)`` commanded position after the stroke clip (valid until the next call)."""
        self._publish()
        return self._command

    @property
    def mirror_m(self) -> np.ndarray:
        """``(n,)`` mirror position at the end of the last frame (valid until the next call)."""
        self._publish()
        return self._mirror

    @property
    def residual_m(self) -> np.ndarray:
        """``(n,)`` true residual at the end of the last frame (valid until the next call)."""
        self._publish()
        return self._residual

    @property
    def loss_of_lock(self) -> np.ndarray:
        """``(n,)`` whether ``|residual| > lambda / 2`` at the end of the last frame."""
        self._publish()
        return self._lost

    @property
    def counts_e(self) -> np.ndarray:
        """``(n, K)`` photoelectrons of the last frame, before read noise (valid until the next call)."""
        if self._counts_e is None:
            self._counts_e = np.array([self._counts_one], dtype=np.float64)
        return self._counts_e

    @property
    def steps(self) -> np.ndarray:
        """``(n,)`` steps since each environment's reset (a new array)."""
        return self._frames - self._episode_start

    @property
    def disturbance_m(self) -> np.ndarray:
        """``(n,)`` disturbance at the end of the last frame (a view, valid until the next call)."""
        return self._dist[self._row]

    def _exposure(self, psi0: np.ndarray, psi1: np.ndarray, idx: np.ndarray | None) -> np.ndarray:
        """Expected photoelectrons ``(n, K)`` of a frame whose residual phase ``pi r / lambda``
        goes from ``psi0`` to ``psi1`` (mid-frame phase ``psi0 + psi1``, half-span ``psi1 - psi0``)."""
        if self.settings.brute_force:
            return self._exposure_brute_force(psi0 / self._half_k, psi1 / self._half_k, idx)
        half = np.maximum(np.abs(psi1 - psi0), _TINY_HALF_SPAN)
        sinc = np.sin(half) / half
        fr = (np.cos(psi1 + psi0) * sinc)[:, None]  # <cos phi>, <sin phi> over the frame
        fi = (np.sin(psi1 + psi0) * sinc)[:, None]
        if idx is None:
            alpha, kb, kc = self._alpha, self._kb, self._kc
        else:
            alpha, kb, kc = self._alpha[idx], self._kb[idx], self._kc[idx]
        mean = kb * fr
        mean += alpha
        mean += kc * fi
        return mean

    def _exposure_brute_force(self, r0: np.ndarray, r1: np.ndarray, idx: np.ndarray | None) -> np.ndarray:
        """Same as the fast path, by propagating the field at Gauss-Legendre nodes of the frame."""
        idx = np.arange(self.n) if idx is None else idx
        x, w = np.polynomial.legendre.leggauss(BRUTE_FORCE_NODES)
        nodes = 0.5 * (r0 + r1)[:, None] + 0.5 * (r1 - r0)[:, None] * x[None, :]  # (k_env, Q) metres
        aberr = [self._episode_aberrations[i] for i in idx]
        energies = self.model.brute_force_energies(nodes, aberr)  # (k_env, Q, K)
        frame_mean = np.einsum("q,nqk->nk", 0.5 * w, energies)
        flux = self.photon_flux[idx][:, None]
        return self._qe * flux * frame_mean + self._dark_e

    def _read(self, mean: np.ndarray, row: int, idx: np.ndarray | None, action: np.ndarray) -> np.ndarray:
        """Read the photodiodes of frame ``row``: counts, read noise, ADC -> normalised observations."""
        w, t0, t1, t2, read = self._frame_noise(row, idx)
        if not self._photon_noise:
            counts = mean
        elif self._all_bright:
            counts = poisson_from_normal(mean, w, t0, t1, t2)
        else:
            counts = poisson_counts(mean, w, t0, t1, t2)
        electrons = counts + read if self._read_noise_e else counts
        if idx is None:
            dn_clip, obs_scale = self._dn_clip, self._obs_scale
        else:
            dn_clip, obs_scale = self._dn_clip[idx], self._obs_scale[idx]
        dn = np.rint(electrons * self._inv_gain if self._inv_gain != 1.0 else electrons)
        np.maximum(dn, 0.0, out=dn)
        np.minimum(dn, dn_clip, out=dn)
        obs = np.empty((dn.shape[0], self.obs_dim), dtype=np.float32)
        np.multiply(dn, obs_scale, out=obs[:, :self.n_regions])
        if self.settings.observe_command:
            obs[:, self.n_regions] = action
        if idx is None:
            self._counts_e = counts
        else:
            self.counts_e[idx] = counts
        return obs

    # ------------------------------------------------------------------ queries
    def episode_aberrations(self, i: int) -> torch.Tensor | None:
        """Zernike coefficients ``(1, 2, n_modes)`` (metres, torch) of environment ``i``'s episode, or None."""
        return self._episode_aberrations[i]
