"""Bad input to the optics raises ValueError/TypeError naming the argument and the fix."""

from __future__ import annotations

import math

import pytest
import torch

from odnn.propagation import angular_spectrum, rayleigh_sommerfeld
from odnn.telescope import Telescope, TelescopeConfig


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"wavelength_m": 0.0}, "wavelength_m must be > 0"),
        ({"wavelength_m": -600e-9}, "wavelength_m must be > 0"),
        ({"wavelength_m": math.nan}, "wavelength_m must be finite"),
        ({"focal_length_m": 0.0}, "focal_length_m must be > 0"),
        ({"focal_length_m": -2.0}, "focal_length_m must be > 0"),
        ({"focal_pitch_m": 0.0}, "focal_pitch_m must be > 0"),
        ({"focal_pitch_m": -15e-6}, "focal_pitch_m must be > 0"),
        ({"aperture_diameters_m": (10e-3, 0.0)}, r"aperture_diameters_m\[1\] must be > 0"),
        ({"aperture_diameters_m": (-1e-3, 10e-3)}, r"aperture_diameters_m\[0\] must be > 0"),
        ({"aperture_diameters_m": (), "aperture_centers_m": ()}, "is empty"),
        ({"aperture_diameters_m": (10e-3,)}, "one centre"),
        ({"aperture_centers_m": ((-4e-3, 0.0), (4e-3, 0.0))}, "overlap"),
        ({"aperture_centers_m": ((-16e-3, 0.0), (16e-3, 0.0))}, "Nyquist"),
        ({"aperture_centers_m": ((0.0, 0.0), (38e-3, 0.0))}, "pupil grid only spans"),
        ({"aperture_centers_m": ((-10e-3,), (10e-3, 0.0))}, r"must be an \(x, y\) pair"),
        ({"grid_n": 4}, r"grid_n must be an integer in \[8, 8192\], got 4"),
        ({"supersample": 0}, r"supersample must be an integer in \[1, 64\], got 0"),
        ({"noll_indices": (1, 2)}, "noll_indices entry must be >= 2"),
    ],
)
def test_telescope_config_rejects_bad_values(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        TelescopeConfig(**kwargs)


def test_error_messages_say_what_to_change() -> None:
    with pytest.raises(ValueError, match="reduce the separation, or decrease focal_pitch_m"):
        TelescopeConfig(aperture_centers_m=((-16e-3, 0.0), (16e-3, 0.0)))
    with pytest.raises(ValueError, match="move them apart or shrink them"):
        TelescopeConfig(aperture_centers_m=((-4e-3, 0.0), (4e-3, 0.0)))


@pytest.mark.parametrize(("kwargs", "exc"), [
    ({"wavelength_m": "600nm"}, TypeError),
    ({"grid_n": 400.5}, TypeError),
    ({"focal_length_m": True}, TypeError),
])
def test_telescope_config_rejects_wrong_types(kwargs: dict, exc: type) -> None:
    with pytest.raises(exc):
        TelescopeConfig(**kwargs)


def test_padding_too_small_for_distance() -> None:
    field = torch.zeros(400, 400, dtype=torch.complex64)
    with pytest.raises(ValueError, match="increase pad_factor to at least"):
        angular_spectrum(field, 15e-6, 600e-9, 0.5)
    with pytest.raises(ValueError, match="pad_factor must be >= 1"):
        angular_spectrum(field, 15e-6, 600e-9, 0.11, pad_factor=0.5)


@pytest.mark.parametrize(("args", "exc", "match"), [
    ((15e-6, 0.0, 0.11), ValueError, "wavelength_m must be > 0"),
    ((0.0, 600e-9, 0.11), ValueError, "pitch_m must be > 0"),
    ((15e-6, 600e-9, math.inf), ValueError, "distance_m must be finite"),
])
def test_propagation_rejects_bad_geometry(args: tuple, exc: type, match: str) -> None:
    field = torch.zeros(64, 64, dtype=torch.complex64)
    with pytest.raises(exc, match=match):
        angular_spectrum(field, *args, pad_factor=1)


def test_propagation_rejects_bad_fields() -> None:
    with pytest.raises(TypeError, match="complex"):
        angular_spectrum(torch.zeros(64, 64), 15e-6, 600e-9, 0.11, pad_factor=1)
    with pytest.raises(ValueError, match="square"):
        angular_spectrum(torch.zeros(64, 32, dtype=torch.complex64), 15e-6, 600e-9, 0.11, pad_factor=1)
    with pytest.raises(ValueError, match="distance_m must be > 0"):
        rayleigh_sommerfeld(torch.zeros(8, 8, dtype=torch.complex64), 15e-6, 600e-9, -0.1)
    with pytest.raises(ValueError, match="method must be"):
        rayleigh_sommerfeld(torch.zeros(8, 8, dtype=torch.complex64), 15e-6, 600e-9, 0.1, method="x")


def test_focal_field_rejects_bad_pistons_and_aberrations(telescope64: Telescope) -> None:
    with pytest.raises(ValueError, match=r"shape \(batch, 2\)"):
        telescope64.focal_field(torch.zeros(3))
    with pytest.raises(ValueError, match="NaN or inf"):
        telescope64.focal_field(torch.tensor([[0.0, math.nan]]))
    with pytest.raises(ValueError, match=r"shape \(batch, 2, 14\)"):
        telescope64.subaperture_fields(torch.zeros(1, 2, 5))
    with pytest.raises(ValueError, match="NaN or inf"):
        telescope64.subaperture_fields(torch.full((1, 2, 14), math.inf))
    with pytest.raises(ValueError, match="rms_waves must be >= 0"):
        telescope64.random_aberrations(1, -0.1)
    with pytest.raises(ValueError, match="dtype must be"):
        Telescope(dtype=torch.float32)
