"""The disturbance's state, one object per kind, stepped a block of frames at a time (numpy only).

Each kind keeps its per-environment parameters and its state at the last row computed, and adds
its contribution to rows of a block: :class:`Walk` (static offset and drift), :class:`Turbulence`
(two equal real poles), :class:`Seeing` (the unrolled autoregression of
:mod:`~phasing_env.disturbances.seeing`), :class:`Vibration` (one rotating phasor per fixed line),
:class:`WanderingLines` (lines whose frequency wanders, their phases summed frame by frame),
:class:`Events` (piston steps, gusts and flux drop-outs, frame by frame), :class:`ImageMotion`
(the sub-apertures' image positions, which move the light on the sensor, not the piston).
:class:`DisturbanceBlock` sums them into the ``(rows, n)`` samples the kernel reads, one row per
frame. Every operation runs along one environment's own column, so an environment's samples do
not depend on how many share the batch.
"""

from __future__ import annotations

import math

import numpy as np

from .config import FAST_LINE_RAD_PER_FRAME, FrameParameters
from .seeing import SeeingModel

Index = slice | np.ndarray


def ar1_block(start: np.ndarray, powers: np.ndarray, inputs: np.ndarray) -> np.ndarray:
    """``s[i] = rho s[i-1] + inputs[i]`` from ``s[-1] = start``, for every column at once.

    Closed form ``s[i] = rho^(i+1) (start + sum_{j<=i} rho^-(j+1) inputs[j])`` with a cumulative
    sum, so a block costs a few array operations; exact up to rounding (``frame_parameters``
    bounds ``rho^-rows``).

    Args:
        start: ``(n,)`` state before the first row.
        powers: ``(rows, n)`` ``rho^1 .. rho^rows`` of each column's pole in (0, 1].
        inputs: ``(rows, n)``.

    Returns:
        ``(rows, n)`` states.
    """
    return powers * (start[None, :] + np.cumsum(inputs / powers, axis=0))


def pole_powers(rho: np.ndarray, rows: int) -> np.ndarray:
    """``(rows, k)`` ``rho^1 .. rho^rows`` of poles ``(k,)``, as running products (column by column
    the same whatever ``k``)."""
    return np.cumprod(np.broadcast_to(rho, (rows, rho.shape[0])), axis=0)


class Walk:
    """Static offset plus random-walk drift: ``x[i] = x[i-1] + step * w[i]``, ``x[-1]`` drawn at reset."""

    def __init__(self, n: int) -> None:
        self.step = np.zeros(n)  # RMS step per frame
        self.end = np.zeros(n)  # position at the last row computed

    def start(self, idx: np.ndarray, fp: FrameParameters, u_static: np.ndarray, u_start: np.ndarray) -> np.ndarray:
        """New episodes: the start position from two uniforms in [0, 1) each."""
        x0 = fp.static_range_m * (2 * u_static - 1) + fp.start_range_m * (2 * u_start - 1)
        self.step[idx] = fp.walk_step_m
        self.end[idx] = x0
        return x0

    def rows(self, idx: Index, normals: np.ndarray) -> np.ndarray:
        """Positions ``(m, k)`` of the next ``m`` rows from standard normal steps ``(m, k)``."""
        x = self.end[idx][None, :] + np.cumsum(self.step[idx] * normals, axis=0)
        self.end[idx] = x[-1]
        return x


