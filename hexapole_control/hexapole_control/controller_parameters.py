"""Parameters of the controller: defaults, descriptions, validation and the servo they build.

Pure (no rclpy): the controller node and the offline loop both build their
servo from the same parameter dictionary, e.g. one read from a ROS params YAML.
"""

from __future__ import annotations

import numpy as np

from .actuator_geometry import MEASUREMENT_FRAME_ID
from .bead import BeadProperties
from .controllers import DELAY_MODELS, FIXED_DELAY, MEASURED_DELAY, MinimumVarianceController, paper_stability_bound_n_per_m
from .exact_inverse_force_model import EXACT, INVERSE_MODELS, make_inverse_model as make_named_inverse_model
from .inverse_force_model import DEFAULT_BIAS, InverseForceModel
from .servo import APPLIED, DEFAULT_PULL_DOWN_FORCE_N, LATERAL, LATERAL_LAWS, LAW_HISTORIES, MODES, VisualServo
from .setpoint_gate import DEFAULT_WORKSPACE_HALF_WIDTH_M
from .stability import MINIMUM_VARIANCE, PROPORTIONAL

_bead = BeadProperties()
DEFAULTS = {
    "mode": MINIMUM_VARIANCE,
    "proportional_gain_n_per_m": 1.68e-6,
    "minimum_variance_gain_n_per_m": MinimumVarianceController.optimal_gain_n_per_m(_bead.drag_n_s_per_m, 0.005, 2),
    "allow_unstable_gain": False,
    "delay_steps": 2,
    "sample_time_s": 0.005,
    "drag_n_s_per_m": _bead.drag_n_s_per_m,
    "force_gain_n": 0.53e-12,
    "max_current_a": 1.2,
    "bias": DEFAULT_BIAS,
    "workspace_half_width_m": DEFAULT_WORKSPACE_HALF_WIDTH_M,
    "field_of_view_half_width_m": (0.0, 0.0),
    "z_range_m": (0.0, 0.0),
    "frame_id": MEASUREMENT_FRAME_ID,
    "initial_setpoint_m": (0.0, 0.0, 0.0),
    "setpoint_max_speed_m_per_s": float("inf"),
    "max_measurement_age_s": 0.05,
    "lateral_law": MINIMUM_VARIANCE,
    "pull_down_force_n": DEFAULT_PULL_DOWN_FORCE_N,
    "inverse_model": EXACT,
    "disturbance_rejection": False,
    "disturbance_observer_time_constant_s": 0.2,
    "delay_model": FIXED_DELAY,
    "max_delay_steps": 10,
    "law_history": APPLIED,
}
DESCRIPTIONS = {
    "mode": "control law: 'proportional', 'minimum_variance', 'off' (zero current) or 'lateral' (x, y by lateral_law, "
            "z no feedback but pull_down_force_n along -z: the bead on the coverslip for the z calibration)",
    "proportional_gain_n_per_m": "K_p of eq. (12), N/m",
    "minimum_variance_gain_n_per_m": "K of C = K (d+1)/(1 + ... + q^d), N/m; optimum gamma/((d+1) t_s)",
    "allow_unstable_gain": "accept gains above the discrete stability bound",
    "delay_steps": "measurement delay d of the loop, samples",
    "sample_time_s": "camera frame period t_s, s",
    "drag_n_s_per_m": "bead drag gamma, N s/m (stability bound)",
    "force_gain_n": "calibrated force gain k_Ihat at max_current_a, N",
    "max_current_a": "I_max, the current of |I_hat| = 1, A",
    "bias": "common parts (c_x, c_y, c_z) of the normalised pair currents",
    "workspace_half_width_m": "setpoints outside +-these (x, y, z) metres are refused",
    "field_of_view_half_width_m": "through images: setpoints outside +-these (x, y) metres, where the camera cannot track the bead, are refused (0: no limit)",
    "z_range_m": "through images: setpoints with z outside [lo, hi] metres, the z model's range less a margin, are refused (lo = hi: no limit)",
    "frame_id": "frame of positions and setpoints",
    "initial_setpoint_m": "setpoint before any is received, metres",
    "max_measurement_age_s": "positions stamped longer ago than this are dropped as stale (counted), s; 0: never (a backlog is never worth answering)",
    "setpoint_max_speed_m_per_s": "the reference follows a new setpoint in a straight line at most this fast, m/s (reference_shaper); .inf: jumps",
    "lateral_law": "mode 'lateral': the law of x and y, 'proportional' or 'minimum_variance' (with its gain above)",
    "pull_down_force_n": "mode 'lateral': constant force along -z of the measurement frame, N (at most half the capacity along -z)",
    "inverse_model": "force to currents: 'exact' (the six-pole model inverted by Newton's method, the whole workspace; "
                     "eq. 9 outside it, flagged) or 'linearised' (the paper's eq. 9 about the centre)",
    "disturbance_rejection": "modes proportional and minimum_variance: add the disturbance observer, so that a constant force "
                             "(buoyant weight, drift) leaves no steady offset (std +1.5 % at the default time constant)",
    "disturbance_observer_time_constant_s": "time constant tau of the disturbance observer's filter, s (settling about 4 tau)",
    "delay_model": "minimum variance: 'fixed' (the paper's law, every frame taken as delay_steps old) or 'measured' "
                   "(the delay-aware law: the predictor runs over each frame's measured delay, from its exposure stamp, "
                   "and the forces held since; not with disturbance_rejection)",
    "max_delay_steps": "frames older than this many ticks (exposure to the tick the command acts on) are refused as too old "
                       "(counted), which bounds the delay estimate of delay_model 'measured'",
    "law_history": "delay_model 'measured': 'applied' (the forces in the law's history are what the coil output reports it applied "
                   "on /hexapole/coil_currents/applied: zero current in its safe state, a held command) or 'commanded' (the law "
                   "assumes its own commands were applied)",
}
LIVE_PARAMETERS = {"mode", "proportional_gain_n_per_m", "minimum_variance_gain_n_per_m", "allow_unstable_gain", "setpoint_max_speed_m_per_s",
                   "lateral_law", "pull_down_force_n", "inverse_model", "disturbance_rejection", "disturbance_observer_time_constant_s", "delay_model",
                   "law_history"}
