# 3-D bead position measured from one camera frame (tracker or simulator measurement backend).
uint8 STATUS_TRACKING=0
uint8 STATUS_LOST=1
uint8 STATUS_OUT_OF_RANGE=2
uint8 STATUS_LATERAL_ONLY=3               # x, y measured, z not (tracker without a z model): z is the last valid z (0 before any), position_std_m.z = inf; only a controller in 'lateral' mode acts on it, all else treats it as LOST
std_msgs/Header header                    # stamp: centre of the frame's exposure; frame_id: measurement frame
geometry_msgs/Point position              # metres, in header.frame_id
geometry_msgs/Vector3 position_std_m      # metres, 1-sigma uncertainty estimate per axis
uint8 status                              # one of STATUS_*
float64 fit_residual                      # dimensionless, normalised RMS residual of the z fit (0 when not fitted)
uint64 frame_index                        # camera frame counter