class Turbulence:
    """Unit-variance noise through two equal real poles ``rho``, scaled by the RMS: stage ``u`` is
    driven by white noise, stage ``v`` by ``u`` (the disturbance is ``rms * v``)."""

    def __init__(self, n: int, rows: int) -> None:
        self.rms = np.zeros(n)
        self.drive = np.zeros(n)  # sqrt(1 - rho^2)
        self.couple = np.zeros(n)  # (1 - rho^2) / sqrt(1 + rho^2)
        self.powers = np.ones((rows, n))  # rho^1 .. rho^rows (any in (0, 1] until a reset)
        self.u_end = np.zeros(n)
        self.v_end = np.zeros(n)

    def start(self, idx: np.ndarray, fp: FrameParameters, normals: np.ndarray) -> np.ndarray:
        """New episodes: both stages from their stationary joint law (``normals``: ``(m, 2)``);
        returns the disturbance ``rms * v``."""
        self.rms[idx] = fp.turb_rms_m
        self.powers[:, idx] = pole_powers(np.full(idx.size, fp.turb_rho), self.powers.shape[0])
        self.drive[idx] = fp.turb_drive_gain
        self.couple[idx] = fp.turb_couple_gain
        corr = fp.turb_stage_correlation
        self.u_end[idx] = normals[:, 0]
        self.v_end[idx] = v0 = corr * normals[:, 0] + math.sqrt(1 - corr * corr) * normals[:, 1]
        return fp.turb_rms_m * v0

    def rows(self, idx: Index, normals: np.ndarray) -> np.ndarray:
        """The disturbance ``(m, k)`` of the next ``m`` rows from standard normal drives ``(m, k)``."""
        u_start, v_start = self.u_end[idx], self.v_end[idx]
        powers = self.powers[:normals.shape[0], idx]
        u = ar1_block(u_start, powers, self.drive[idx] * normals)
        u_before = np.concatenate([u_start[None, :], u[:-1]])  # the first stage drives the second
        v = ar1_block(v_start, powers, self.couple[idx] * u_before)
        self.u_end[idx], self.v_end[idx] = u[-1], v[-1]
        return self.rms[idx] * v


class Seeing:
    """The atmospheric differential piston of a :class:`~phasing_env.disturbances.seeing.SeeingModel`:
    each environment keeps its last ``M`` samples and the model it follows (environments may follow
    different models after resets with other scenarios). Sums run term by term over arrays, never
    through a BLAS product, so an environment's samples do not depend on the batch."""

    def __init__(self, n: int) -> None:
        self.models: list[SeeingModel] = []
        self.which = np.full(n, -1)  # index into models, -1: no seeing
        self.history = np.zeros((n, 0))  # (n, M) last samples, oldest first
        self.scale = np.ones(n)  # amplitude of each environment's seeing against its model's (the r0)

    def _model_index(self, model: SeeingModel) -> int:
        for i, m in enumerate(self.models):
            if m is model:
                return i
        self.models.append(model)
        return len(self.models) - 1

    def start(self, idx: np.ndarray, fp: FrameParameters, normals: np.ndarray | None) -> np.ndarray:
        """New episodes: ``M`` samples from the stationary law (``normals``: ``(m, M)``); returns the
        newest, the episode's first disturbance."""
        if fp.seeing is None:
            self.which[idx] = -1
            return np.zeros(idx.size)
        model = fp.seeing
        order = model.order
        if self.history.shape[1] < order:
            self.history = np.concatenate([np.zeros((self.history.shape[0], order - self.history.shape[1])),
                                           self.history], axis=1)
        self.which[idx] = self._model_index(model)
        self.scale[idx] = fp.seeing_scale
        hist = np.zeros((idx.size, order))
        for j in range(order):  # hist = normals @ start.T, column by column
            hist += normals[:, j:j + 1] * model.start[:, j][None, :]
        hist *= fp.seeing_scale
        self.history[idx, -order:] = hist
        return hist[:, -1]

    def rows(self, idx: Index, normals: np.ndarray) -> np.ndarray | None:
        """The seeing ``(m, k)`` of the next ``m`` rows from standard normal drives ``(m, k)``, or
        None when none of the environments has seeing."""
        if not self.models:
            return None
        which = self.which[idx]
        if np.all(which < 0):
            return None
        out = np.zeros(normals.shape)
        hist = self.history[idx]
        for i, model in enumerate(self.models):
            cols = np.flatnonzero(which == i)
            if cols.size == 0:
                continue
            every = cols.size == which.size
            h = hist[:, -model.order:] if every else hist[cols, -model.order:]
            w = (normals if every else normals[:, cols]) * self.scale[np.arange(self.scale.size)[idx][cols]]
            m = normals.shape[0]
            past, innovation = model.past[:m], model.innovation[:m, :m]
            acc = np.zeros((m, h.shape[0]))
            for j in range(model.order):
                acc += past[:, j:j + 1] * h[:, j][None, :]
            for j in range(m):
                acc[j:] += innovation[j:, j:j + 1] * w[j][None, :]
            if every:
                out = acc
            else:
                out[:, cols] = acc
        keep = self.history.shape[1]
        self.history[idx] = np.concatenate([hist, out.T], axis=1)[:, -keep:]
        return out


