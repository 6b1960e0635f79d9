"""The ten photodiodes behind the network's output regions: photon noise, dark current, read
noise and ADC quantisation.

Per frame and photodiode ``k`` the expected photoelectron count is

    mu_k = QE * F * <E_k> + dark_current_e_per_s * T,

with ``F`` photons per frame entering the network and ``<E_k>`` the region energy (fraction of
the light entering the telescope) averaged over the exposure. The detected count is
``N_k ~ Poisson(mu_k)`` (or ``mu_k`` itself with ``photon_noise=False``); read noise adds
``N(0, read_noise_e^2)`` electrons; the ADC converts to ``round(e / gain_e_per_dn)`` digital
numbers clipped to ``[0, 2**adc_bits - 1]`` (full scale ``gain_e_per_dn * (2**adc_bits - 1)``
electrons; brighter light saturates).

Poisson sampling: the environment draws its noise ahead in blocks of standard normal deviates
(so that every environment of a batch has its own random stream and a whole batch still steps
with array operations; see :mod:`phasing_env.kernel`). A Poisson count is obtained from a normal
deviate ``w`` by inverting the Poisson distribution with the asymptotic expansion of M. B. Giles,
"Algorithm 955: approximation of the inverse Poisson cumulative distribution function", ACM
Trans. Math. Softw. 42, 7 (2016), through its ``1 / mu`` term:

    N = floor(mu + sqrt(mu) w + (1/3 + w^2/6) + (-w/36 - w^3/72) / sqrt(mu)
              + (-8/405 + 7 w^2/810 + w^4/270) / mu).

For ``mu >= EXACT_POISSON_BELOW`` (30) this differs from the exact inverse at the same deviate
with probability 8e-5 at 30, 4e-5 at 50, 1.3e-5 at 100 and 5e-7 at 1000 (measured against
``scipy.stats.poisson`` on 1e7 deviates; tested), which bounds the total-variation distance to the
Poisson law. Smaller means are inverted exactly at the same deviate, ``N = F^-1(Phi(w))`` with the
cumulative distribution summed over 0..95 counts (the table leaves out a probability below 1e-21
at ``mu = 30``). Either way a count is a function of its deviate drawn ahead, so a batch never
calls a generator while it steps.

:class:`NoiseBlock` holds those deviates: one generator call per environment and block of frames,
turned into normals in bulk.

Array layout: ``(n, K)`` float64, one row per environment, one column per photodiode.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from odnn.checks import require_in_range, require_int, require_non_negative, require_positive

#: Expected counts below this are drawn by exact inversion, above by Giles's expansion.
EXACT_POISSON_BELOW: float = 30.0
#: Counts tabulated by the exact inversion (0 .. 95).
EXACT_TABLE_COUNTS = 96
_LOG_FACTORIAL = np.array([math.lgamma(k + 1.0) for k in range(EXACT_TABLE_COUNTS)])
_SQRT_HALF = math.sqrt(0.5)


@dataclass(frozen=True)
class PhotodiodeConfig:
    """The photodiodes and their readout (SI units; electrons and digital numbers).

    Attributes:
        quantum_efficiency: Photoelectrons per photon reaching a photodiode (silicon at 600 nm
            reaches about 0.8).
        dark_current_e_per_s: Dark current of each photodiode, electrons per second.
        read_noise_e: RMS read noise per readout, electrons.
        adc_bits: ADC resolution.
        gain_e_per_dn: Electrons per digital number (1: a 16-bit ADC saturates at 65535 e-,
            above the brightest region at the default flux).
        photon_noise: Draw Poisson counts (False: the expected count, for noise-free checks).
    """

    quantum_efficiency: float = 0.8
    dark_current_e_per_s: float = 0.0
    read_noise_e: float = 1.0
    adc_bits: int = 16
    gain_e_per_dn: float = 1.0
    photon_noise: bool = True

    def __post_init__(self) -> None:
        require_in_range("quantum_efficiency", self.quantum_efficiency, 0.0, 1.0, "",
                         "pass photoelectrons per photon (silicon at 600 nm: about 0.8)", low_open=True)
        require_non_negative("dark_current_e_per_s", self.dark_current_e_per_s, "e-/s",
                             "pass electrons per second (0 for none)")
        require_non_negative("read_noise_e", self.read_noise_e, "e-", "pass the RMS read noise in electrons")
        require_int("adc_bits", self.adc_bits, 1, 32, "pass the ADC resolution in bits (default 16)")
        require_positive("gain_e_per_dn", self.gain_e_per_dn, "e-/DN", "pass electrons per digital number")
        if not isinstance(self.photon_noise, bool):
            raise TypeError(f"photon_noise must be True or False, got {self.photon_noise!r}")

    @property
    def max_dn(self) -> int:
        """Largest ADC output."""
        return 2**self.adc_bits - 1

    @property
    def full_scale_e(self) -> float:
        """Electrons at which the ADC saturates."""
        return self.gain_e_per_dn * self.max_dn

    def dark_e_per_frame(self, frame_rate_hz: float) -> float:
        """Mean dark electrons per photodiode and frame."""
        return self.dark_current_e_per_s / frame_rate_hz

    def signal_variance_e2(self, mean_e: np.ndarray) -> np.ndarray:
        """Variance (electrons^2) of a reading whose expected count is ``mean_e`` (below
        saturation): shot noise, read noise and the ADC's uniform rounding error."""
        mean = np.asarray(mean_e, dtype=np.float64)
        shot = mean if self.photon_noise else np.zeros_like(mean)  # (the shape of mean_e either way)
        return shot + self.read_noise_e**2 + self.gain_e_per_dn**2 / 12


