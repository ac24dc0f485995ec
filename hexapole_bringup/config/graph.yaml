# Parameters of the simulated graph (ROS 2 --params-file format, SI units): ONLY the values that differ from the
# defaults the nodes declare (hexapole_sim.simulator_parameters, hexapole_control.controller_parameters,
# hexapole_control.coil_output_node, hexapole_tracker.tracker_node: `ros2 param describe` lists them with their
# descriptions and ranges); tests/test_graph_config.py refuses a repeated default.
# Installed as share/hexapole_bringup/config/graph.yaml and found through the ament index (hexapole_bringup.graph.graph_params_file).
#
# To override, add a section per node, e.g.
#   hexapole_controller:
#     ros__parameters:
#       mode: proportional
# Values under /** are read by every node that declares them. The tracker node (hexapole_tracker) runs only with
# the camera backend (scripts/run-graph --camera Z_MODEL), which sets its z_model_file with -p: a hexapole_tracker
# section here setting it would take precedence.
/**:
  ros__parameters: {}

# The output node's own default is 0 (the safe state at the first frame the controller cannot answer, right for
# a rig until its loop is known); the simulated graph holds the last command for 3 frames (15 ms), then the safe
# state (docs/field-of-view.md, "A LOST frame at the output").
hexapole_coil_output:
  ros__parameters:
    tracking_lost_timeout_s: 0.015
