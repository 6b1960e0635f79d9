"""The exposure of one frame: the frame average of the fringe while the piston moves (numpy only).

The residual is taken to move linearly from ``r0`` at the start of the frame to ``r1`` at its
end. With ``psi = pi r / lambda``, the fringe ``exp(i phi)``, ``phi = 2 pi r / lambda``, averages
exactly to ``exp(i phi_m) sinc(h)`` with the mid-frame phase ``phi_m = psi0 + psi1`` and the
half-span ``h = psi1 - psi0`` (``sinc(h) = sin(h) / h``), so a region's expected energy
``a + b cos(phi) + c sin(phi)`` averages to ``a + sinc(h) (b cos(phi_m) + c sin(phi_m))``. The
environment's kernel exposes its frames with these functions and the controllers' measurement
models (:mod:`agents.kalman`) predict them with the same ones; the brute-force check in
:mod:`phasing_env.sensor_model` integrates the same average by quadrature.
"""

from __future__ import annotations

import numpy as np

#: Smallest half-span used in ``sin(h) / h`` (its value there is 1 to double precision).
TINY_HALF_SPAN = 1e-12


def phase_and_contrast(psi0: np.ndarray | float, psi1: np.ndarray | float
                       ) -> tuple[np.ndarray | float, np.ndarray | float]:
    """Mid-frame phase ``psi0 + psi1`` (radians of ``phi``) and fringe contrast ``sinc(psi1 - psi0)``
    of a frame whose half phase ``pi r / lambda`` goes from ``psi0`` to ``psi1``."""
    half = np.maximum(np.abs(psi1 - psi0), TINY_HALF_SPAN)
    return psi1 + psi0, np.sin(half) / half


def fringe_average(psi0: np.ndarray | float, psi1: np.ndarray | float
                   ) -> tuple[np.ndarray | float, np.ndarray | float]:
    """``(<cos phi>, <sin phi>)`` over the frame (see :func:`phase_and_contrast`)."""
    phase, contrast = phase_and_contrast(psi0, psi1)
    return np.cos(phase) * contrast, np.sin(phase) * contrast
