"""The calibration cache on disk: the same numbers bit for bit without a network pass, keyed by everything
they depend on, robust to damage, and off on request."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from odnn.network import DiffractiveNetwork, NetworkConfig
from odnn.regions import RegionLayout
from odnn.sensor import PistonSensor
from odnn.sensor_io import save_network
from odnn.telescope import TelescopeConfig
from phasing_env import calibration_cache
from phasing_env.sensor_errors import SensorErrors
from phasing_env.sensor_model import clear_cache, get_sensor_model

TEL = TelescopeConfig(grid_n=64)
NET = NetworkConfig(pad_factor=4.0, regions=RegionLayout(size_px=4, radius_px=13), pixels="point", subpixels=1)


@pytest.fixture
def sensor_file(tmp_path: Path) -> Path:
    path = tmp_path / "small.pt"
    save_network(DiffractiveNetwork(TEL, NET, torch.Generator().manual_seed(5)), path)
    return path


@pytest.fixture
def cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    directory = tmp_path / "cache"
    monkeypatch.setenv(calibration_cache.ENV_VAR, str(directory))
    clear_cache()
    yield directory
    clear_cache()


def _no_network(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("the network ran although the calibration was on disk")

    monkeypatch.setattr(PistonSensor, "subaperture_outputs", refuse)
    monkeypatch.setattr(PistonSensor, "image_motion_response", refuse)


def _arrays(model, pool, motion) -> list[np.ndarray]:
    return [model.nominal.a, model.nominal.b, model.nominal.c, model.nominal_second, pool.response.a,
            pool.response.b, pool.response.c, pool.a_second, motion.tables]


def test_a_new_process_reads_the_same_calibration_bit_for_bit_without_a_network_pass(
        sensor_file: Path, cache: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    model = get_sensor_model(sensor_file, TEL)
    errors = SensorErrors(layer_shifts_neurons=((0.0, 1.0), (0.0, 0.0), (0.0, 0.0)))
    pool = model.pool(0.05, 3, 11, errors)
    computed = _arrays(model, pool, model.image_motion(pool, 0.5))
    assert len(list(cache.glob("*.npz"))) == 4  # nominal, its second share, the pool, its image motion
    clear_cache()  # what a new process sees
    _no_network(monkeypatch)
    again = get_sensor_model(sensor_file, TEL)
    pool_again = again.pool(0.05, 3, 11, errors)
    read = _arrays(again, pool_again, again.image_motion(pool_again, 0.5))
    for a, b in zip(computed, read, strict=True):
        assert a.dtype == b.dtype == np.float64 and np.array_equal(a, b)
    assert torch.equal(pool.aberrations_m, pool_again.aberrations_m)
    assert pool.perturbations == pool_again.perturbations


def test_other_settings_or_other_code_miss_the_cache(sensor_file: Path, cache: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    model = get_sensor_model(sensor_file, TEL)
    model.pool(0.05, 2, 1)
    entries = len(list(cache.glob("*.npz")))
    model.pool(0.05, 2, 2)  # another seed
    model.pool(0.04, 2, 1)  # another RMS
    assert len(list(cache.glob("*.npz"))) == entries + 2
    clear_cache()
    monkeypatch.setattr(calibration_cache, "source_digest", lambda: "changed code")
    get_sensor_model(sensor_file, TEL).pool(0.05, 2, 1)
    assert len(list(cache.glob("*.npz"))) == entries + 4  # the nominal and the pool again, under the new code


def test_a_damaged_entry_is_computed_again_and_rewritten(sensor_file: Path, cache: Path) -> None:
    first = get_sensor_model(sensor_file, TEL).pool(0.05, 2, 1).response.a.copy()
    for entry in cache.glob("*.npz"):
        entry.write_bytes(b"not a cache entry")
    clear_cache()
    assert np.array_equal(get_sensor_model(sensor_file, TEL).pool(0.05, 2, 1).response.a, first)
    assert calibration_cache.load({"probe": 1}) is None  # nothing stored under another key
    with np.load(next(iter(cache.glob("*.npz")))) as data:  # rewritten whole
        assert "__key__" in data.files


def test_the_cache_can_be_turned_off(sensor_file: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(calibration_cache.ENV_VAR, "off")
    clear_cache()
    assert calibration_cache.cache_dir() is None
    get_sensor_model(sensor_file, TEL).pool(0.05, 2, 1)
    monkeypatch.delenv(calibration_cache.ENV_VAR)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert calibration_cache.cache_dir() == tmp_path / "xdg" / "odnn-phasing" / "calibrations"
    assert not (tmp_path / "xdg").exists()
    clear_cache()


def test_a_two_band_sensor_is_cached_with_both_bands(tmp_path: Path, cache: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    from dataclasses import replace

    path = tmp_path / "dual.pt"
    net = DiffractiveNetwork(TEL, replace(NET, material="fused_silica", second_wavelength_m=560e-9),
                             torch.Generator().manual_seed(6))
    save_network(net, path)
    model = get_sensor_model(path, TEL)
    pool = model.pool(0.05, 2, 3)
    k = model.n_regions
    assert model.nominal.a.shape == (2 * k,) and pool.response.b.shape == (2, 2 * k)
    computed = [model.nominal.b, model.nominal_second, pool.response.c, pool.a_second]
    clear_cache()
    _no_network(monkeypatch)
    again = get_sensor_model(path, TEL)
    pool_again = again.pool(0.05, 2, 3)
    read = [again.nominal.b, again.nominal_second, pool_again.response.c, pool_again.a_second]
    for a, b in zip(computed, read, strict=True):
        assert np.array_equal(a, b)
