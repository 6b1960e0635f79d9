"""Tests of the environment. ``PHASING_ENV_TEST_SENSOR`` names the sensor they run with (a file or a
shipped name; unset: the shipped default)."""

import os

SENSOR = os.environ.get("PHASING_ENV_TEST_SENSOR")
