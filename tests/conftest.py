"""Shared fixtures: the paper's telescope in float64 for physics checks."""

from __future__ import annotations

import pytest
import torch

from odnn.telescope import Telescope, TelescopeConfig


@pytest.fixture(scope="session")
def telescope64() -> Telescope:
    return Telescope(TelescopeConfig(), dtype=torch.complex128)
