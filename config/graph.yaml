# Parameters of the simulated graph (ROS 2 --params-file format). SI units.
# Values under /** are read by every node that declares them.
/**:
  ros__parameters:
    sample_time_s: 0.005
    frame_id: hexapole_measurement

hexapole_simulator:
  ros__parameters:
    seed: 0
    measurement_delay_steps: 2
    exposure_time_s: 0.005
    measurement_noise_m: [3.0e-9, 3.0e-9, 8.0e-9]
    buoyancy: true
    coverslip_z_m: -100.0e-6      # bottom wall, far below the +-9 um working range; scripts/calibrate-z --graph sets -bead_radius_m
    force_gain_n: 0.53e-12        # true k_Ihat at reference_current_a
    reference_current_a: 1.2

hexapole_controller:
  ros__parameters:
    mode: minimum_variance
    minimum_variance_gain_n_per_m: 1.7593e-6   # gamma / (3 t_s)
    proportional_gain_n_per_m: 1.68e-6
    delay_steps: 2
    force_gain_n: 0.53e-12        # calibrated k_Ihat
    max_current_a: 1.2

hexapole_coil_output:
  ros__parameters:
    current_limit_a: 1.2
    command_timeout_s: 0.05
    # a frame that is not TRACKING is answered with the last command for 15 ms (3 frames), then the safe state
    # (docs/field-of-view.md, "A LOST frame at the output")
    tracking_lost_timeout_s: 0.015

# The tracker node (hexapole_tracker) runs only with the camera backend (scripts/run-graph --camera Z_MODEL,
# Graph(with_tracker=True)), which sets the simulator's measurement_backend to 'camera'. Its z_model_file
# comes from --camera: a hexapole_tracker section here setting it would take precedence over -p.