def fixed_amplitudes(fp: FrameParameters) -> np.ndarray:
    """``(J,)`` amplitudes of the lines whose frequency is fixed (0 for the wandering ones)."""
    amp = np.asarray(fp.vib_amp_m, dtype=np.float64)
    wander = np.asarray(fp.vib_wander or (0.0,) * amp.size)
    return np.where(wander > 0, 0.0, amp)


class WanderingLines:
    """Lines ``A_j sin(theta_j)`` whose phase advances ``2 pi f_j T (1 + delta_g)`` per frame, with
    ``delta_g`` the stationary Ornstein-Uhlenbeck wander of the line's group (RMS the group's
    fraction, pole ``rho`` per frame). Each environment draws its wander's drives from its own
    generator: a block of them at every new noise block, and one at every reset (both only while
    its scenario has wandering lines)."""

    def __init__(self, n: int, rows: int) -> None:
        self.n, self.rows = n, rows
        self.amp = np.zeros((n, 0))
        self.rate = np.zeros((n, 0))
        self.group = np.zeros((n, 0), dtype=np.int64)  # column of each line's group
        self.theta = np.zeros((n, 0))  # phase at the last row computed
        self.scale = np.zeros((n, 0))  # RMS of each group's delta
        self.delta = np.zeros((n, 0))  # delta of each group at the last row computed
        self.rho = np.ones(n)
        self.groups = np.zeros(n, dtype=np.int64)  # groups per environment (0: no wandering line)
        self.any = False  # whether any environment has wandering lines
        self.drives = np.zeros((rows, n, 0))

    def _ensure(self, lines: int, groups: int) -> None:
        def pad(a: np.ndarray, width: int) -> np.ndarray:
            extra = width - a.shape[-1]
            return a if extra <= 0 else np.concatenate([a, np.zeros((*a.shape[:-1], extra), dtype=a.dtype)], axis=-1)

        self.amp, self.rate, self.group, self.theta = (pad(a, lines) for a in (self.amp, self.rate, self.group,
                                                                              self.theta))
        self.scale, self.delta, self.drives = (pad(a, groups) for a in (self.scale, self.delta, self.drives))

    def draw_block(self, rngs: list[np.random.Generator]) -> None:
        """The wander drives of a new block for every environment that has wandering lines."""
        if not self.any:
            return
        for i in np.flatnonzero(self.groups):
            self.drives[:, i, :self.groups[i]] = rngs[i].standard_normal((self.rows, self.groups[i]))

    def start(self, idx: np.ndarray, fp: FrameParameters, uniforms: np.ndarray, rngs: list[np.random.Generator]
              ) -> np.ndarray:
        """New episodes: phases from uniforms ``(m, J)`` (those of every line), the wander from its
        stationary law and a block of drives from each generator; returns the lines' first sample."""
        wander = np.asarray(fp.vib_wander or (0.0,) * len(fp.vib_amp_m))
        lines = np.flatnonzero(wander > 0)
        self.groups[idx] = 0
        self.amp[idx] = 0.0
        if lines.size == 0:
            self.any = bool(self.groups.any())
            return np.zeros(idx.size)
        leads = sorted({fp.vib_group[j] for j in lines})
        self._ensure(lines.size, len(leads))
        self.amp[idx, :lines.size] = np.asarray(fp.vib_amp_m)[lines]
        self.rate[idx, :lines.size] = np.asarray(fp.vib_rad_per_frame)[lines]
        self.group[idx, :lines.size] = [leads.index(fp.vib_group[j]) for j in lines]
        self.scale[idx, :len(leads)] = wander[leads]
        self.rho[idx] = fp.wander_rho
        self.groups[idx] = len(leads)
        self.any = True
        self.theta[idx, :lines.size] = 2 * math.pi * uniforms[:, lines]
        for i in idx:
            self.delta[i, :len(leads)] = wander[leads] * rngs[i].standard_normal(len(leads))
            self.drives[:, i, :len(leads)] = rngs[i].standard_normal((self.rows, len(leads)))
        return (self.amp[idx] * np.sin(self.theta[idx])).sum(axis=-1)

    def add_rows(self, dist: np.ndarray, idx: Index, first: int) -> None:
        """Add the lines to ``dist`` ``(m, k)``, rows ``first ..`` of the block."""
        if not self.any:
            return
        envs = np.arange(self.n)[idx]
        cols = np.flatnonzero(self.groups[envs] > 0)  # columns of dist
        if cols.size == 0:
            return
        active = envs[cols]
        m = dist.shape[0]
        rho = self.rho[active]
        powers = pole_powers(rho, m)  # (m, a)
        drive = np.sqrt(1 - rho * rho)[None, :, None] * self.scale[active][None] * self.drives[first:, active]
        delta = np.stack([ar1_block(self.delta[active, g], powers, drive[:, :, g])
                          for g in range(self.delta.shape[1])], axis=-1)  # (m, a, G)
        step = self.rate[active][None] * (1 + np.take_along_axis(
            delta, np.broadcast_to(self.group[active][None], (m, *self.group[active].shape)), axis=-1))
        theta = self.theta[active][None] + np.cumsum(step, axis=0)  # (m, a, J)
        dist[:, cols] += (self.amp[active][None] * np.sin(theta)).sum(axis=-1)
        self.theta[active] = np.remainder(theta[-1], 2 * math.pi)
        self.delta[active] = delta[-1]


