"""Shared fixtures: the paper's telescope in float64 for physics checks."""

from __future__ import annotations

import os
import shutil
import tempfile

import pytest

os.environ.setdefault("THP_MEM_ALLOC_ENABLE", "1")  # as odnn sets it, before torch loads (odnn/__init__.py)

import torch

from odnn.telescope import Telescope, TelescopeConfig


@pytest.fixture(scope="session")
def telescope64() -> Telescope:
    return Telescope(TelescopeConfig(), dtype=torch.complex128)


def pytest_configure(config: pytest.Config) -> None:
    # One calibration cache for the session and every process it starts (notebook kernels, CLI runs, Ray
    # workers), fresh each run: a test never reads an entry that an earlier run of other code wrote.
    config._piston_cache = tempfile.mkdtemp(prefix="piston-cache-")  # type: ignore[attr-defined]
    os.environ["PISTON_CACHE_DIR"] = config._piston_cache  # type: ignore[attr-defined]


def pytest_unconfigure(config: pytest.Config) -> None:
    shutil.rmtree(getattr(config, "_piston_cache", ""), ignore_errors=True)
