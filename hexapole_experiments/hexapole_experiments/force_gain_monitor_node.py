"""Force-gain monitor node: k_Ihat from the running closed-loop spectrum, on /diagnostics (force_gain_monitor.py).

    python -m hexapole_experiments.force_gain_monitor_node --ros-args -p window_s:=60.0 -p force_gain_n:=0.53e-12

Subscribes /hexapole/controller/status (the deviation from the reference is
minus the error, with the law and gain the controller used). Every update
(about 5 s, once a full window is in) it publishes on /diagnostics the
estimate `force_gain_n`, its standard error `force_gain_se_n`, the configured
value and the deviation in standard errors, at level WARN (and a log warning)
when that deviation has exceeded `threshold_se`, on one side, for `confirm_s`
(half a window by default), else OK. The loop is described by
the parameters below (the simulator's and the controller's defaults: on a
rig, set them to the rig's timing, bead and calibration). Not part of
scripts/run-graph by default; start it beside a running graph.
"""

from __future__ import annotations

import numpy as np
from hexapole_msgs.msg import ControllerStatus
from rclpy.node import Node

from hexapole_control import controller_parameters
from hexapole_common.ros_conventions import CONTROL_QOS, TOPIC_CONTROLLER_STATUS, declare_parameters, msg_to_time, point_to_array
from hexapole_common.ros_diagnostics import OK, WARN, NodeDiagnostics
from hexapole_sim import simulator_parameters

from .force_gain_monitor import DEFAULT_CONFIRM_S, DEFAULT_THRESHOLD_SE, DEFAULT_UPDATE_PERIOD_S, DEFAULT_WINDOW_S, ForceGainMonitor
from hexapole_common.node_runner import run_node

LOOP_KEYS_SIM = ("sample_time_s", "exposure_time_s", "measurement_delay_steps", "measurement_noise_m",
                 "bead_radius_m", "bead_density_kg_m3", "viscosity_pa_s", "temperature_k")
LOOP_KEYS_CTRL = ("force_gain_n", "max_current_a", "bias")
DEFAULTS = {
    "window_s": DEFAULT_WINDOW_S,
    "update_period_s": DEFAULT_UPDATE_PERIOD_S,
    "threshold_se": DEFAULT_THRESHOLD_SE,
    "confirm_s": DEFAULT_CONFIRM_S,
    **{k: simulator_parameters.DEFAULTS[k] for k in LOOP_KEYS_SIM},
    **{k: controller_parameters.DEFAULTS[k] for k in LOOP_KEYS_CTRL},
}
DESCRIPTIONS = {
    "window_s": "sliding window of the fit, s (rounded to whole 256-sample PSD blocks)",
    "update_period_s": "time between estimates, s (rounded to whole blocks)",
    "threshold_se": "warn when the estimate is this many standard errors from force_gain_n",
    "confirm_s": "... and has stayed beyond that, on one side, for this long, s (rounded to whole updates; 0: at once)",
    "force_gain_n": "the controller's configured k_Ihat, N (what the estimate is compared with)",
}


class ForceGainMonitorNode(Node):
    def __init__(self) -> None:
        super().__init__("hexapole_force_gain_monitor")
        self.params = declare_parameters(self, DEFAULTS, DESCRIPTIONS)
        p_sim = {**simulator_parameters.DEFAULTS, **{k: self.params[k] for k in LOOP_KEYS_SIM}}
        p_ctrl = {**controller_parameters.DEFAULTS, **{k: self.params[k] for k in LOOP_KEYS_CTRL}}
        self.monitor = ForceGainMonitor(p_sim, p_ctrl, self.params["window_s"], self.params["update_period_s"], self.params["threshold_se"],
                                        confirm_s=self.params["confirm_s"])
        self.create_subscription(ControllerStatus, TOPIC_CONTROLLER_STATUS, self._on_status, CONTROL_QOS)
        self.diagnostics = NodeDiagnostics(self, self._values, self._level)
        self.get_logger().info(f"monitoring k_Ihat = {p_ctrl['force_gain_n']:.4g} N over {self.monitor.window * self.monitor.sample_time_s:.1f} s windows")

    def _on_status(self, msg: ControllerStatus) -> None:
        self.diagnostics.tick()
        observer = bool(np.any(point_to_array(msg.disturbance_force_n) != 0.0))
        estimate = self.monitor.add(msg_to_time(msg.header.stamp), -point_to_array(msg.error_m), msg.mode, msg.gain_n_per_m,
                                    point_to_array(msg.setpoint_m), observer)
        if estimate is not None:
            text = (f"k_Ihat {estimate.force_gain_n * 1e12:.4f} +- {estimate.force_gain_se_n * 1e12:.4f} pN "
                    f"(configured {estimate.configured_force_gain_n * 1e12:.4f} pN, {estimate.deviation_in_se:+.1f} SE)")
            # two call sites: rclpy refuses a change of severity between calls of one site
            if estimate.warning:
                self.get_logger().warning(text)
            else:
                self.get_logger().info(text)

    def _values(self) -> dict:
        last = self.monitor.last
        if last is None:
            return {"force_gain_n": "", "force_gain_se_n": "", "configured_force_gain_n": str(self.monitor.configured_force_gain_n)}
        return {"force_gain_n": f"{last.force_gain_n:.6g}", "force_gain_se_n": f"{last.force_gain_se_n:.3g}",
                "configured_force_gain_n": f"{last.configured_force_gain_n:.6g}", "deviation_se": f"{last.deviation_in_se:.2f}",
                "estimate_time_s": f"{last.time_s:.3f}", "window_samples": str(last.window_samples)}

    def _level(self) -> tuple[int, str]:
        last = self.monitor.last
        if last is None:
            return OK, "waiting for a full window of a steady hold"
        if last.warning:
            return WARN, f"k_Ihat is {last.deviation_in_se:+.1f} SE from the configured value"
        return OK, f"k_Ihat consistent with the configured value ({last.deviation_in_se:+.1f} SE)"


def main(args=None) -> None:
    run_node(ForceGainMonitorNode, args)


if __name__ == "__main__":
    main()
