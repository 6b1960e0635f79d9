"""odnn: optics of a sparse-aperture telescope and the all-optical diffractive piston sensor.

Layers of the package (none imports gymnasium):

* :mod:`odnn.telescope`, :mod:`odnn.zernike`, :mod:`odnn.fourier`: pupil, piston, aberrations
  and the complex focal field.
* :mod:`odnn.propagation`: angular spectrum (exact ``kz``) and direct Rayleigh-Sommerfeld.
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

from .propagation import angular_spectrum, rayleigh_sommerfeld, transfer_function
from .telescope import Telescope, TelescopeConfig, circular_aperture, m_to_waves, waves_to_m
from .zernike import noll_to_nm, random_zernike_coefficients, zernike, zernike_basis

try:
    __version__ = version("odnn-phasing")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0"

__all__ = [
    "Telescope",
    "TelescopeConfig",
    "__version__",
    "angular_spectrum",
    "circular_aperture",
    "m_to_waves",
    "noll_to_nm",
    "random_zernike_coefficients",
    "rayleigh_sommerfeld",
    "transfer_function",
    "waves_to_m",
    "zernike",
    "zernike_basis",
]
