"""Graph(combine_control_output=True): the controller and the coil output as two nodes of one process (opt-in)."""

from __future__ import annotations

import pytest

from hexapole_bringup.graph import (
    COIL_OUTPUT, CONTROL_AND_OUTPUT, CONTROL_AND_OUTPUT_MODULE, CONTROLLER, NODE_MODULES, SIMULATOR, TRACKER, Graph, graph_params_file,
)


def p_values(command: list[str]) -> dict[str, str]:
    values = [command[i + 1] for i, part in enumerate(command) if part == "-p"]
    return dict(v.split(":=", 1) for v in values)


def test_one_process_runs_both_nodes_with_both_nodes_values(tmp_path):
    overrides = {CONTROLLER: {"mode": "proportional"}, COIL_OUTPUT: {"current_limit_a": "1.0"}, SIMULATOR: {"seed": "3"}}
    separate = Graph(graph_params_file(), tmp_path / "a", overrides=overrides)
    combined = Graph(graph_params_file(), tmp_path / "b", overrides=overrides, combine_control_output=True)
    assert list(separate.nodes) == list(NODE_MODULES)
    assert list(combined.nodes) == [SIMULATOR, CONTROL_AND_OUTPUT]
    command = combined.nodes[CONTROL_AND_OUTPUT].command
    assert command[command.index("-m") + 1] == CONTROL_AND_OUTPUT_MODULE
    assert p_values(command) == {**p_values(separate.nodes[CONTROLLER].command), **p_values(separate.nodes[COIL_OUTPUT].command)}
    assert p_values(combined.nodes[SIMULATOR].command) == p_values(separate.nodes[SIMULATOR].command)
    with_tracker = Graph(graph_params_file(), tmp_path / "c", with_tracker=True, combine_control_output=True,
                         overrides={TRACKER: {"z_model_file": str(tmp_path / "none.npz")}})
    assert list(with_tracker.nodes) == [SIMULATOR, CONTROL_AND_OUTPUT, TRACKER]


def test_values_that_differ_between_the_two_nodes_or_a_missing_node_are_refused(tmp_path):
    with pytest.raises(ValueError, match="differ: \\['use_sim_time'\\]"):
        Graph(graph_params_file(), tmp_path / "a", combine_control_output=True, overrides={COIL_OUTPUT: {"use_sim_time": "false"}})
    with pytest.raises(ValueError, match="needs both"):
        Graph(graph_params_file(), tmp_path / "b", nodes=(SIMULATOR, CONTROLLER), combine_control_output=True)
