"""Sensor files: round trip, checksum, and clear errors for bad files."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from odnn.network import DiffractiveNetwork, NetworkConfig
from odnn.regions import RegionLayout
from odnn.sensor_io import SensorFileError, load_network, load_sensor, save_network
from odnn.telescope import TelescopeConfig

SMALL_TEL = TelescopeConfig(grid_n=100)
SMALL_NET = NetworkConfig(pad_factor=4.0, regions=RegionLayout(size_px=6, radius_px=20), pixels="point", subpixels=1)


@pytest.fixture()
def sensor_file(tmp_path: Path) -> Path:
    net = DiffractiveNetwork(SMALL_TEL, SMALL_NET, torch.Generator().manual_seed(0))
    path = tmp_path / "s.pt"
    save_network(net, path, metrics={"accuracy": 0.5}, training={"command": "test"})
    return path


def test_round_trip_preserves_the_quantised_network(sensor_file: Path) -> None:
    net = DiffractiveNetwork(SMALL_TEL, SMALL_NET, torch.Generator().manual_seed(0))
    loaded = load_network(sensor_file)
    assert loaded.telescope == SMALL_TEL and loaded.config == SMALL_NET
    assert torch.equal(loaded.level_maps(), net.level_maps())
    field = torch.randn(100, 100, dtype=torch.complex64, generator=torch.Generator().manual_seed(1))
    torch.testing.assert_close(loaded(field), net(field), atol=1e-5, rtol=1e-5)
    sensor = load_sensor(sensor_file, expect_telescope=SMALL_TEL)
    assert sensor.n_regions == 10
    assert math.isclose(sensor.wavelength_m, 600e-9)


def test_missing_empty_truncated_and_corrupt_files_are_rejected(sensor_file: Path, tmp_path: Path) -> None:
    with pytest.raises(SensorFileError, match="does not exist"):
        load_network(tmp_path / "nope.pt")
    empty = tmp_path / "empty.pt"
    empty.write_bytes(b"")
    with pytest.raises(SensorFileError, match="empty"):
        load_network(empty)
    data = sensor_file.read_bytes()
    truncated = tmp_path / "trunc.pt"
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(SensorFileError, match="corrupt, truncated"):
        load_network(truncated)
    text = tmp_path / "text.pt"
    text.write_text("not a sensor")
    with pytest.raises(SensorFileError, match="corrupt, truncated"):
        load_network(text)
    with pytest.raises(SensorFileError, match="is a directory"):
        load_network(tmp_path)


def test_altered_contents_fail_the_checksum(sensor_file: Path, tmp_path: Path) -> None:
    payload = torch.load(sensor_file, weights_only=True)
    payload["levels"][0, 0, 0] = (int(payload["levels"][0, 0, 0]) + 1) % 8
    bad = tmp_path / "bad.pt"
    torch.save(payload, bad)
    with pytest.raises(SensorFileError, match="checksum"):
        load_network(bad)
    other = tmp_path / "other.pt"
    torch.save({"format": "something-else"}, other)
    with pytest.raises(SensorFileError, match="not an odnn sensor file"):
        load_network(other)


def test_mismatched_geometry_is_rejected(sensor_file: Path) -> None:
    with pytest.raises(SensorFileError, match="another telescope geometry"):
        load_sensor(sensor_file, expect_telescope=TelescopeConfig())


def test_save_is_atomic_and_leaves_no_temporary_files(sensor_file: Path) -> None:
    leftovers = [p for p in sensor_file.parent.iterdir() if p.name.startswith(".")]
    assert leftovers == []


def test_photodiode_gains_travel_with_the_file_under_the_checksum(tmp_path: Path) -> None:
    from dataclasses import replace

    from odnn.sensor_io import read_sensor_file, shipped_sensor_path

    # a file written before the gains existed reads with equal gains
    assert "gains" not in read_sensor_file(shipped_sensor_path("paper-model"))["network"]["regions"]
    assert load_network("paper-model").config.regions.gains is None
    net = DiffractiveNetwork(SMALL_TEL, SMALL_NET, torch.Generator().manual_seed(0))
    gains = tuple(1.0 + 0.01 * k for k in range(10))
    net = net.clone(replace(net.config, regions=replace(net.config.regions, gains=gains)))
    path = tmp_path / "g.pt"
    save_network(net, path)
    sensor = load_sensor(path)
    assert sensor.network.config.regions.gains == gains
    assert sensor.network.in_model("square", 2).config.regions.gains == gains  # kept in any pixel model
    energies = torch.tensor([[1.0] * 9 + [0.995]], dtype=torch.float64)
    assert int(sensor.brightest(energies)[0]) == 9  # 0.995 * 1.09 beats 1.0 * 1.08
    assert int(energies.argmax(-1)[0]) == 0
    payload = torch.load(path, weights_only=True)
    payload["network"]["regions"]["gains"][0] = 2.0
    torch.save(payload, path)
    with pytest.raises(SensorFileError, match="checksum"):
        load_sensor(path)
