"""Monochrome camera frames: bit depth to sensor_msgs/Image encoding and numpy dtype (shared by the camera and the tracker)."""

from __future__ import annotations

import numpy as np

MONO_FORMATS = {8: ("mono8", np.uint8), 16: ("mono16", np.uint16)}


def mono_format(bit_depth: int) -> tuple[str, type]:
    """('mono8', np.uint8) or ('mono16', np.uint16); ValueError for another bit depth."""
    if bit_depth not in MONO_FORMATS:
        raise ValueError(f"bit_depth must be 8 or 16, got {bit_depth!r}")
    return MONO_FORMATS[bit_depth]
