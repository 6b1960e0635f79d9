"""``Piston-v0``: co-phasing a two-aperture telescope with an all-optical diffractive piston sensor."""

from __future__ import annotations

import math
from collections import deque
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium.error import ResetNeeded

from ._setup import PlantAttributes, load, make_kernel, plant_spec, reset_overrides, single_spaces
from .config import EnvConfig
from .rendering import TRACE_FRAMES, compose_frame


def action_value(action: Any) -> float:
    """The float inside a ``(1,)`` action, clipped to [-1, 1]; raise for a wrong shape, a
    non-numeric or a non-finite action."""
    if type(action) is np.ndarray and action.shape == (1,) and action.dtype.kind == "f":
        a = float(action[0])
    else:
        arr = np.asarray(action)
        if arr.shape != (1,):
            raise ValueError(
                f"action must have shape (1,) (the piston increment as a fraction of max_step_m), got "
                f"shape {arr.shape}; pass e.g. np.array([0.1], dtype=np.float32)"
            )
        if arr.dtype.kind not in "biuf":
            raise TypeError(f"action must be numeric, got dtype {arr.dtype}")
        a = float(arr[0])
    if not math.isfinite(a):
        raise ValueError(f"action must be finite, got {a!r}; a controller produced NaN or inf")
    return -1.0 if a < -1.0 else (1.0 if a > 1.0 else a)


