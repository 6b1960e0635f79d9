"""The batched transition kernel of ``n`` independent co-phasing loops (numpy only).

:class:`~phasing_env.piston_env.PistonEnv` runs it with ``n = 1`` and
:class:`~phasing_env.vector_env.PistonVectorEnv` with ``n = num_envs``: the physics exists once.

One frame, in order (``T = 1 / frame_rate_hz``):

1. actuator (:func:`phasing_env.actuator.advance`): increment, stroke clip, DAC, latency queue,
   first-order lag;
2. disturbance (:class:`phasing_env.disturbances.DisturbanceBlock`, one state object per kind) at
   the end of the frame; residual ``r = disturbance - mirror``;
3. exposure (:mod:`phasing_env.exposure`): the residual moves linearly from ``r0`` to ``r1`` over
   the frame, and the expected count is ``a_k + sinc(h) (b_k cos phi_m + c_k sin phi_m)`` in closed
   form (times the photoelectrons, plus dark current); an environment with a fast vibration line
   integrates it at sub-frame nodes instead, one in a flux drop-out dims its light, and one with
   image motion takes the frame's ``a, b, c`` from its image positions
   (:class:`odnn.image_motion.ImageMotionResponse`; the position at the end of the frame);
4. photodiodes (:mod:`phasing_env.photodiodes`): Poisson counts, read noise, ADC
   (:func:`~phasing_env.photodiodes.read_out`);
5. reward ``cos^2(pi r1 / lambda)``; loss of lock when ``|r1| > lambda / 2``.

A two-wavelength sensor (``sensor="dual"``) reads ``2 K`` photodiodes: each band's ``K`` get its share
of the light (``flux_split``) and see the frame's fringe at the band's own phase (the loop's phase times
``lambda_design / lambda_band``, ``band_phase``), in the same closed form; the constants ``alpha, kb, kc``
are ``(n, 2 K)``.

Random streams: every environment has its own ``numpy.random.Generator``, whose per-frame noise is
drawn ahead in blocks of ``NOISE_BLOCK_FRAMES`` frames (:class:`~phasing_env.photodiodes.NoiseBlock`);
the disturbance of the block is computed at the same time (it does not depend on the actions).
Each ``step`` or ``reset`` consumes one frame of every environment's block; episode draws at reset
(offsets, phases, aberration pick) come from the generator directly. An environment's draws
therefore depend only on its seed and the calls it sees: ``n`` single environments and one batch
of ``n``, seeded alike, produce identical trajectories (every operation is elementwise or runs
along one environment's own column; no BLAS product, whose rounding depends on the batch size).

Speed: a batch steps with a few dozen array operations whatever ``n``, and batches of up to
``PRECOMPUTE_MAX_ENVS`` prepare a whole block's float64 noise terms at once. A single environment
(:meth:`ScalarPath.step <phasing_env.scalar_step.ScalarPath.step>`, used by
:class:`~phasing_env.piston_env.PistonEnv`) runs the same
frame on Python floats instead (:mod:`phasing_env.scalar_step`, whose contract is a bit-for-bit
equivalence test against the batched path).

Array layout: per-environment scalars are ``(n,)`` float64; photodiode arrays are ``(n, K)``;
the normal deviates of a block are ``(n, NOISE_BLOCK_FRAMES, 2 (K + 1))`` float32 (as drawn,
one environment after the other); the disturbance and prepared float64 terms are
``(NOISE_BLOCK_FRAMES, n, ...)``, one row per frame.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from . import actuator
from .config import NOISE_BLOCK_FRAMES, EnvConfig
from .disturbances import DisturbanceBlock, DisturbanceConfig, FrameParameters, frame_parameters
from .exposure import SUBFRAME_TIMES, SUBFRAME_WEIGHTS, fringe_average, fringe_average_nodes
from .photodiodes import EXACT_POISSON_BELOW, NoiseBlock, poisson_counts, poisson_from_normal, read_out
from .scalar_step import ScalarPath
from .sensor_model import AberrationPool, SensorModel

Index = slice | np.ndarray

if TYPE_CHECKING:  # the kernel itself never touches torch
    import torch

    from odnn.image_motion import ImageMotionResponse
    from odnn.perturbation import Perturbation

#: Batches up to this size prepare a whole block's float64 noise terms at once.
PRECOMPUTE_MAX_ENVS = 16
#: Upper bound of a normalised photodiode signal in the observation (reached only when fewer
#: than about ten photoelectrons are expected per frame, where read noise dominates).
SIGNAL_HIGH = 2.0
#: Residual phase ``pi r / lambda`` beyond which the loop has lost lock (``|r| > lambda / 2``).
HALF_PI = 0.5 * math.pi


class PistonKernel:
    """State and transition of ``n`` co-phasing loops.

    Args:
        n: Number of environments.
        model: The sensor.
        config: The environment's configuration.
        rngs: One generator per environment (replace them with :meth:`set_generators`).

    The state of the last frame is read through properties (``(n,)`` arrays, valid until the next
    call): ``command_m``, ``mirror_m``, ``residual_m``, ``disturbance_m``, ``loss_of_lock``,
    ``saturated``, ``stroke_limited``, ``counts_e`` (``(n, K)``) and ``steps``.

    Attributes:
        aberration_index: ``(n,)`` pool index of each episode's aberration (-1: fresh draw).
        photon_flux: ``(n,)`` photons per frame of each episode.
    """

    def __init__(self, n: int, model: SensorModel, config: EnvConfig, rngs: list[np.random.Generator]) -> None:
        self._random_errors = config.sensor_errors is not None and config.sensor_errors.is_random
        self.n = n
        self.model = model
        self.config = s = config
        self.n_regions = k = model.n_readings  # photodiodes read per frame (B K: every band's regions)
        self.obs_dim = k + (1 if s.observe_command else 0)
        # a two-wavelength sensor: the light each photodiode gets (its band's share, (B K,)) and each env's
        # phase scale per band ((n, B): the band's piston phase per design-band phase, detuning included)
        self.band_light: np.ndarray | None = None
        self.band_phase: np.ndarray | None = None
        if model.bands > 1:
            self.band_light = np.repeat(s.light_fractions(model.bands), model.n_regions)
            self.band_phase = np.repeat(model.band_phase_scale[None], n, axis=0)
        self.wavelength_m = model.wavelength_m
        self.half_k = math.pi / self.wavelength_m  # phase per metre, halved (mid-phase, half-span, Strehl)
        self.act = s.actuator.constants(s.frame_rate_hz)
        self.photodiodes = pd = s.photodiodes
        self.dark_e = pd.dark_e_per_frame(s.frame_rate_hz)
        self.pool: AberrationPool | None = None
        if s.aberration_pool_size > 0 or (s.aberration_rms_waves == 0 and not self._random_errors):
            # without aberrations, realisations differ only by drawn sensor errors: one is the design's or fixed
            size = 1 if s.aberration_rms_waves == 0 and not self._random_errors else max(s.aberration_pool_size, 1)
            self.pool = model.pool(s.aberration_rms_waves, size, s.aberration_pool_seed, s.sensor_errors)
        self._episode_aberrations: list[torch.Tensor | None] = [None] * n  # per env: brute force, rendering
        self._episode_benches: list[Perturbation | None] = [None] * n  # the true sensor's bench states
        self._episode_scenarios: list[DisturbanceConfig | None] = [None] * n  # with ranges: the drawn ones
        self._episode_configurations: list[DisturbanceConfig | None] = [None] * n  # as the reset gave them
        # design over light wavelength per env (the phase the sensor sees), None while all are the design's
        self.phase_scale = (np.ones(n) if s.sensor_errors is not None and s.sensor_errors.detuned
                            and model.bands == 1 else None)
        self.rngs = list(rngs)
        self._episodes_restart = True  # (placeholder generators until the first, seeded reset)
        z = np.zeros
        self._command, self._mirror, self._residual = z(n), z(n), z(n)
        self.psi = z(n)  # residual phase pi r / lambda at the end of the last frame
        self._counts_e: np.ndarray | None = z((n, k))
        self._lost = np.zeros(n, dtype=bool)
        self._saturated = np.zeros(n, dtype=bool)
        self.frames = 0  # step calls so far; an episode's steps are counted from its start
        self._episode_start = np.zeros(n, dtype=np.int64)
        self.aberration_index = np.full(n, -1, dtype=np.int64)
        self.queue = z((n, self.act.latency))  # drive signals on their way to the mirror (a ring)
        self.queue_slot = 0  # oldest entry, the one the mirror receives next
        # Per-episode sensor constants: mean_e = alpha + kb <cos phi> + kc <sin phi>, (kb, kc) = QE F (b, c).
        self.photon_flux = z(n)
        self.alpha, self.kb, self.kc = z((n, k)), z((n, k)), z((n, k))
        self.second_e = z((n, k))  # the second sub-aperture's part of alpha (without dark): what blocking it removes
        # per env: fast vibration lines (exposure at sub-frame nodes), drop-outs possible (dimmed light)
        self._fast, self._dim = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        self._any_fast = self._any_dim = False
        # per env: image motion (the response follows the images frame by frame), its calibrated radius
        self._moving = np.zeros(n, dtype=bool)
        self._any_moving = False
        self._motion_radius = np.zeros(n)
        self._motion: dict[float, ImageMotionResponse] = {}  # tables per calibrated radius
        self._floor_e = np.zeros(n)  # lowest expected count of any photodiode over the episode
        self._all_bright = False  # every expected count >= EXACT_POISSON_BELOW: no exact draws
        self.obs_scale = np.ones((n, 1))  # DN -> normalised signal
        self.dn_clip = np.ones((n, 1))  # highest DN kept (ADC full scale or SIGNAL_HIGH)
        self.noise = NoiseBlock(n, k, NOISE_BLOCK_FRAMES, pd.read_noise_e, n <= PRECOMPUTE_MAX_ENVS)
        self.disturbance = DisturbanceBlock(n, NOISE_BLOCK_FRAMES)
        self.row = NOISE_BLOCK_FRAMES - 1
        self.block_valid = False
        self.scalar = ScalarPath(self)

    # ------------------------------------------------------------------ noise and disturbance
    def set_generators(self, rngs: list[np.random.Generator]) -> None:
        """New generators (a seeded reset): the noise drawn ahead from the old ones is discarded."""
        if len(rngs) != self.n:
            raise ValueError(f"need {self.n} generators, got {len(rngs)}")
        self.rngs = list(rngs)
        self.block_valid = False
        # Every environment starts a new episode now: the block drawn next must not also draw the old
        # episodes' wander and event draws from the new generators (a seeded episode would then
        # depend on what the previous episode was).
        self._episodes_restart = True

    def next_row(self) -> int:
        """Advance to the next frame of noise, drawing a new block when the current one is spent."""
        self.row += 1
        if self.row == NOISE_BLOCK_FRAMES or not self.block_valid:
            self.noise.refill(self.rngs)
            # Continue every disturbance from the end of the previous block.
            self.disturbance.next_block(self.noise.walk_normals(slice(None), 0),
                                        self.noise.turbulence_normals(slice(None), 0),
                                        None if self._episodes_restart else self.rngs)
            self._episodes_restart = False
            self.block_valid = True
            self.scalar.block_changed()
            self.row = 0
        return self.row

    # ------------------------------------------------------------------ reset
    def reset(self, idx: np.ndarray | None, scenario: DisturbanceConfig, photon_flux: float,
              advance: bool = True) -> np.ndarray:
        """Start new episodes for environments ``idx`` (None: all) and return their first
        observations ``(len(idx), obs_dim)``.

        Args:
            idx: Environments to reset.
            scenario: Their disturbance.
            photon_flux: Their photons per frame entering the network; None draws each episode's
                log-uniformly from the configuration's ``photon_flux_range`` (the last draw of the
                episode).
            advance: Consume a frame of noise first (False when :meth:`step` already did).
        """
        self.scalar.publish()
        row = self.next_row() if advance else self.row
        idx = np.arange(self.n) if idx is None else idx
        fp = frame_parameters(scenario, self.config.frame_rate_hz, NOISE_BLOCK_FRAMES)
        n_lines = len(fp.vib_amp_m)
        m = idx.size
        # Episode draws, environment by environment from its own generator.
        uni, nrm, fresh_seeds = np.empty((m, 3 + n_lines)), np.empty((m, 2)), []
        drawn = np.empty((m, len(scenario.ranges)))
        for j, i in enumerate(idx):
            rng = self.rngs[i]
            if scenario.ranges:  # the episode's parameters first (scenarios without ranges draw as before)
                drawn[j] = rng.random(len(scenario.ranges))
            uni[j] = rng.random(3 + n_lines)  # static, walk start, aberration pick, line phases
            nrm[j] = rng.standard_normal(2)  # turbulence filter states
            if self.pool is None:
                fresh_seeds.append(int(rng.integers(2**62)))
        # the seeing's history (drawn after the other episode draws, so scenarios without it draw as before)
        seeing_nrm = (np.stack([self.rngs[i].standard_normal(fp.seeing.order) for i in idx])
                      if fp.seeing is not None else None)
        if photon_flux is None:  # domain randomisation of the light, after every other draw
            low, high = self.config.photon_flux_range
            flux = low * (high / low) ** np.array([self.rngs[i].random() for i in idx])
        else:
            flux = np.full(m, float(photon_flux))
        cols = [0, 1, *range(3, 3 + n_lines)]
        if scenario.ranges:
            episodes = [scenario.drawn(u) for u in drawn]
            fps = [frame_parameters(c, self.config.frame_rate_hz, NOISE_BLOCK_FRAMES) for c in episodes]
            d0 = np.concatenate([
                self.disturbance.start(idx[j:j + 1], fps[j], uni[j:j + 1, cols], nrm[j:j + 1], row,
                                       None if seeing_nrm is None else seeing_nrm[j:j + 1], self.rngs)
                for j in range(m)])
        else:
            episodes, fps = [scenario] * m, [fp]
            d0 = self.disturbance.start(idx, fp, uni[:, cols], nrm, row, seeing_nrm, self.rngs)
        for j, i in enumerate(idx):
            self._episode_scenarios[i] = episodes[j]
            self._episode_configurations[i] = scenario
        self.disturbance.fill(idx, row + 1, self.noise.walk_normals(idx, row + 1),
                              self.noise.turbulence_normals(idx, row + 1))
        blocks_one = any(f.events is not None and f.events.dropout_one_aperture and f.events.dropout_probability > 0
                         for f in fps)
        if blocks_one and self.config.brute_force:
            raise ValueError("brute_force=True does not model a blocked sub-aperture (dropout_aperture='one'); use "
                             "dropout_aperture='both' or the fast path")
        self._start_sensor(idx, uni[:, 2], fresh_seeds, flux, blocks_one, fps)
        self._move_images(idx, row)
        # Plant at rest, residual = disturbance.
        self._command[idx] = self._mirror[idx] = self.queue[idx] = 0.0
        self._episode_start[idx] = self.frames
        self._residual[idx] = d0
        self.psi[idx] = psi0 = d0 * self.half_k
        # First exposure: the piston held at r0 for the frame.
        obs = self._read(self._exposure(psi0, psi0, idx, row, held=True), row, idx, np.zeros(m))
        self._lost[idx] = np.abs(psi0) > HALF_PI
        return obs

    def _start_sensor(self, idx: np.ndarray, pick_uniform: np.ndarray, fresh_seeds: list[int],
                      photon_flux: np.ndarray, blocks_one: bool, fps: list[FrameParameters]) -> None:
        """The episodes' aberrations, expected-count constants (with still images) and ADC scaling."""
        if self.pool is not None:
            rows = np.minimum((pick_uniform * self.pool.size).astype(np.int64), self.pool.size - 1)
            drawn = self.pool
            self.aberration_index[idx] = rows
        else:
            drawn = self.model.fresh(self.config.aberration_rms_waves, fresh_seeds, self.config.sensor_errors)
            rows = np.arange(idx.size)
            self.aberration_index[idx] = -1
        r, ab, benches = drawn.response.rows(rows), drawn.aberrations_m, drawn.perturbations
        for j, i in enumerate(idx):
            self._episode_aberrations[i] = None if ab is None else ab[rows[j]:rows[j] + 1]
            self._episode_benches[i] = None if benches is None else benches[rows[j]]
        if self.phase_scale is not None:
            self.phase_scale[idx] = 1.0 if drawn.phase_scale is None else drawn.phase_scale[rows]
        if self.band_phase is not None:
            self.band_phase[idx] = self.model.band_phase_scale if drawn.phase_scale is None else drawn.phase_scale[rows]
        pd = self.photodiodes
        electrons = pd.quantum_efficiency * photon_flux  # (m,) photoelectrons per frame if all the light were detected
        self.photon_flux[idx] = photon_flux
        e = electrons[:, None] if self.band_light is None else electrons[:, None] * self.band_light
        self.alpha[idx] = e * r.a + self.dark_e
        self.kb[idx] = e * r.b
        self.kc[idx] = e * r.c
        if drawn.a_second is not None:
            self.second_e[idx] = e * drawn.a_second[rows]
        elif blocks_one:
            self.second_e[idx] = e * self.model.nominal_second
        self._floor_e[idx] = (self.alpha[idx] - np.hypot(self.kb[idx], self.kc[idx])).min(axis=1)
        events, vib = self.disturbance.events, self.disturbance.vibration
        self._fast[idx] = vib.fast_mask(idx)
        self._dim[idx] = events.active[idx] & (events.p[idx, 2] > 0)
        self._any_fast, self._any_dim = bool(self._fast.any()), bool(self._dim.any())
        self._moving[idx] = self.disturbance.image_motion.active[idx]
        self._any_moving = bool(self._moving.any())
        for f in {f.image_motion.radius_neurons for f in fps if f.image_motion is not None}:
            if f not in self._motion:
                self._motion[f] = self.model.image_motion(self.pool, f)
        for j, i in enumerate(idx):
            im = fps[j if len(fps) > 1 else 0].image_motion
            self._motion_radius[i] = 0.0 if im is None else im.radius_neurons
        # (a drop-out dims the light below the floor, a moving image changes it: such episodes draw their
        # counts exactly where needed)
        self._all_bright = (bool(self._floor_e.min() >= EXACT_POISSON_BELOW) and not self.config.brute_force
                            and not self._any_dim and not self._any_moving)
        scale = pd.gain_e_per_dn / np.maximum(electrons, 1.0)  # normalise by the expected total (at least 1 e-)
        self.obs_scale[idx] = scale[:, None]
        self.dn_clip[idx] = np.minimum(float(pd.max_dn), SIGNAL_HIGH / scale * (1 - 1e-12))[:, None]
        self.scalar.episode_changed(self.n == 1 and not self.config.brute_force and self.phase_scale is None
                                    and not self._any_dim and not self._any_fast and not self._any_moving
                                    and (self._all_bright or not pd.photon_noise))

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
        row = self.next_row()
        self.scalar.publish()
        if self._any_moving:
            self._move_images(None, row)
        psi0 = self.psi
        # 1. Actuator.
        command, mirror, self.queue_slot = actuator.advance(self.act, self._command, self._mirror, self.queue,
                                                            self.queue_slot, action)
        # 2. Disturbance and residual at the end of the frame.
        residual = self.disturbance.values[row] - mirror
        psi = residual * self.half_k
        # 3-4. Exposure and photodiodes.
        obs = self._read(self._exposure(psi0, psi, None, row), row, None, action)
        # 5. Reward and loss of lock.
        strehl = np.cos(psi)
        reward = strehl * strehl
        lost = np.abs(psi) > HALF_PI
        self._command, self._mirror, self._residual, self.psi, self._lost = command, mirror, residual, psi, lost
        self.frames += 1
        terminated = lost.copy() if self.config.terminate_on_loss_of_lock else np.zeros(self.n, bool)
        if reset_idx is not None and reset_idx.size:
            # The first frame of a new episode replaces the step of these environments.
            obs[reset_idx] = self.reset(reset_idx, scenario, photon_flux, advance=False)
            reward[reset_idx] = 0.0
            terminated[reset_idx] = False
        return obs, reward, terminated

    def set_state(self, command: float, mirror: float, residual: float, psi: float, lost: bool,
                  saturated: bool) -> None:
        """Write environment 0's state (the scalar path's frame) into the state arrays."""
        self._command[0], self._mirror[0], self._residual[0], self.psi[0] = command, mirror, residual, psi
        self._lost[0], self._saturated[0] = lost, saturated

    def _move_images(self, idx: np.ndarray | None, row: int) -> None:
        """The expected-count constants of the environments ``idx`` (None: all) with image motion, at
        their images' positions in block row ``row`` (:meth:`odnn.image_motion.ImageMotionResponse.response`)."""
        if not self._any_moving:
            return
        ids = np.arange(self.n) if idx is None else idx
        ids = ids[self._moving[ids]]
        if ids.size == 0:
            return
        positions = self.disturbance.image_motion.positions[row, ids]  # (m, 2, 2)
        radius = self._motion_radius[ids]
        groups = [(float(radius[0]), slice(None))] if len(self._motion) == 1 else [
            (float(r), radius == r) for r in np.unique(radius)]
        for r, sel in groups:
            e = ids[sel]
            forms = self._motion[r].response(self.aberration_index[e], positions[sel, 0], positions[sel, 1])
            forms *= self.photodiodes.quantum_efficiency * self.photon_flux[e][:, None, None]  # (m, 4, K)
            self.alpha[e] = forms[:, 0] + forms[:, 1] + self.dark_e
            self.kb[e], self.kc[e], self.second_e[e] = forms[:, 2], forms[:, 3], forms[:, 1]

    def _benches(self, ids: np.ndarray) -> list[Perturbation | None]:
        """The true sensor's bench states of environments ``ids`` in this frame (their images moved)."""
        benches = [self._episode_benches[i] for i in ids]
        if not self._any_moving:
            return benches
        positions = self.disturbance.image_motion.positions[self.row]
        return [self.model.moved(b, positions[i]) if self._moving[i] else b for b, i in zip(benches, ids, strict=True)]

    def _exposure(self, psi0: np.ndarray, psi1: np.ndarray, idx: np.ndarray | None, row: int,
                  held: bool = False) -> np.ndarray:
        """Expected photoelectrons ``(n, K)`` of a frame (block row ``row``) whose residual phase
        ``pi r / lambda`` goes from ``psi0`` to ``psi1`` (``held``: the first frame of an episode,
        the piston held at ``psi0``). Environments with fast lines, and those whose light a drop-out
        dims in this frame, take their own branch, so an environment's counts do not depend on the
        others of the batch."""
        mean = self._exposure_bright(psi0, psi1, idx)
        if not (self._any_fast or self._any_dim):
            return mean
        ids = np.arange(self.n) if idx is None else idx
        if self._any_fast and not held:
            rows = np.flatnonzero(self._fast[ids])
            if rows.size:
                mean[rows] = self._exposure_nodes(psi0[rows], psi1[rows], ids[rows], row)
        if self._any_dim:
            events = self.disturbance.events
            t, s2 = events.transmission[row, ids], events.second[row, ids]
            rows = np.flatnonzero((t < 1) | (s2 < 1))
            if rows.size:
                mean[rows] = self._dimmed(mean[rows], t[rows], s2[rows], ids[rows])
        return mean

    def _exposure_nodes(self, psi0: np.ndarray, psi1: np.ndarray, ids: np.ndarray, row: int) -> np.ndarray:
        """The exposure of environments ``ids`` with fast vibration lines: the rest of the residual
        moves linearly, the fast lines follow their sinusoids, integrated at the sub-frame nodes."""
        vib = self.disturbance.vibration
        ends = vib.fast_values(ids, np.array([row - 1.0, row])) * self.half_k  # (m, 2) the lines at the frame's ends
        slow0, slow1 = psi0 - ends[:, 0], psi1 - ends[:, 1]
        psi = (slow0[:, None] + SUBFRAME_TIMES[None, :] * (slow1 - slow0)[:, None]
               + vib.fast_values(ids, row - 1.0 + SUBFRAME_TIMES) * self.half_k)  # (m, Q)
        if self.config.brute_force:
            energies = self.model.brute_force_energies(psi / self.half_k, [self._episode_aberrations[i] for i in ids],
                                                       self._benches(ids))  # (m, Q, K)
            return self._brute_counts(np.einsum("q,mqk->mk", SUBFRAME_WEIGHTS, energies), ids)
        if self.band_phase is not None:  # (m, B, Q): each band's phase
            return self._counts(*fringe_average_nodes(psi[:, None, :] * self.band_phase[ids][:, :, None]), ids)
        if self.phase_scale is not None:
            psi = psi * self.phase_scale[ids][:, None]
        return self._counts(*fringe_average_nodes(psi), ids)

    def _dimmed(self, mean: np.ndarray, transmission: np.ndarray, second: np.ndarray, ids: np.ndarray) -> np.ndarray:
        """The expected counts of environments ``ids`` whose light is dimmed by ``transmission`` (all
        of it) and ``second`` (the second sub-aperture's intensity):
        ``T (a - (1 - S) a_2 + sqrt(S) fringe) + dark``."""
        light = mean - self.dark_e  # a + fringe, in photoelectrons
        blocked = second < 1
        if np.any(blocked):
            a = self.alpha[ids] - self.dark_e
            fringe = light - a
            light = np.where(blocked[:, None], a - (1 - second)[:, None] * self.second_e[ids]
                             + np.sqrt(second)[:, None] * fringe, light)
        return transmission[:, None] * light + self.dark_e

    def _exposure_bright(self, psi0: np.ndarray, psi1: np.ndarray, idx: np.ndarray | None) -> np.ndarray:
        """The expected counts with all the light."""
        if self.config.brute_force:
            return self._exposure_brute_force(psi0 / self.half_k, psi1 / self.half_k, idx)
        if self.band_phase is not None:  # two bands: each sees the phase at its wavelength, (m, B)
            scale = self.band_phase if idx is None else self.band_phase[idx]
            return self._counts(*fringe_average(psi0[:, None] * scale, psi1[:, None] * scale), idx)
        if self.phase_scale is not None:  # the sensor's light is detuned: it sees the phase at its wavelength
            scale = self.phase_scale if idx is None else self.phase_scale[idx]
            psi0, psi1 = psi0 * scale, psi1 * scale
        return self._counts(*fringe_average(psi0, psi1), idx)

    def _counts(self, fr: np.ndarray, fi: np.ndarray, idx: np.ndarray | None) -> np.ndarray:
        """Expected photoelectrons ``a + b <cos phi> + c <sin phi>`` (plus dark) of environments ``idx``
        (None: all) from their frame averages of the fringe, ``(m,)`` (``(m, B)``: one per band, each
        band's to its ``K`` photodiodes)."""
        if idx is None:
            alpha, kb, kc = self.alpha, self.kb, self.kc
        else:
            alpha, kb, kc = self.alpha[idx], self.kb[idx], self.kc[idx]
        if fr.ndim == 2:  # each band's fringe broadcast over its K photodiodes, as the one-band sum below
            m, bands = fr.shape
            shape = (m, bands, self.model.n_regions)
            mean = kb.reshape(shape) * fr[:, :, None]
            mean += alpha.reshape(shape)
            mean += kc.reshape(shape) * fi[:, :, None]
            return mean.reshape(m, -1)
        mean = kb * fr[:, None]
        mean += alpha
        mean += kc * fi[:, None]
        return mean

    def _brute_counts(self, energies: np.ndarray, ids: np.ndarray) -> np.ndarray:
        """Expected photoelectrons of environments ``ids`` from region energies propagated in full."""
        light = self.photodiodes.quantum_efficiency * self.photon_flux[ids][:, None]
        if self.band_light is not None:
            light = light * self.band_light
        return light * energies + self.dark_e

    def _exposure_brute_force(self, r0: np.ndarray, r1: np.ndarray, idx: np.ndarray | None) -> np.ndarray:
        """Same as the fast path, by propagating the field through the frame (for checks)."""
        idx = np.arange(self.n) if idx is None else idx
        energies = self.model.brute_force_frame_energies(r0, r1, [self._episode_aberrations[i] for i in idx],
                                                         self._benches(idx))
        return self._brute_counts(energies, idx)

    def _read(self, mean: np.ndarray, row: int, idx: np.ndarray | None, action: np.ndarray) -> np.ndarray:
        """Read the photodiodes of frame ``row``: counts, read noise, ADC -> normalised observations."""
        pd = self.photodiodes
        w, t0, t1, t2, read = self.noise.frame(row, idx, pd.photon_noise)
        if not pd.photon_noise:
            counts = mean
        elif self._all_bright:
            counts = poisson_from_normal(mean, w, t0, t1, t2)
        else:
            counts = poisson_counts(mean, w, t0, t1, t2)
        dn_clip, obs_scale = (self.dn_clip, self.obs_scale) if idx is None else (self.dn_clip[idx], self.obs_scale[idx])
        obs = np.empty((counts.shape[0], self.obs_dim), dtype=np.float32)
        saturated = read_out(counts, read, pd, dn_clip, obs_scale, obs[:, :self.n_regions])
        if self.config.observe_command:
            obs[:, self.n_regions] = action
        if idx is None:
            self._counts_e, self._saturated = counts, saturated
        else:
            self.counts_e[idx] = counts
            self.saturated[idx] = saturated
        return obs

    # ------------------------------------------------------------------ state of the last frame
    @property
    def command_m(self) -> np.ndarray:
        """``(n,)`` commanded position after the stroke clip (valid until the next call)."""
        self.scalar.publish()
        return self._command

    @property
    def mirror_m(self) -> np.ndarray:
        """``(n,)`` mirror position at the end of the last frame (valid until the next call)."""
        self.scalar.publish()
        return self._mirror

    @property
    def residual_m(self) -> np.ndarray:
        """``(n,)`` true residual at the end of the last frame (valid until the next call)."""
        self.scalar.publish()
        return self._residual

    @property
    def loss_of_lock(self) -> np.ndarray:
        """``(n,)`` whether ``|residual| > lambda / 2`` at the end of the last frame."""
        self.scalar.publish()
        return self._lost

    @property
    def saturated(self) -> np.ndarray:
        """``(n,)`` whether a photodiode reached the ADC's full scale in the last frame."""
        self.scalar.publish()
        return self._saturated

    @property
    def stroke_limited(self) -> np.ndarray:
        """``(n,)`` whether the last command was clipped at the stroke limit (a new array)."""
        return np.abs(self.command_m) >= self.act.stroke

    @property
    def counts_e(self) -> np.ndarray:
        """``(n, K)`` photoelectrons of the last frame, before read noise (valid until the next call)."""
        if self._counts_e is None:
            self._counts_e = np.array([self.scalar.counts], dtype=np.float64)
        return self._counts_e

    @counts_e.setter
    def counts_e(self, value: np.ndarray | None) -> None:
        self._counts_e = value

    @property
    def steps(self) -> np.ndarray:
        """``(n,)`` steps since each environment's reset (a new array)."""
        return self.frames - self._episode_start

    @property
    def disturbance_m(self) -> np.ndarray:
        """``(n,)`` disturbance at the end of the last frame (a view, valid until the next call)."""
        return self.disturbance.values[self.row]

    @property
    def image_positions_neurons(self) -> np.ndarray:
        """``(n, 2, 2)`` image position ``(dy, dx)`` of each sub-aperture in the last frame, neurons
        (zero without image motion; a view, valid until the next call)."""
        return self.disturbance.image_motion.positions[self.row]

    def episode_aberrations(self, i: int) -> torch.Tensor | None:
        """Zernike coefficients ``(1, 2, n_modes)`` (metres, torch) of environment ``i``'s episode, or None."""
        return self._episode_aberrations[i]

    def episode_scenario(self, i: int) -> DisturbanceConfig | None:
        """The disturbance of environment ``i``'s episode, its ranges drawn (None before a reset)."""
        return self._episode_scenarios[i]

    def frame_bench(self, i: int) -> Perturbation | None:
        """The true sensor's bench state in environment ``i``'s last frame: the episode's, with the
        sub-apertures' images where the image motion put them (None: the design, still)."""
        return self._benches(np.array([i]))[0]

    def episode_configuration(self, i: int) -> DisturbanceConfig | None:
        """The disturbance configuration environment ``i``'s episode was reset with (its ranges not
        drawn; None before a reset): the simulator's setting, which only an oracle may read."""
        return self._episode_configurations[i]

    def episode_bench(self, i: int) -> Perturbation | None:
        """The true sensor's bench state in environment ``i``'s episode (None: the design)."""
        return self._episode_benches[i]