class Events:
    """Piston steps, gusts and flux drop-outs, each started in a frame with its probability
    (:class:`~phasing_env.disturbances.config.EventParameters`). A step adds to a running offset;
    a gust adds its profile over the next frames (one at a time: a new gust replaces the one in
    progress); a drop-out sets the light's transmission for its frames (one at a time, a new one
    restarts it). Each environment draws, from its own generator, ``(rows, 5)`` values per block
    (and one block at a reset) while its scenario has events."""

    def __init__(self, n: int, rows: int) -> None:
        self.n, self.rows = n, rows
        self.active = np.zeros(n, dtype=bool)
        self.any = False  # whether any environment has events
        self.p = np.zeros((n, 3))  # step, gust, drop-out probability per frame
        self.step_rms = np.zeros(n)
        self.profile = np.zeros((n, 1))  # gust excursion per frame of its life (padded with zeros)
        self.gust_frames = np.zeros(n, dtype=np.int64)
        self.drop_frames = np.zeros(n, dtype=np.int64)
        self.drop_level = np.ones(n)
        self.drop_one = np.zeros(n, dtype=bool)
        self.offset = np.zeros(n)  # sum of the steps so far
        self.gust_age = np.full(n, -1)  # frames since the gust in progress started (-1: none)
        self.gust_sign = np.zeros(n)
        self.drop_left = np.zeros(n, dtype=np.int64)
        self.draws = np.zeros((rows, n, 5))  # uniforms (step, gust, drop-out, gust sign) and a normal (step size)
        #: ``(rows, n)`` transmission of all the light and of the second sub-aperture's, per frame of the block.
        self.transmission = np.ones((rows, n))
        self.second = np.ones((rows, n))

    def draw_block(self, rngs: list[np.random.Generator]) -> None:
        """The draws of a new block for every environment with events."""
        if not self.any:
            return
        for i in np.flatnonzero(self.active):
            self._draw(i, rngs[i])

    def _draw(self, i: int, rng: np.random.Generator) -> None:
        self.draws[:, i, :4] = rng.random((self.rows, 4))
        self.draws[:, i, 4] = rng.standard_normal(self.rows)

    def start(self, idx: np.ndarray, fp: FrameParameters, row: int, rngs: list[np.random.Generator]) -> None:
        """New episodes (no event in progress); environments with events draw their block."""
        ev = fp.events
        self.offset[idx] = 0.0
        self.gust_age[idx] = -1
        self.drop_left[idx] = 0
        self.transmission[row:, idx] = 1.0
        self.second[row:, idx] = 1.0
        self.active[idx] = ev is not None
        self.any = bool(self.active.any())
        if ev is None:
            return
        self.p[idx] = (ev.step_probability, ev.gust_probability, ev.dropout_probability)
        self.step_rms[idx] = ev.step_rms_m
        length = len(ev.gust_profile_m)
        if self.profile.shape[1] < length:
            self.profile = np.concatenate([self.profile, np.zeros((self.n, length - self.profile.shape[1]))], axis=1)
        self.profile[idx] = 0.0
        self.profile[idx, :length] = ev.gust_profile_m
        self.gust_frames[idx] = length
        self.drop_frames[idx] = ev.dropout_frames
        self.drop_level[idx] = ev.dropout_transmission
        self.drop_one[idx] = ev.dropout_one_aperture
        for i in idx:
            self._draw(i, rngs[i])

    def add_rows(self, dist: np.ndarray, idx: Index, first: int) -> None:
        """Add the steps and gusts to ``dist`` ``(m, k)`` and set the transmissions, rows ``first ..``."""
        if not self.any:
            return
        envs = np.arange(self.n)[idx]
        cols = np.flatnonzero(self.active[envs])
        if cols.size == 0:
            return
        e = envs[cols]
        draws = self.draws[first:, e]  # (m, a, 5)
        p = self.p[e]
        steps = np.where(draws[..., 0] < p[:, 0], draws[..., 4] * self.step_rms[e], 0.0)
        offset = self.offset[e] + np.cumsum(steps, axis=0)
        self.offset[e] = offset[-1]
        gust = np.zeros_like(offset)
        trans, second = np.ones_like(offset), np.ones_like(offset)
        age, sign, left = self.gust_age[e], self.gust_sign[e], self.drop_left[e]
        profile, frames, level, one = self.profile[e], self.gust_frames[e], self.drop_level[e], self.drop_one[e]
        for r in range(offset.shape[0]):
            begin = draws[r, :, 1] < p[:, 1]
            age = np.where(begin, 0, age)
            sign = np.where(begin, np.where(draws[r, :, 3] < 0.5, -1.0, 1.0), sign)
            live = age >= 0
            gust[r] = np.where(live, sign * np.take_along_axis(profile, np.maximum(age, 0)[:, None], 1)[:, 0], 0.0)
            age = np.where(live & (age + 1 < frames), age + 1, -1)
            left = np.where(draws[r, :, 2] < p[:, 2], self.drop_frames[e], left)
            dim = np.where(left > 0, level, 1.0)
            trans[r] = np.where(one, 1.0, dim)
            second[r] = np.where(one, dim, 1.0)
            left = np.maximum(left - 1, 0)
        self.gust_age[e], self.gust_sign[e], self.drop_left[e] = age, sign, left
        dist[:, cols] += offset + gust
        self.transmission[first:, e] = trans
        self.second[first:, e] = second