READ_ONLY = set(DEFAULTS) - LIVE_PARAMETERS  # the parameter descriptors say so (ros2 param describe)
# (lowest, highest) in the parameter's unit, declared as Floating/IntegerRange: the physically meaningful span;
# check() below adds the rules that depend on other parameters (the stability bound, the force capacity).
RANGES = {
    "proportional_gain_n_per_m": (0.0, 1e-3),
    "minimum_variance_gain_n_per_m": (0.0, 1e-3),
    "delay_steps": (0, 20),
    "max_delay_steps": (1, 100),
    "sample_time_s": (1e-6, 10.0),
    "drag_n_s_per_m": (1e-12, 1e-3),
    "force_gain_n": (1e-18, 1e-6),
    "max_current_a": (1e-3, 100.0),
    "setpoint_max_speed_m_per_s": (0.0, float("inf")),
    "max_measurement_age_s": (0.0, 10.0),
    "pull_down_force_n": (0.0, 1e-9),
}




def stability_bound(law: str, params: dict) -> float:
    """The discrete-model stability bound (N/m) for a law under these parameters."""
    return paper_stability_bound_n_per_m(law, int(params["delay_steps"]), params["sample_time_s"], params["drag_n_s_per_m"])


def check(params: dict) -> str | None:
    """Why a parameter set is refused, or None when it is acceptable."""
    if params["mode"] not in MODES:
        return f"mode {params['mode']!r} is not one of {MODES}"
    for law, key in ((PROPORTIONAL, "proportional_gain_n_per_m"), (MINIMUM_VARIANCE, "minimum_variance_gain_n_per_m")):
        gain = params[key]
        if not (isinstance(gain, (int, float)) and np.isfinite(gain) and gain >= 0):
            return f"{key} must be finite and >= 0, got {gain!r}"
        bound = stability_bound(law, params)
        if gain >= bound and not params["allow_unstable_gain"]:
            return f"{key} = {gain:.4g} N/m is above the stability bound {bound:.4g} N/m (set allow_unstable_gain to override)"
    speed = params["setpoint_max_speed_m_per_s"]
    if not (isinstance(speed, (int, float)) and speed > 0):
        return f"setpoint_max_speed_m_per_s must be > 0 (.inf for no shaping), got {speed!r}"
    if params["lateral_law"] not in LATERAL_LAWS:
        return f"lateral_law {params['lateral_law']!r} is not one of {LATERAL_LAWS}"
    pull = params["pull_down_force_n"]
    if not (isinstance(pull, (int, float)) and np.isfinite(pull) and pull >= 0):
        return f"pull_down_force_n must be finite and >= 0, got {pull!r}"
    if params["inverse_model"] not in INVERSE_MODELS:
        return f"inverse_model {params['inverse_model']!r} is not one of {INVERSE_MODELS}"
    tau = params["disturbance_observer_time_constant_s"]
    if not (isinstance(tau, (int, float)) and np.isfinite(tau) and tau >= params["sample_time_s"]):
        return f"disturbance_observer_time_constant_s must be finite and at least sample_time_s, got {tau!r}"
    if params["delay_model"] not in DELAY_MODELS:
        return f"delay_model {params['delay_model']!r} is not one of {DELAY_MODELS}"
    if params["law_history"] not in LAW_HISTORIES:
        return f"law_history {params['law_history']!r} is not one of {LAW_HISTORIES}"
    if params["delay_model"] == MEASURED_DELAY and params["disturbance_rejection"]:
        return "delay_model 'measured' does not combine with disturbance_rejection"
    if not int(params["delay_steps"]) <= int(params["max_delay_steps"]):
        return f"max_delay_steps {params['max_delay_steps']} is below delay_steps {params['delay_steps']}"
    if params["mode"] == LATERAL and make_inverse_model(params).allocate(np.array([0.0, 0.0, -2.0 * pull]), np.zeros(3)).saturated:
        return f"pull_down_force_n = {pull:.3g} N leaves less than half the force capacity along -z at the centre"
    return None


