# A lock-step session's hold on the simulator (topic /hexapole/lockstep/hold, reliable, transient local).
# Before the frame of the tick at simulated time t the simulator publishes /clock = t and then waits
# while any session holds at or before t: the session carries out its actions due at t (parameter
# changes, setpoints, stage commands), sees each acknowledged, and moves its hold on to its next
# action (or sends done). So every action lands exactly at its planned tick, whatever the load.
# A hold that stops the loop for longer than the simulator's hold_timeout_s (wall time) is dropped,
# logged and counted as a missed action.
string session                    # unique name of the holding session (its node's name)
builtin_interfaces/Time until     # simulated time of the session's next action (ROS time, seconds + nanoseconds)
bool done                         # true: the session has no more actions, its hold is removed
