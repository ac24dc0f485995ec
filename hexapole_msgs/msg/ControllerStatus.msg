# Diagnostics of the controller node, one per control tick.
std_msgs/Header header
string mode                               # 'proportional', 'minimum_variance' or 'off'
float64 gain_n_per_m                      # gain of the active law this tick, N/m (0 when off)
geometry_msgs/Point setpoint_m            # metres, measurement frame: the reference the law used this tick (the setpoint after the rate limit, reference_shaper)
geometry_msgs/Vector3 error_m             # setpoint minus measured position, metres
geometry_msgs/Vector3 desired_force_n     # force asked by the control law, newtons, measurement frame
geometry_msgs/Vector3 applied_force_n     # force after scaling to the actuator's capacity, newtons
float64 force_scale                       # 1 when feasible, below 1 when scaled to capacity
bool saturated                            # the desired force was beyond capacity
float64 compute_time_s                    # seconds spent in the control callback
float64 measurement_age_s                 # seconds from the measurement's stamp to this command
uint64 rejected_setpoints                 # setpoints refused so far (non-finite, outside workspace, wrong frame)
uint64 rejected_measurements              # measurements refused so far
uint64 stale_measurements                 # valid measurements dropped so far because older than max_measurement_age_s
uint8 INVERSE_OK=0                        # inverse_fallback codes (hexapole_control/inverse_force_model.py FALLBACK_*)
uint8 INVERSE_OUTSIDE_DOMAIN=1            # position outside the exact inverse's domain: eq. (9) used
uint8 INVERSE_INVALID_POSITION=2          # position not finite, or not inside the pole tips: zero current in every coil
uint8 INVERSE_NONFINITE_FORCE=3           # desired force not finite: zero force allocated
uint8 INVERSE_NOT_CONVERGED=4             # the exact inverse did not converge: eq. (9) used
uint8 inverse_fallback                    # this tick's code (INVERSE_OK when the configured inverse_model ran)
uint64 inverse_fallbacks                  # ticks so far whose inverse_fallback was not INVERSE_OK
geometry_msgs/Vector3 disturbance_force_n # the disturbance observer's estimate, subtracted from the law's force, newtons (0 without disturbance_rejection)