class PistonEnv(PlantAttributes, gym.Env[np.ndarray, np.ndarray]):
    r"""Co-phasing a two-aperture telescope whose piston sensor is a trained diffractive network.

    ## Description

    Light from two sub-apertures meets in the focal plane of a telescope, passes three
    diffractive layers (the sensor of Ma et al., trained in :mod:`odnn`) and lands on ten
    photodiodes. Their readings depend on the differential piston ``r`` between the two
    sub-apertures: exactly ``E_k(phi) = a_k + b_k cos(phi) + c_k sin(phi)``, ``phi = 2 pi r / lambda``
    (the linearity theorem). Disturbances (:mod:`phasing_env.disturbances`) move the piston; a
    fast-steering piston actuator (:mod:`phasing_env.actuator`) corrects it. The agent sees one
    frame of photodiode readings per step and commands an increment of the actuator. The
    residual is ``r = disturbance - actuator position``.

    ## Action Space

    ``Box(-1, 1, (1,), float32)``:

    | Num | Action | Min | Max | Unit |
    |-----|--------|-----|-----|------|
    | 0 | increment of the commanded actuator position | -1 | 1 | ``actuator.max_step_m`` (60 nm) |

    Actions outside [-1, 1] are clipped to it. A NaN or infinite action raises ``ValueError``,
    as does any shape other than ``(1,)``.

    ## Observation Space

    ``Box(low, high, (11,), float32)`` (``(10,)`` with ``observe_command=False``):

    | Num | Observation | Min | Max | Unit |
    |-----|-------------|-----|-----|------|
    | 0-9 | photodiode ``k`` reading of the last frame | 0 | 2 | photoelectrons / (QE x photon flux) |
    | 10 | previous action, after clipping (``observe_command``) | -1 | 1 | ``max_step_m`` |

    A reading is the ADC output converted back to electrons and divided by the photoelectrons
    that would be detected if all the light entering the telescope reached the photodiodes
    (``QE * photon_flux``, at least 1). Its expectation is ``E_k(phi) + dark_signal``
    (``calibration`` gives ``a, b, c``; the per-episode aberrations change them by a few per
    cent), its variance :meth:`observation_variance`. Readings clip at 2 (reached only in near
    darkness, where read noise or dark current exceed twice the expected photoelectrons) and at
    the ADC full scale (65535 e- by default).

    With a two-wavelength sensor (``sensor="dual"``) the observation is ``(21,)``: entries 0-9 the
    design band's photodiodes, 10-19 the second band's, 20 the previous action. Each band gets its
    share of the light (``flux_split``, half by default) and reads the piston at its own phase
    ``2 pi r / lambda_b`` (``plant.bands``); the readings stay normalised by all the light.

    ## Rewards

    The two-aperture on-axis Strehl proxy ``cos^2(pi r / lambda)`` of the residual at the end
    of the frame: 1 when co-phased, 0 at half a wave; always in [0, 1].

    ## Starting State

    The actuator rests at 0 (command, drive, latency queue and mirror), so the residual is the
    disturbance, drawn by the scenario (e.g. ``static``: an offset uniform in +-0.4 waves). The
    episode's aberrations (0.05 waves RMS per sub-aperture) are one realisation of a calibrated
    pool. The first observation is a frame exposed with the piston held at its initial value.

    ## Episode End

    Truncation after 1000 steps (one second at 1 kHz; ``max_episode_steps`` of the registration).
    Termination only with ``terminate_on_loss_of_lock=True``, when ``|r| > lambda / 2``: the
    sensor reads phase modulo 2 pi, so the loop can no longer tell where it is. ``info`` flags
    loss of lock in every case.

    ## Information

    ``info`` of ``reset`` and ``step``: ``residual_m`` and ``residual_waves`` (true residual),
    ``fringe_order`` (the integer ``k`` nearest to ``r / lambda``: the fringe the loop sits on),
    ``disturbance_m``, ``actuator_m`` (mirror position), ``command_m`` (commanded position after
    the stroke clip), ``photon_counts`` (``(10,)``, ``(20,)`` with two bands: photoelectrons of the
    frame before read noise), ``loss_of_lock`` (bool), ``saturated`` (a photodiode reached the ADC's
    full scale this frame), ``stroke_limited`` (the command was clipped at the stroke limit), ``aberration_index`` (pool
    index of the episode's aberrations).

    ## Arguments

    ``PistonEnv(config=None, render_mode=None, **fields)``: ``config`` is an
    :class:`~phasing_env.config.EnvConfig` (default: its defaults) and the keywords replace its
    fields, so ``gymnasium.make`` takes the fields by name:

    ```python
    gymnasium.make("Piston-v0", scenario="mixed", photon_flux=None, sensor=None,
                   actuator=None, photodiodes=None, frame_rate_hz=1000.0, brute_force=False,
                   observe_command=True, aberration_rms_waves=0.05, aberration_pool_size=8,
                   aberration_pool_seed=0, terminate_on_loss_of_lock=False, telescope=None,
                   photon_rate_per_s=None, sensor_errors=None, photon_flux_range=None, flux_split=None,
                   render_mode=None)
    ```

    * ``scenario``: a preset name (``static``, ``drift``, ``vibration``, ``turbulence``,
      ``mixed``, ``seeing``, ``space``) or a :class:`~phasing_env.disturbances.DisturbanceConfig`
      (which adds events: piston steps, gusts, flux drop-outs; image motion, the sub-apertures'
      tip/tilt moving their light on the sensor: ``image_motion``, its tables ``2 Q`` network passes
      per pool realisation; and parameters drawn per episode: ``ranges``); the presets' definitions
      and open-loop RMS (0.231, 0.161, 0.038, 0.100, 0.102, 0.082 and 0.065 waves) are tabled in
      :mod:`phasing_env.disturbances`. ``coarse`` (not a preset: beyond the one wave a one-band sensor
      reads) starts the piston uniform in +-3 um, for a two-wavelength sensor.
    * ``photon_flux``: photons per frame entering the network (>= 0; None: 1e5), or
      ``photon_rate_per_s``: photons per second (the flux per frame is then the rate over
      ``frame_rate_hz``, so a faster loop gets fewer photons per frame), or ``photon_flux_range``:
      ``(low, high)``, each episode's flux drawn log-uniformly (domain randomisation of the light;
      ``photon_flux`` then holds the geometric mean, the episode's own flux is
      ``env.unwrapped.kernel.photon_flux``).
    * ``sensor``: a sensor file, the name of a shipped one (``robust``, ``paper-model``, ``dual``: two
      wavelengths, whose readings span many waves), a trained
      :class:`~odnn.network.DiffractiveNetwork` or a :class:`~odnn.sensor.PistonSensor`; None loads
      the shipped default. It is read in the optical model it was trained in (square pixels for the
      shipped default; the first-round ``paper-model`` sensor in the paper's point model) and must be
      built for ``telescope`` (default: the paper's), else ``SensorFileError`` / ``ValueError``.
    * ``actuator``, ``photodiodes``: :class:`~phasing_env.actuator.ActuatorConfig`,
      :class:`~phasing_env.photodiodes.PhotodiodeConfig` (or dicts of their fields).
    * ``frame_rate_hz``: loop rate; the disturbances, dark current and lag scale with it.
    * ``brute_force``: propagate the full field through the network at four Gauss-Legendre
      nodes of every frame instead of the exact closed form (for checks; thousands of times slower).
    * ``observe_command``: append the previous action to the observation.
    * ``aberration_rms_waves``, ``aberration_pool_size``, ``aberration_pool_seed``: the per-episode
      aberrations (pool size 0 calibrates a fresh realisation at every reset: two network passes
      each, slower with physical pixels; docs/PERFORMANCE.md times the calibration).
    * ``terminate_on_loss_of_lock``: end the episode when ``|r| > lambda / 2``.
    * ``sensor_errors``: the true sensor's hardware errors
      (:class:`~phasing_env.sensor_errors.SensorErrors`: layer shifts, gap errors, etch roughness,
      detuned light; fixed or drawn from ranges); the environment steps with the sensor as built
      while ``plant.calibration`` stays the design's (``agents.calibrate`` measures the true one).
    * ``flux_split``: a two-wavelength sensor's design-band share of the light, in (0, 1) (None: half).
    * ``render_mode``: None or ``"rgb_array"`` (:mod:`phasing_env.rendering`; the design band's image).

    ``reset(seed=..., options={"scenario": ..., "photon_flux": ...})`` overrides the scenario and
    the flux for the episode it starts (later resets without options return to the defaults).

    ## Attributes for controllers (on ``env.unwrapped``)

    ``plant``: a frozen :class:`~phasing_env.PlantSpec`, the data sheet a controller may use
    (``wavelength_m``, ``actuator``, ``photodiodes``, ``frame_rate_hz``, ``photon_flux``,
    ``calibration`` (nominal ``a, b, c``, numpy ``(10,)``), ``max_step_m``, ``frame_period_s``,
    ``latency_frames``, ``dark_signal``, ``n_regions``, ``n_readings``, ``command_index``, ``bands`` (one
    :class:`~phasing_env.BandSpec` per band: wavelength, calibration, phase scale, light share),
    ``observation_variance(expected_signal)``, and ``scenario``, the simulator's disturbance
    setting, which makes a controller that reads it an oracle); each is also an attribute of
    ``env.unwrapped``. ``config`` is the :class:`~phasing_env.config.EnvConfig`.

    ## Randomness

    Everything random comes from the generator that ``reset(seed=...)`` creates (``np_random``);
    global random state is never touched. Noise is drawn ahead in blocks of 64 frames
    (:mod:`phasing_env.kernel`); the same seed and actions give the same trajectory.

    ## Version History

    * v0: initial version.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(
        self,
        config: EnvConfig | None = None,
        render_mode: str | None = None,
        **kwargs: Any,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode = {render_mode!r} is not supported: allowed None or 'rgb_array'")
        self._setup = load(EnvConfig.from_kwargs(config, kwargs))
        self.plant = plant_spec(self._setup)
        self.render_mode = render_mode
        self.observation_space, self.action_space = single_spaces(self.n_readings, self.config.observe_command)
        self.kernel = make_kernel(self._setup, 1)
        self._ready = False
        self._wave_per_m = 1.0 / self.wavelength_m
        self._stroke_m = self.config.actuator.stroke_limit_m
        self._trace: deque[float] = deque(maxlen=TRACE_FRAMES)
        self._last_obs: np.ndarray | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        scenario, flux = reset_overrides(self._setup, options)
        rng = self.np_random
        if rng is not self.kernel.rngs[0]:
            self.kernel.set_generators([rng])
        k = self.kernel
        obs = k.reset(None, scenario, flux)[0]
        self._ready = True
        self._trace.clear()
        return obs, self._finish(obs, k.residual_m.item(0), k.disturbance_m.item(0), k.mirror_m.item(0),
                                 k.command_m.item(0), k.counts_e[0].tolist(), k.loss_of_lock.item(0),
                                 k.saturated.item(0))

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if not self._ready:
            raise ResetNeeded("Piston-v0: call reset() before step()")
        obs, reward, terminated, frame = self.kernel.scalar.step(action_value(action))
        return obs, reward, terminated, False, self._finish(obs, *frame)

    def _finish(self, obs: np.ndarray, residual: float, disturbance: float, mirror: float, command: float,
                counts: list[float], lost: bool, saturated: bool) -> dict[str, Any]:
        """The info dict of the frame just made (and the render trace)."""
        waves = residual * self._wave_per_m
        info = {
            "residual_m": residual,
            "residual_waves": waves,
            "fringe_order": round(waves),
            "disturbance_m": disturbance,
            "actuator_m": mirror,
            "command_m": command,
            "photon_counts": np.array(counts, dtype=np.float64),
            "loss_of_lock": lost,
            "saturated": saturated,
            "stroke_limited": abs(command) >= self._stroke_m,
            "aberration_index": self.kernel.aberration_index.item(0),
        }
        if self.render_mode is not None:
            self._trace.append(waves)
            self._last_obs = obs
        return info

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("Piston-v0: render() without a render_mode; create the env with render_mode='rgb_array'")
            return None
        if not self._ready or self._last_obs is None:
            raise ResetNeeded("Piston-v0: call reset() before render()")
        model = self.sensor_model
        intensity = model.output_intensity(float(self.kernel.residual_m[0]), self.kernel.episode_aberrations(0),
                                             self.kernel.frame_bench(0))
        return compose_frame(intensity, model.region_boxes(), self._last_obs[:self.n_regions],
                             np.fromiter(self._trace, dtype=np.float64))
