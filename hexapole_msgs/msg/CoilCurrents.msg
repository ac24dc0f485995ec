# Six coil currents in amperes, coil j drives pole tip P_j (P1..P6 = +x,-x,+y,-y,+z,-z of the actuation frame).
std_msgs/Header header                     # stamp: when the command was computed or applied
builtin_interfaces/Time measurement_stamp  # header.stamp of the BeadPosition this answers (zero when none)
float64[6] currents_a                      # amperes
bool clamped                               # at least one current was limited to the configured limit
bool safe_state                            # the output is in its safe state
string reason                              # why clamped or safe; empty when normal
