"""The controller and the coil output as two nodes in one process and one executor (opt-in, for speed).

`python -m hexapole_control.control_and_output_process --ros-args --params-file FILE [-p ...]` runs
hexapole_control.controller_node's ControllerNode and hexapole_control.coil_output_node's CoilOutputNode, each with its
own section of the params file; `-p` values apply to both (a node ignores the ones it does not declare). The launcher
starts it with `Graph(..., combine_control_output=True)` (`scripts/benchmark-loop --control-process combined`): the
command then goes from one node to the other within the process (no process to wake, one DDS participant fewer).
The nodes, their topics and their messages are those of the two processes.
"""

from __future__ import annotations

from hexapole_common.node_runner import run_nodes

from .coil_output_node import CoilOutputNode
from .controller_node import ControllerNode


def main(args=None) -> None:
    run_nodes((ControllerNode, CoilOutputNode), args)


if __name__ == "__main__":
    main()
