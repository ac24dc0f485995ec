"""One definition of each configuration value: the nodes declare the defaults, the graph's parameters file holds only overrides."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from hexapole_camera import camera_node
from hexapole_control import coil_output_node, controller_parameters
from hexapole_experiments import force_gain_monitor_node
from hexapole_sim import simulator_parameters
from hexapole_bringup.graph import CAMERA, COIL_OUTPUT, CONTROLLER, SIMULATOR, TRACKER, graph_params_file
from hexapole_tracker import tracker_node

DECLARED = {
    SIMULATOR: simulator_parameters.DEFAULTS,
    CONTROLLER: controller_parameters.DEFAULTS,
    COIL_OUTPUT: coil_output_node.DEFAULTS,
    TRACKER: tracker_node.DEFAULTS,
    CAMERA: camera_node.DEFAULTS,
    "hexapole_force_gain_monitor": force_gain_monitor_node.DEFAULTS,
}


def same_value(given, default) -> bool:
    """Equal as ROS would take them: sequences elementwise, floats to 1e-4 relative (1.7593e-6 repeats 1.75929e-6)."""
    if isinstance(default, (list, tuple)) or isinstance(given, (list, tuple)):
        return np.shape(given) == np.shape(default) and all(same_value(a, b) for a, b in zip(given, default))
    if isinstance(default, float) and isinstance(given, (int, float)) and not isinstance(given, bool):
        return bool(np.isclose(given, default, rtol=1e-4, atol=0.0))
    return given == default


def test_the_parameters_file_is_installed_and_found_through_the_ament_index():
    path = graph_params_file()
    assert path.is_file() and path.parts[-4:] == ("share", "hexapole_bringup", "config", "graph.yaml")


def test_the_parameters_file_repeats_no_declared_default():
    document = yaml.safe_load(graph_params_file().read_text()) or {}
    repeated = []
    for section, body in document.items():
        given = (body or {}).get("ros__parameters", {})
        nodes = DECLARED if section == "/**" else {section.lstrip("/"): DECLARED[section.lstrip("/")]}
        for name, value in given.items():
            repeated += [f"{node}.{name} = {value!r}" for node, defaults in nodes.items() if name in defaults and same_value(value, defaults[name])]
    assert not repeated, f"config/graph.yaml repeats declared defaults (delete them there): {repeated}"


@pytest.mark.parametrize("value, default, same", [(1.7593e-6, 1.759291886010284e-6, True), (1.5e-6, 1.759291886010284e-6, False),
                                                 ([3.0e-9, 3.0e-9, 8.0e-9], (3e-9, 3e-9, 8e-9), True), (True, True, True), (2, 3, False)])
def test_a_repeated_default_is_recognised(value, default, same):
    assert same_value(value, default) is same