def make_inverse_model(params: dict) -> InverseForceModel:
    """The inverse model named by `inverse_model` (exact or linearised) with these gains and this workspace."""
    return make_named_inverse_model(params["inverse_model"], params["force_gain_n"], params["max_current_a"], tuple(params["bias"]),
                                    tuple(params["workspace_half_width_m"]))


def make_servo(params: dict, inverse_model: InverseForceModel | None = None) -> VisualServo:
    """The servo these parameters describe (raises ValueError if they are refused)."""
    problem = check(params)
    if problem:
        raise ValueError(problem)
    law = params["lateral_law"] if params["mode"] == LATERAL else params["mode"]
    gain = params["proportional_gain_n_per_m"] if law == PROPORTIONAL else params["minimum_variance_gain_n_per_m"]
    observer = float(params["disturbance_observer_time_constant_s"]) if params["disturbance_rejection"] else 0.0
    return VisualServo(params["mode"], gain, inverse_model or make_inverse_model(params), int(params["delay_steps"]),
                       lateral_law=params["lateral_law"], pull_down_force_n=float(params["pull_down_force_n"]),
                       observer_time_constant_s=observer, drag_n_s_per_m=float(params["drag_n_s_per_m"]),
                       sample_time_s=float(params["sample_time_s"]), delay_model=params["delay_model"],
                       max_delay_steps=int(params["max_delay_steps"]), law_history=params["law_history"])
