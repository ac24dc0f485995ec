"""Monochrome camera frames: bit depth to sensor_msgs/Image encoding and numpy dtype (shared by the camera and the tracker)."""

from __future__ import annotations

import numpy as np

MONO_FORMATS = {8: ("mono8", np.uint8), 16: ("mono16", np.uint16)}


def mono_format(bit_depth: int) -> tuple[str, type]:
    """('mono8', np.uint8) or ('mono16', np.uint16); ValueError for another bit depth."""
    if bit_depth not in MONO_FORMATS:
        raise ValueError(f"bit_depth must be 8 or 16, got {bit_depth!r}")
    return MONO_FORMATS[bit_depth]


def encoding_format(encoding: str) -> tuple[int, type]:
    """(8, np.uint8) for 'mono8', (16, np.uint16) for 'mono16'; ValueError for another encoding."""
    for bit_depth, (name, dtype) in MONO_FORMATS.items():
        if name == encoding:
            return bit_depth, dtype
    raise ValueError(f"encoding must be one of {[name for name, _ in MONO_FORMATS.values()]}, got {encoding!r}")
