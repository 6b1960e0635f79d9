"""The exposure of one frame: the frame average of the fringe while the piston moves (numpy only).

The residual is taken to move linearly from ``r0`` at the start of the frame to ``r1`` at its
end, except for vibration lines fast enough to curve within a frame, which
:func:`fringe_average_nodes` integrates at :data:`SUBFRAME_NODES` Gauss-Legendre nodes (a line
advancing more than an eighth of a cycle per frame: a 450 Hz line at 1 kHz is seen at its
frame-averaged, sinc-attenuated amplitude). With ``psi = pi r / lambda``, the fringe ``exp(i phi)``,
``phi = 2 pi r / lambda``, averages exactly to ``exp(i phi_m) sinc(h)`` with the mid-frame phase
``phi_m = psi0 + psi1`` and the half-span ``h = psi1 - psi0`` (``sinc(h) = sin(h) / h``), so a region's expected energy
``a + b cos(phi) + c sin(phi)`` averages to ``a + sinc(h) (b cos(phi_m) + c sin(phi_m))``. The
environment's kernel exposes its frames with these functions and the controllers' measurement
models (:mod:`agents.kalman`) predict them with the same ones; the brute-force check in
:mod:`phasing_env.sensor_model` integrates the same average by quadrature.
"""

from __future__ import annotations

import numpy as np

#: Smallest half-span used in ``sin(h) / h`` (its value there is 1 to double precision).
TINY_HALF_SPAN = 1e-12
#: Gauss-Legendre nodes of a frame whose piston follows a fast vibration line (exact where the
#: fringe ``exp(i phi(t))`` is a polynomial of degree 15 in time over the frame; a line's excursion
#: of a fraction of a radian within a frame is far smoother).
SUBFRAME_NODES = 8
_X, _W = np.polynomial.legendre.leggauss(SUBFRAME_NODES)
#: Node times as fractions of the frame, in (0, 1), and their weights (summing to 1).
SUBFRAME_TIMES, SUBFRAME_WEIGHTS = 0.5 * (_X + 1), 0.5 * _W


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


def fringe_average_nodes(psi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(<cos phi>, <sin phi>)`` over a frame from the half phase ``psi = pi r / lambda`` at the
    :data:`SUBFRAME_TIMES` of the frame, ``(..., SUBFRAME_NODES)``."""
    phase = 2 * psi
    cos, sin = np.cos(phase), np.sin(phase)
    # node by node, elementwise (a matrix product's rounding would depend on the batch size)
    fr, fi = cos[..., 0] * SUBFRAME_WEIGHTS[0], sin[..., 0] * SUBFRAME_WEIGHTS[0]
    for q in range(1, SUBFRAME_NODES):
        fr = fr + cos[..., q] * SUBFRAME_WEIGHTS[q]
        fi = fi + sin[..., q] * SUBFRAME_WEIGHTS[q]
    return fr, fi
