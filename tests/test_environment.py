"""Smoke test of the environment: venv, ROS wheels, colcon workspace, generated messages."""
import importlib
import os
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def test_rclpy_imports():
    import rclpy
    assert callable(rclpy.init)


def test_hexapole_msgs_are_built():
    from hexapole_msgs.msg import BeadPosition, CoilCurrents, ControllerStatus
    assert len(CoilCurrents().currents_a) == 6
    assert BeadPosition.STATUS_OUT_OF_RANGE == 2
    assert ControllerStatus().mode == ''


@pytest.mark.parametrize('name', ['hexapole_sim', 'hexapole_control', 'hexapole_tracker', 'hexapole_bag', 'hexapole_camera', 'hexapole_experiments'])
def test_python_packages_come_from_the_source_tree(name):
    module = importlib.import_module(name)
    # --symlink-install: the workspace links back to the sources, no stale copy
    assert Path(module.__file__).resolve().is_relative_to(ROOT / name / name)


def test_dds_profile_is_well_formed():
    profile = os.environ.get('FASTRTPS_DEFAULT_PROFILES_FILE') or str(ROOT / 'config/fastdds_localhost.xml')
    ET.parse(profile)