class Vibration:
    """Lines ``A_j sin(theta_j)`` whose phase advances ``2 pi f_j T`` per frame (a phasor rotated
    row by row). ``theta0`` is each line's phase at row 0 of the current block."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.amp = np.zeros((n, 0))
        self.rate = np.zeros((n, 0))
        self.theta0 = np.zeros((n, 0))
        self.step = np.ones((n, 0), dtype=np.complex128)  # exp(i rate)

    def _ensure_lines(self, lines: int) -> None:
        extra = lines - self.amp.shape[1]
        if extra > 0:
            pad = np.zeros((self.n, extra))
            self.amp = np.concatenate([self.amp, pad], axis=1)
            self.rate = np.concatenate([self.rate, pad], axis=1)
            self.theta0 = np.concatenate([self.theta0, pad], axis=1)
            self.step = np.concatenate([self.step, pad + 1], axis=1)

    def start(self, idx: np.ndarray, fp: FrameParameters, uniforms: np.ndarray, row: int) -> np.ndarray:
        """New episodes whose first sample is block row ``row``: phases from uniforms ``(m, J)``;
        returns the disturbance at that row."""
        lines = len(fp.vib_amp_m)
        self._ensure_lines(lines)
        self.amp[idx] = 0.0
        self.rate[idx] = 0.0
        self.amp[idx, :lines] = fixed_amplitudes(fp)  # wandering lines are WanderingLines'
        self.rate[idx, :lines] = fp.vib_rad_per_frame
        self.step[idx] = np.exp(1j * self.rate[idx])
        phases = 2 * math.pi * uniforms
        self.theta0[idx] = 0.0
        self.theta0[idx, :lines] = phases - self.rate[idx, :lines] * row
        return (fixed_amplitudes(fp) * np.sin(phases)).sum(axis=-1)

    def next_block(self, rows: int) -> None:
        """Phases at row 0 of the next block."""
        self.theta0 = np.remainder(self.theta0 + self.rate * rows, 2 * math.pi)

    def fast_mask(self, idx: Index) -> np.ndarray:
        """Which of environments ``idx`` have a line faster than :data:`FAST_LINE_RAD_PER_FRAME`."""
        return np.any((self.rate[idx] > FAST_LINE_RAD_PER_FRAME) & (self.amp[idx] > 0), axis=1)

    def fast_values(self, idx: Index, times: np.ndarray) -> np.ndarray:
        """``(m, Q)`` sum of the fast lines of environments ``idx`` at block times ``times`` ``(Q,)``
        (in frames from the end of row 0; the end of row ``r`` is time ``r``)."""
        amp, theta0, rate = self.amp[idx], self.theta0[idx], self.rate[idx]
        amp = np.where(rate > FAST_LINE_RAD_PER_FRAME, amp, 0.0)
        out = np.zeros((amp.shape[0], times.size))
        for j in np.flatnonzero(np.any(amp > 0, axis=0)):
            out += amp[:, j, None] * np.sin(theta0[:, j, None] + rate[:, j, None] * times[None, :])
        return out

    def add_rows(self, dist: np.ndarray, idx: Index, first: int) -> None:
        """Add the lines to ``dist`` ``(m, k)``, rows ``first ..`` of the block."""
        amp, theta0, rate, step = self.amp[idx], self.theta0[idx], self.rate[idx], self.step[idx]
        for j in range(amp.shape[1]):
            phasor = np.empty(dist.shape, dtype=np.complex128)  # (m, k)
            phasor[0] = np.exp(1j * (theta0[:, j] + rate[:, j] * first))
            phasor[1:] = step[:, j]
            np.cumprod(phasor, axis=0, out=phasor)
            dist += amp[:, j] * phasor.imag


def reflect(x: np.ndarray, bound: np.ndarray) -> np.ndarray:
    """``x`` reflected into ``[-bound, bound]`` (a triangle wave of period ``4 bound``; 0 where ``bound`` is 0)."""
    safe = np.where(bound > 0, bound, 1.0)
    return np.where(bound > 0, safe - np.abs(np.mod(x + safe, 4 * safe) - 2 * safe), 0.0)


class ImageMotion:
    """Common and differential image motion (:mod:`~phasing_env.disturbances.image_motion`): four
    reflected AR(1) components ``(c_y, c_x, d_y, d_x)`` per environment, stepped frame by frame.
    Each environment with image motion draws, from its own generator, four start normals at a reset
    and ``(rows, 4)`` normals per block.

    Attributes:
        positions: ``(rows, n, 2, 2)`` image position ``(dy, dx)`` of each sub-aperture at the end of
            each frame of the block, neurons (zero without image motion).
        active: ``(n,)`` which environments have image motion.
    """

    def __init__(self, n: int, rows: int) -> None:
        self.n, self.rows = n, rows
        self.active = np.zeros(n, dtype=bool)
        self.any = False
        self.rho = np.zeros(n)
        self.drive = np.zeros((n, 4))  # rms sqrt(1 - rho^2)
        self.bound = np.zeros((n, 4))
        self.state = np.zeros((n, 4))  # at the last row computed
        self.draws = np.zeros((rows, n, 4))
        self.positions = np.zeros((rows, n, 2, 2))

    def draw_block(self, rngs: list[np.random.Generator]) -> None:
        """The normals of a new block for every environment with image motion."""
        if self.any:
            for i in np.flatnonzero(self.active):
                self.draws[:, i] = rngs[i].standard_normal((self.rows, 4))

    def _write(self, rows: slice | int, envs: np.ndarray, x: np.ndarray) -> None:
        common, half = x[..., :2], 0.5 * x[..., 2:]
        self.positions[rows, envs, 0] = common - half
        self.positions[rows, envs, 1] = common + half

    def start(self, idx: np.ndarray, fp: FrameParameters, row: int, rngs: list[np.random.Generator]) -> None:
        """New episodes at block row ``row``: a stationary start, then the block's draws."""
        im = fp.image_motion
        self.active[idx] = im is not None
        self.any = bool(self.active.any())
        self.positions[row:, idx] = 0.0
        self.state[idx] = 0.0
        if im is None:
            return
        rms, bound = np.array(im.rms), np.array(im.bound)
        self.rho[idx] = im.rho
        self.drive[idx] = rms * math.sqrt(1 - im.rho**2)
        self.bound[idx] = bound
        for i in idx:
            x0 = reflect(rms * rngs[i].standard_normal(4), bound)
            self.draws[:, i] = rngs[i].standard_normal((self.rows, 4))
            self.state[i] = x0
            self._write(row, np.array([i]), x0[None])

    def fill(self, idx: Index, first: int) -> None:
        """Rows ``first ..`` of environments ``idx`` (those with image motion), from their states."""
        if not self.any:
            return
        envs = np.arange(self.n)[idx]
        e = envs[self.active[envs]]
        if e.size == 0:
            return
        x, rho, drive, bound = self.state[e], self.rho[e, None], self.drive[e], self.bound[e]
        out = np.empty((self.rows - first, e.size, 4))
        for r in range(first, self.rows):
            x = reflect(rho * x + drive * self.draws[r, e], bound)
            out[r - first] = x
        self.state[e] = x
        self._write(slice(first, None), e, out)


