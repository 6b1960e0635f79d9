"""Rerun recordings of the loop: a Gymnasium wrapper that logs every frame.

:class:`RerunLogger` wraps a ``Piston-v0`` environment and logs, under ``/{prefix}``:

* ``piston/disturbance``, ``piston/command``, ``piston/residual`` (the true values, waves) and
  ``piston/estimate`` (the attached controller's residual estimate, logged at the frame it
  estimates) as scalar series; ``reward`` (the Strehl proxy) as a series;
* ``readings``: the ten photodiode readings of every frame as a bar chart;
* ``output_plane``: the network's output-plane intensity (log scale, four decades) every
  ``image_every`` frames, with the photodiode regions as boxes (one full propagation each);
* ``episode``: a text line at every episode start and end (loss of lock is flagged).

Frames are stamped on two timelines: ``step`` (frames since the logger started, reset frames
included, so episodes follow one another) and ``sim_time`` (simulated seconds on the same clock).
A blueprint lays these out. By default the recording goes to an ``.rrd`` file, headless (written
to a temporary sibling and renamed on :meth:`RerunLogger.close`); ``spawn=True`` opens a viewer
and ``connect=URL`` streams to a running one.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from odnn.checks import require_int
from odnn.io import atomic_path
from phasing_env.rendering import colormap

#: Application id of the recordings.
APPLICATION_ID = "odnn-piston"


def run_view(prefix: str) -> rrb.Container:
    """The layout of one run: piston traces on top; readings, output plane, Strehl and episode log below."""
    root = f"/{prefix}"
    return rrb.Vertical(
        rrb.TimeSeriesView(origin=f"{root}/piston", name=f"{prefix}: piston (waves)"),
        rrb.Horizontal(
            rrb.BarChartView(origin=f"{root}/readings", name="photodiode readings"),
            rrb.Spatial2DView(origin=f"{root}/output_plane", name="output plane"),
            rrb.TimeSeriesView(origin=f"{root}/reward", name="Strehl proxy"),
            rrb.TextLogView(origin=f"{root}/episode", name="episodes"),
        ),
        row_shares=[2, 1],
        name=prefix,
    )


def blueprint(prefixes: Sequence[str]) -> rrb.Blueprint:
    """One tab per run."""
    views = [run_view(p) for p in prefixes]
    return rrb.Blueprint(views[0] if len(views) == 1 else rrb.Tabs(*views), collapse_panels=False)


class _FileSink:
    """A recording saved to a temporary sibling of ``path`` and renamed onto it at :meth:`close`
    (through :func:`odnn.io.atomic_path`, like every file the project writes)."""

    def __init__(self, stream: rr.RecordingStream, path: str | os.PathLike[str], bp: rrb.Blueprint) -> None:
        self.path = Path(path)
        self._atomic = atomic_path(self.path)
        self.tmp = self._atomic.__enter__()
        stream.save(self.tmp, default_blueprint=bp)
        self.stream = stream

    def close(self) -> None:
        self.stream.flush()
        self.stream.disconnect()
        self._atomic.__exit__(None, None, None)

    def abort(self) -> None:
        with contextlib.suppress(Exception):
            self.stream.disconnect()
        error = RuntimeError("recording aborted")
        self._atomic.__exit__(type(error), error, None)


def open_recording(path: str | os.PathLike[str] | None, prefixes: Sequence[str], spawn: bool = False,
                   connect: str | None = None) -> tuple[rr.RecordingStream, _FileSink | None]:
    """A recording stream with its blueprint: to ``path`` (headless), a spawned viewer or ``connect``."""
    stream = rr.RecordingStream(APPLICATION_ID)
    bp = blueprint(prefixes)
    if spawn:
        stream.spawn(default_blueprint=bp)
        return stream, None
    if connect is not None:
        stream.connect_grpc(connect, default_blueprint=bp)
        return stream, None
    if path is None:
        raise ValueError("a headless recording needs path= (an .rrd file); or pass spawn=True or connect=URL")
    sink = _FileSink(stream, path, bp)
    return stream, sink


class RerunLogger(gym.Wrapper):
    """Log every frame of a ``Piston-v0`` environment to rerun (see the module docstring).

    Args:
        env: The environment (``PistonEnv``, possibly wrapped).
        path: ``.rrd`` file to write (headless, the default way).
        spawn: Open a viewer instead.
        connect: Stream to the viewer at this gRPC URL instead.
        recording: Log into an existing stream (path, spawn and connect are then ignored).
        prefix: Entity path of this run.
        image_every: Output-plane image every K frames (0: never).
        controller: The controller driving the env (its ``estimate_waves`` is logged).
    """

    def __init__(self, env: gym.Env, path: str | os.PathLike[str] | None = None, spawn: bool = False,
                 connect: str | None = None, recording: rr.RecordingStream | None = None, prefix: str = "piston",
                 image_every: int = 100, controller: Any = None) -> None:
        super().__init__(env)
        require_int("image_every", image_every, 0, fix="0 logs no images")
        if not prefix or prefix.startswith("/"):
            raise ValueError(f"prefix = {prefix!r} must be a non-empty relative entity path, e.g. 'ekf/drift'")
        self.prefix = prefix
        self.image_every = image_every
        self.controller = controller
        self._sink = None
        if recording is None:
            recording, self._sink = open_recording(path, [prefix], spawn, connect)
        self.rec = recording
        u = env.unwrapped
        self._wavelength = float(u.wavelength_m)
        self._period = float(u.frame_period_s)
        self._k = int(u.n_regions)
        self.frame = -1  # global frame index on the ``step`` timeline
        self.episode = -1
        self._episode_steps = 0
        self._boxes_logged = False
        self._lost = False

    def attach(self, controller: Any) -> None:
        """Log ``controller.estimate_waves`` from now on."""
        self.controller = controller

    def _path(self, name: str) -> str:
        return f"{self.prefix}/{name}"

    def _stamp(self) -> None:
        self.rec.set_time("step", sequence=self.frame)
        self.rec.set_time("sim_time", duration=self.frame * self._period)

    def _log_frame(self, obs: np.ndarray, info: dict, reward: float | None) -> None:
        rec, w = self.rec, 1.0 / self._wavelength
        self._stamp()
        rec.log(self._path("piston/disturbance"), rr.Scalars(info["disturbance_m"] * w))
        rec.log(self._path("piston/command"), rr.Scalars(info["command_m"] * w))
        rec.log(self._path("piston/residual"), rr.Scalars(info["residual_waves"]))
        if reward is not None:
            rec.log(self._path("reward"), rr.Scalars(reward))
        rec.log(self._path("readings"), rr.BarChart(np.asarray(obs[:self._k], dtype=np.float64)))
        if self.image_every and self._episode_steps % self.image_every == 0:
            self._log_image(info)

    def _log_image(self, info: dict) -> None:
        u = self.env.unwrapped
        model = u.sensor_model
        intensity = model.output_intensity(float(info["residual_m"]), u.kernel.episode_aberrations(0),
                                         u.kernel.frame_bench(0))
        peak = float(intensity.max())
        scaled = (np.log10(np.maximum(intensity, peak * 1e-4) / peak) / 4 + 1) if peak > 0 else intensity * 0
        self.rec.log(self._path("output_plane/intensity"), rr.Image(colormap(scaled)).compress(jpeg_quality=90))
        if not self._boxes_logged:
            boxes = np.array(model.region_boxes(), dtype=np.float64)  # (K, 4) y0, y1, x0, x1
            self.rec.log(self._path("output_plane/regions"),
                         rr.Boxes2D(mins=boxes[:, [2, 0]], sizes=boxes[:, [3, 1]] - boxes[:, [2, 0]],
                                    labels=[f"R{k}" for k in range(len(boxes))]), static=True)
            self._boxes_logged = True

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        obs, info = self.env.reset(seed=seed, options=options)
        self.frame += 1
        self.episode += 1
        self._episode_steps = 0
        self._stamp()
        self.rec.log(self._path("episode"), rr.TextLog(f"episode {self.episode} starts (seed {seed}); "
                                                       f"residual {info['residual_waves']:+.4f} waves"))
        self._log_frame(obs, info, None)
        self._lost = bool(info["loss_of_lock"])
        return obs, info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        estimate = getattr(self.controller, "estimate_waves", None)
        if estimate is not None and np.isfinite(estimate):
            self._stamp()  # the estimate is of the frame just read, the one before this step
            self.rec.log(self._path("piston/estimate"), rr.Scalars(float(estimate)))
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.frame += 1
        self._episode_steps += 1
        self._log_frame(obs, info, float(reward))
        lost = bool(info["loss_of_lock"])
        if lost and not self._lost:
            self.rec.log(self._path("episode"), rr.TextLog(
                f"loss of lock: residual {info['residual_waves']:+.3f} waves", level=rr.TextLogLevel.WARN))
        self._lost = lost
        if terminated or truncated:
            self.rec.log(self._path("episode"), rr.TextLog(f"episode {self.episode} ends after "
                                                           f"{self._episode_steps} steps"))
        return obs, reward, terminated, truncated, info

    def close(self) -> None:
        """Finish the recording (renaming the ``.rrd`` into place) and close the environment."""
        if self._sink is not None:
            self._sink.close()
            self._sink = None
        super().close()


class RerunRecorder:
    """Several runs in one recording (``piston compare --rerun``): one tab per run.

    Args:
        path: The ``.rrd`` file.
        runs: Every run's prefix, for the blueprint.
    """

    def __init__(self, path: str | os.PathLike[str], runs: Sequence[str]) -> None:
        self.stream, self._sink = open_recording(path, list(runs))

    def record(self, prefix: str, controller: Any, env: gym.Env, seed: int | None, image_every: int = 250) -> None:
        """Replay the episode ``seed`` of ``controller`` on ``env`` into the recording."""
        from .evaluation import rollout

        logger = RerunLogger(env, recording=self.stream, prefix=prefix, image_every=image_every, controller=controller)
        rollout(controller, logger, seed)

    def close(self) -> None:
        """Write the file."""
        if self._sink is not None:
            self._sink.close()
            self._sink = None


def read_recording(path: str | os.PathLike[str]) -> dict[str, int]:
    """Rows logged per entity path (static rows excluded), read back with rerun's own reader."""
    from rerun.chunk import RrdReader

    counts: dict[str, int] = {}
    for chunk in RrdReader(path).stream():
        if chunk.is_static:
            counts.setdefault(chunk.entity_path, 0)
            continue
        counts[chunk.entity_path] = counts.get(chunk.entity_path, 0) + chunk.num_rows
    return counts