def box_muller(uniform: np.ndarray, out: tuple[np.ndarray, np.ndarray] | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """Standard normal deviates from float32 uniforms ``(..., 2 P)`` in [0, 1): the Box-Muller
    transform of the pairs ``(u[..., j], u[..., P + j])`` gives two ``(..., P)`` arrays.

    float32 keeps numpy's vectorised transcendental functions (faster than its ziggurat sampler;
    ``piston bench`` times the environment); the deviates are exact to float32 rounding except
    that their tails stop at ``sqrt(-2 ln 2^-24) = 5.77`` (a probability of 8e-9). ``out`` may be the two halves of
    ``uniform`` itself (the uniforms are read before anything is written).
    """
    p = uniform.shape[-1] // 2
    radius = np.subtract(np.float32(1.0), uniform[..., :p])
    np.log(radius, out=radius)
    radius *= np.float32(-2.0)
    np.sqrt(radius, out=radius)
    angle = np.multiply(uniform[..., p:], np.float32(2 * np.pi))
    if out is None:
        out = (np.empty_like(radius), np.empty_like(radius))
    np.cos(angle, out=out[0])
    np.multiply(out[0], radius, out=out[0])
    np.sin(angle, out=angle)
    np.multiply(radius, angle, out=out[1])
    return out


def giles_terms(w: np.ndarray, out: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The mean-independent factors of Giles's expansion for normal deviates ``w``:
    ``1/3 + w^2/6``, ``-w/36 - w^3/72`` and ``-8/405 + 7 w^2/810 + w^4/270`` (in ``w``'s dtype,
    computed in place in ``out`` when given; the same operations either way)."""
    t0, t1, t2 = out if out is not None else (np.empty_like(w), np.empty_like(w), np.empty_like(w))
    w2 = w * w
    np.divide(w2, 6, out=t0)
    t0 += 1 / 3
    np.divide(w2, 72, out=t1)
    t1 += 1 / 36
    t1 *= w
    np.negative(t1, out=t1)
    np.divide(w2, 270, out=t2)
    t2 += 7 / 810
    t2 *= w2
    t2 -= 8 / 405
    return t0, t1, t2


def poisson_from_normal(mean: np.ndarray, w: np.ndarray, t0: np.ndarray, t1: np.ndarray, t2: np.ndarray
                        ) -> np.ndarray:
    """Poisson counts for means ``>= EXACT_POISSON_BELOW`` from deviates ``w`` and their
    :func:`giles_terms` ``(t0, t1, t2)``; float64 integers, never negative."""
    root = np.sqrt(mean)
    x = np.divide(t2, root)
    x += t1
    x /= root
    x += t0
    x += mean
    root *= w
    x += root
    np.floor(x, out=x)
    return np.maximum(x, 0.0, out=x)


def normal_cdf(w: np.ndarray) -> np.ndarray:
    """``Phi(w)``, elementwise with the C library's ``erfc`` (only ever called on few values)."""
    return np.array([0.5 * math.erfc(-x * _SQRT_HALF) for x in np.asarray(w, dtype=np.float64).ravel().tolist()]
                    ).reshape(np.shape(w))


def poisson_by_inversion(mean: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Exact Poisson counts ``(m,)`` for means ``(m,)`` below ``EXACT_POISSON_BELOW``: the
    smallest ``k`` whose cumulative probability reaches the uniform deviate ``u``."""
    counts = np.zeros(mean.shape)
    lit = mean > 0
    if lit.any():
        mu = mean[lit][:, None]
        k = np.arange(EXACT_TABLE_COUNTS, dtype=np.float64)
        cdf = np.cumsum(np.exp(k * np.log(mu) - mu - _LOG_FACTORIAL), axis=1)  # (m, table)
        counts[lit] = (cdf < u[lit][:, None]).sum(axis=1)
    return counts


def poisson_counts(mean: np.ndarray, w: np.ndarray, t0: np.ndarray, t1: np.ndarray, t2: np.ndarray) -> np.ndarray:
    """Poisson counts ``F_mu^-1(Phi(w))`` for any means ``>= 0`` at normal deviates ``w``: Giles's
    expansion (with the :func:`giles_terms` ``t0, t1, t2`` of ``w``) where
    ``mean >= EXACT_POISSON_BELOW``, exact inversion at ``Phi(w)`` below."""
    counts = poisson_from_normal(np.maximum(mean, EXACT_POISSON_BELOW), w, t0, t1, t2)
    small = mean < EXACT_POISSON_BELOW
    if small.any():
        counts[small] = poisson_by_inversion(mean[small], normal_cdf(w[small]))
    return counts


#: Uniforms per chunk of the Box-Muller transform (about 360 kB of float32, in cache).
_CHUNK_VALUES = 90_000


class NoiseBlock:
    """Every random deviate of ``n`` environments' frames, drawn ``rows`` frames ahead.

    One generator call per environment fills its ``(rows, 2 (K + 1))`` block with float32
    uniforms, which :func:`box_muller` turns in place into standard normal deviates: per frame
    the ``K`` photon deviates and the disturbance's walk step (the cosine half), then ``K``
    read-noise deviates and the turbulence drive (the sine half). A frame's noise is one
    contiguous row, so it depends only on the environment's generator and the frame's index.

    Args:
        n: Environments.
        k: Photodiodes.
        rows: Frames per block.
        read_noise_e: RMS read noise, electrons.
        precompute: Prepare the float64 photon and read-noise terms of a whole block at once
            (fewer numpy calls per frame for small batches); the values are the same either way.

    Attributes:
        dev: ``(n, rows, 2 (K + 1))`` float32 normal deviates (as drawn, one environment after the other).
    """

    def __init__(self, n: int, k: int, rows: int, read_noise_e: float, precompute: bool) -> None:
        self.k = k
        self.read_noise_e = read_noise_e
        self.precompute = precompute
        self.dev = np.zeros((n, rows, 2 * k + 2), dtype=np.float32)
        if precompute:  # (rows, n, K) each: the deviates, their Giles terms, the read noise in electrons
            self._w, self._t0, self._t1, self._t2, self._read_e = (np.zeros((rows, n, k)) for _ in range(5))
        else:
            self._terms = (np.zeros((n, k)), np.zeros((n, k)), np.zeros((n, k)))

    def refill(self, rngs: list[np.random.Generator]) -> None:
        """Draw the next block of every environment from its generator."""
        k = self.k
        for i, rng in enumerate(rngs):
            rng.random(out=self.dev[i], dtype=np.float32)  # (rows, 2 (K + 1)) uniforms in [0, 1)
        envs = max(1, _CHUNK_VALUES // self.dev[0].size)  # environments per chunk: keep the work in cache
        for e0 in range(0, self.dev.shape[0], envs):
            dev = self.dev[e0:e0 + envs]
            box_muller(dev, out=(dev[..., :k + 1], dev[..., k + 1:]))  # in place
        if self.precompute:
            self._w[...] = self.dev[..., :k].transpose(1, 0, 2)  # (rows, n, K)
            giles_terms(self._w, out=(self._t0, self._t1, self._t2))
            np.multiply(self.dev[..., k + 1:2 * k + 1].transpose(1, 0, 2), self.read_noise_e, out=self._read_e,
                        dtype=np.float64)

    def walk_normals(self, idx: slice | np.ndarray, first: int) -> np.ndarray:
        """``(rows - first, m)`` float32 walk steps of environments ``idx`` from row ``first``."""
        return self.dev[idx, first:, self.k].T

    def turbulence_normals(self, idx: slice | np.ndarray, first: int) -> np.ndarray:
        """``(rows - first, m)`` float32 turbulence drives of environments ``idx`` from row ``first``."""
        return self.dev[idx, first:, 2 * self.k + 1].T

    def frame(self, row: int, idx: np.ndarray | None, photon_noise: bool) -> tuple[np.ndarray, ...]:
        """Photon deviates of frame ``row``, their Giles terms and the read noise (electrons), each
        float64 ``(n or len(idx), K)`` (the terms are the deviates themselves without photon noise)."""
        k = self.k
        if self.precompute:
            if idx is None:
                return self._w[row], self._t0[row], self._t1[row], self._t2[row], self._read_e[row]
            return (self._w[row, idx], self._t0[row, idx], self._t1[row, idx], self._t2[row, idx],
                    self._read_e[row, idx])
        dev = self.dev[:, row] if idx is None else self.dev[idx, row]  # (., 2 (K + 1)) float32
        w = dev[:, :k].astype(np.float64)  # contiguous copies: the arithmetic below runs on flat arrays
        read = np.multiply(dev[:, k + 1:2 * k + 1], self.read_noise_e, dtype=np.float64)
        if not photon_noise:
            return w, w, w, w, read
        terms = giles_terms(w) if idx is not None else giles_terms(w, out=self._terms)  # reused: one frame
        return (w, *terms, read)

    def first_env_rows(self) -> tuple[list[list[float]], ...]:
        """The precomputed terms ``(w, t0, t1, t2, read)`` of environment 0 as Python lists of rows."""
        return tuple(part[:, 0].tolist() for part in (self._w, self._t0, self._t1, self._t2, self._read_e))


def read_out(counts: np.ndarray, read_e: np.ndarray, pd: PhotodiodeConfig, dn_clip: np.ndarray,
             obs_scale: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Read noise, ADC and normalisation of photoelectron counts ``(m, K)`` into ``out`` ``(m, K)``
    float32: ``clip(round((counts + read) / gain), 0, dn_clip) * obs_scale``. Returns ``(m,)``:
    whether any photodiode reached the ADC's full scale (``2**adc_bits - 1`` DN, saturation)."""
    electrons = counts + read_e if pd.read_noise_e else counts
    dn = np.rint(electrons * (1.0 / pd.gain_e_per_dn) if pd.gain_e_per_dn != 1.0 else electrons)
    full = dn >= pd.max_dn
    # one pass over the batch first: a reduction along the short photodiode axis costs more than the rest
    saturated = full.any(axis=1) if full.any() else np.zeros(dn.shape[0], dtype=bool)
    np.maximum(dn, 0.0, out=dn)
    np.minimum(dn, dn_clip, out=dn)
    np.multiply(dn, obs_scale, out=out)
    return saturated