class DisturbanceBlock:
    """The disturbance of ``n`` environments over a block of ``rows`` frames: ``values[i]`` is the
    ``(n,)`` disturbance at the end of frame ``i`` of the block (metres).

    Args:
        n: Environments.
        rows: Frames per block.
    """

    def __init__(self, n: int, rows: int) -> None:
        self.rows = rows
        self.walk = Walk(n)
        self.turbulence = Turbulence(n, rows)
        self.seeing = Seeing(n)
        self.vibration = Vibration(n)
        self.wandering = WanderingLines(n, rows)
        self.events = Events(n, rows)
        self.image_motion = ImageMotion(n, rows)
        self.values = np.zeros((rows, n))

    def start(self, idx: np.ndarray, fp: FrameParameters, uniforms: np.ndarray, normals: np.ndarray,
              row: int, seeing_normals: np.ndarray | None = None,
              rngs: list[np.random.Generator] | None = None) -> np.ndarray:
        """Start episodes of environments ``idx`` at block row ``row``.

        Args:
            idx: Environments.
            fp: The discretised scenario.
            uniforms: ``(m, 2 + J)`` in [0, 1): static offset, walk start, one phase per line.
            normals: ``(m, 2)`` standard normal: the turbulence stages.
            row: Block row of the episodes' first sample.
            seeing_normals: ``(m, M)`` standard normal: the seeing's history (with seeing only).
            rngs: Every environment's generator (the wandering lines, events and image motion draw from them).

        Returns:
            The ``(m,)`` first disturbance (also written to ``values[row, idx]``).
        """
        d0 = self.walk.start(idx, fp, uniforms[:, 0], uniforms[:, 1])
        d0 = d0 + self.turbulence.start(idx, fp, normals)
        if fp.seeing is not None or self.seeing.models:
            d0 = d0 + self.seeing.start(idx, fp, seeing_normals)
        d0 = d0 + self.vibration.start(idx, fp, uniforms[:, 2:], row)
        if (fp.vib_wander and max(fp.vib_wander) > 0) or self.wandering.any:
            d0 = d0 + self.wandering.start(idx, fp, uniforms[:, 2:], rngs)
        if fp.events is not None or self.events.any:
            self.events.start(idx, fp, row, rngs)
        if fp.image_motion is not None or self.image_motion.any:
            self.image_motion.start(idx, fp, row, rngs)
        self.values[row, idx] = d0
        return d0

    def fill(self, idx: Index, first: int, walk_normals: np.ndarray, turb_normals: np.ndarray) -> None:
        """Rows ``first ..`` of environments ``idx``, continuing from their states, from standard
        normal walk steps and turbulence drives ``(rows - first, k)`` (float32 or float64)."""
        if first >= self.rows:
            return
        dist = self.walk.rows(idx, walk_normals.astype(np.float64))
        turb = turb_normals.astype(np.float64)
        dist += self.turbulence.rows(idx, turb)
        seeing = self.seeing.rows(idx, turb)  # the same drives: a scenario has turbulence or seeing
        if seeing is not None:
            dist += seeing
        self.vibration.add_rows(dist, idx, first)
        self.wandering.add_rows(dist, idx, first)
        self.events.add_rows(dist, idx, first)
        self.values[first:, idx] = dist
        self.image_motion.fill(idx, first)

    def next_block(self, walk_normals: np.ndarray, turb_normals: np.ndarray,
                   rngs: list[np.random.Generator] | None = None) -> None:
        """The whole next block of every environment (normals ``(rows, n)``; the wandering lines draw
        their drives from ``rngs``)."""
        self.vibration.next_block(self.rows)
        if rngs is not None:
            self.wandering.draw_block(rngs)
            self.events.draw_block(rngs)
            self.image_motion.draw_block(rngs)
        self.fill(slice(None), 0, walk_normals, turb_normals)
