"""Disturbances of the differential piston: what they are (:mod:`~phasing_env.disturbances.config`:
the configuration, the presets and their discretisation at a frame rate) and how they are
sampled (:mod:`~phasing_env.disturbances.state`: one state object per kind, stepped a block of
frames at a time). A new kind of disturbance is a field of :class:`DisturbanceConfig`, a state
class in :mod:`~phasing_env.disturbances.state`, and its model in :mod:`agents.disturbance_model`.
"""

from .config import (
    COARSE,
    COARSE_NAME,
    MAX_DISTURBANCE_M,
    PAPER_WAVELENGTH_M,
    PRESET_FRAME_RATE_HZ,
    PRESETS,
    RANDOMISED,
    RANDOMISED_NAME,
    DisturbanceConfig,
    FrameParameters,
    frame_parameters,
    resolve_scenario,
)
from .image_motion import ImageMotionConfig
from .state import DisturbanceBlock

__all__ = [
    "COARSE",
    "COARSE_NAME",
    "MAX_DISTURBANCE_M",
    "PAPER_WAVELENGTH_M",
    "PRESETS",
    "PRESET_FRAME_RATE_HZ",
    "RANDOMISED",
    "RANDOMISED_NAME",
    "DisturbanceBlock",
    "DisturbanceConfig",
    "FrameParameters",
    "ImageMotionConfig",
    "frame_parameters",
    "resolve_scenario",
]
