"""Fixtures of the bag tests (pure: rosbags, mcap; no rclpy, no DDS)."""

from __future__ import annotations

import pytest
from bag_samples import Messages, make_types


@pytest.fixture(scope="session")
def types():
    return make_types()


@pytest.fixture(scope="session")
def messages(types) -> Messages:
    return Messages(types)
