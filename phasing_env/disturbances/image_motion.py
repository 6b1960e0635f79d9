"""Image motion: common and differential tip/tilt of the two sub-apertures' images on layer 1.

Each sub-aperture's tip/tilt moves its image about its own centre (the envelope moves, the fringes
stay: :mod:`odnn.image_motion`); the sensor, trained on still images, reads part of that motion as
piston, since its regions see the envelope move under the fringes. The environment's image motion
has two parts, each a pair ``(dy, dx)`` in neurons of the first layer (15 um), independent per axis:

* common ``c``: both images move together (the residual of an upstream tip/tilt loop, telescope
  shake): ``s_0 = c - d / 2``, ``s_1 = c + d / 2``;
* differential ``d``: the images move apart (each sub-aperture's own tilt, e.g. seeing across a
  small sub-aperture).

Each component is a stationary Gauss-Markov (Ornstein-Uhlenbeck) process with RMS ``sigma`` and
autocorrelation ``exp(-|tau| / time_s)``, sampled exactly per frame as ``x_i = rho x_(i-1) +
sigma sqrt(1 - rho^2) w_i`` (``rho = exp(-T / time_s)``) and *reflected* at ``+-k sigma``, where
``k = radius_neurons / (sigma_c + sigma_d / 2)`` (at least :data:`MIN_BOUND_SIGMAS`), so that every
image stays inside the square of ``+-radius_neurons`` that the sensor's fast path is calibrated on.
At ``k >= 4`` the reflection moves less than 1e-4 of the probability (the variance changes by
less than 1e-3); it is part of the process, not a clip. The image position of a frame is the one
at its end (image motion is slow against a frame).

The fast path stays exact: :meth:`odnn.sensor.PistonSensor.image_motion_response` expands the
tilt in a Chebyshev series on the square (``2 Q`` network passes per aberration realisation, ``Q =
(N + 1)(N + 2) / 2`` for degree ``N``), and each frame evaluates the region responses at the
frame's image positions from those tables.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from odnn.checks import require_non_negative, require_positive

#: Default ``k``: the calibrated square reaches ``4.5 (sigma_c + sigma_d / 2)``.
BOUND_SIGMAS = 4.5
#: Smallest ``k`` accepted (a smaller square would change the process's statistics).
MIN_BOUND_SIGMAS = 4.0


@dataclass(frozen=True)
class ImageMotionConfig:
    """Common and differential image motion (see the module's docstring).

    Attributes:
        common_rms_neurons: RMS per axis of the common motion ``c``, neurons of layer 1.
        differential_rms_neurons: RMS per axis of the differential motion ``d = s_1 - s_0``, neurons.
        time_s: 1/e time of each component's autocorrelation, seconds.
        radius_neurons: Half-width of the square of image positions the fast path is calibrated
            on (its cost grows with it: :func:`odnn.image_motion.tilt_series`); None:
            ``BOUND_SIGMAS (sigma_c + sigma_d / 2)``.
    """

    common_rms_neurons: float = 0.0
    differential_rms_neurons: float = 0.0
    time_s: float = 0.01
    radius_neurons: float | None = None

    def __post_init__(self) -> None:
        c = require_non_negative("image_motion common_rms_neurons", self.common_rms_neurons, "neurons")
        d = require_non_negative("image_motion differential_rms_neurons", self.differential_rms_neurons, "neurons")
        if c == 0 and d == 0:
            raise ValueError("image_motion has common_rms_neurons = differential_rms_neurons = 0; give a positive RMS, "
                             "or image_motion=None for still images")
        require_positive("image_motion time_s", self.time_s, "s", "pass the 1/e time of the motion in seconds")
        spread = c + d / 2
        if self.radius_neurons is None:
            object.__setattr__(self, "radius_neurons", round(BOUND_SIGMAS * spread, 12))
        else:
            r = require_positive("image_motion radius_neurons", self.radius_neurons, "neurons")
            if r < MIN_BOUND_SIGMAS * spread * (1 - 1e-12):
                raise ValueError(
                    f"image_motion radius_neurons={r:g} is only {r / spread:.3g} sigma of the image motion "
                    f"(sigma_c + sigma_d / 2 = {spread:g} neurons); it must reach {MIN_BOUND_SIGMAS:g} sigma "
                    f"({MIN_BOUND_SIGMAS * spread:g} neurons): raise radius_neurons or lower the RMS")

    @property
    def bound_sigmas(self) -> float:
        """``k``: where each component is reflected, in units of its RMS."""
        return self.radius_neurons / (self.common_rms_neurons + self.differential_rms_neurons / 2)


@dataclass(frozen=True)
class ImageMotionParameters:
    """The image motion per frame at a frame rate.

    Attributes:
        rho: Pole per frame ``exp(-T / time_s)``.
        rms: ``(4,)`` RMS of the components ``(c_y, c_x, d_y, d_x)``, neurons.
        bound: ``(4,)`` where each is reflected, neurons.
        radius_neurons: The calibrated square's half-width.
    """

    rho: float
    rms: tuple[float, float, float, float]
    bound: tuple[float, float, float, float]
    radius_neurons: float


def image_motion_parameters(config: ImageMotionConfig, frame_rate_hz: float) -> ImageMotionParameters:
    """Discretise ``config`` at ``frame_rate_hz``."""
    c, d = config.common_rms_neurons, config.differential_rms_neurons
    k = config.bound_sigmas
    return ImageMotionParameters(rho=math.exp(-1.0 / (frame_rate_hz * config.time_s)), rms=(c, c, d, d),
                                 bound=(k * c, k * c, k * d, k * d), radius_neurons=float(config.radius_neurons))
