"""odnn: optics of a sparse-aperture telescope and the all-optical diffractive piston sensor.

Layers of the package (none imports gymnasium):

* :mod:`odnn.telescope`, :mod:`odnn.zernike`, :mod:`odnn.fourier`: pupil, piston, aberrations
  and the complex focal field.
* :mod:`odnn.propagation`: angular spectrum (exact ``kz``) and direct Rayleigh-Sommerfeld.
* :mod:`odnn.network`, :mod:`odnn.regions`: the diffractive network and its photodiode regions.
* :mod:`odnn.sensor`, :mod:`odnn.readout`: the sensor, its exact response (linearity theorem)
  and the continuous piston readout.
* :mod:`odnn.training`, :mod:`odnn.evaluation`, :mod:`odnn.report`: training, evaluation and
  the paper reproduction.
* :mod:`odnn.sensor_io`: trained-sensor files; :func:`load_sensor` loads the shipped one.
"""

from __future__ import annotations

import os

# Transparent huge pages for PyTorch's large CPU buffers. A field of the square-pixel model is tens of MB
# (82 MB on the 3200 x 3200 product grid at m = 2), and a fresh buffer of that size paged in 4 KiB at a
# time costs as much as an FFT of it: the training step at m = 2 runs about 3x faster with it on this
# project's 2-core machine (`piston bench`, "training step, ..., huge pages"). PyTorch reads the variable
# once, when it first allocates, so it must be set before torch is imported (as here, when odnn is imported
# first); an explicit THP_MEM_ALLOC_ENABLE=0 wins. The arithmetic is unchanged, only where the memory comes
# from. Child processes inherit the setting.
os.environ.setdefault("THP_MEM_ALLOC_ENABLE", "1")

from importlib.metadata import PackageNotFoundError, version

from .evaluation import EvalConfig, evaluate
from .network import DiffractiveNetwork, NetworkConfig
from .propagation import angular_spectrum, rayleigh_sommerfeld, transfer_function
from .readout import cramer_rao_rms_waves, fit_phase
from .regions import RegionLayout
from .sensor import PistonSensor, SensorResponse
from .sensor_io import SensorFileError, load_network, load_sensor, save_network, shipped_sensor_path
from .telescope import Telescope, TelescopeConfig, circular_aperture, m_to_waves, waves_to_m
from .training import TrainConfig, train
from .zernike import noll_to_nm, random_zernike_coefficients, zernike, zernike_basis

try:
    __version__ = version("odnn-phasing")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0"

__all__ = [
    "DiffractiveNetwork",
    "EvalConfig",
    "NetworkConfig",
    "PistonSensor",
    "RegionLayout",
    "SensorFileError",
    "SensorResponse",
    "Telescope",
    "TelescopeConfig",
    "TrainConfig",
    "__version__",
    "angular_spectrum",
    "circular_aperture",
    "cramer_rao_rms_waves",
    "evaluate",
    "fit_phase",
    "load_network",
    "load_sensor",
    "m_to_waves",
    "noll_to_nm",
    "random_zernike_coefficients",
    "rayleigh_sommerfeld",
    "save_network",
    "shipped_sensor_path",
    "train",
    "transfer_function",
    "waves_to_m",
    "zernike",
    "zernike_basis",
]
