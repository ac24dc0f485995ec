"""The exact theory of the simulated loop for a given simulator and controller: what a run should measure.

Wraps hexapole_control.closed_loop_theory (exposure averaging, the two-step
delay, measurement noise, the actuator's anti-spring) with the parameters the
simulator and the controller nodes start with, so every experiment compares
against the same numbers. No rclpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hexapole_control import controller_parameters
from hexapole_control.actuator_geometry import ROTATION_ACTUATION_TO_MEASUREMENT
from hexapole_control.closed_loop_theory import (
    LoopModel, loop_statistics, measurement_frame_random_delay_statistics, measurement_frame_statistics_of_models, random_delay_statistics,
)
from hexapole_control.stability import PROPORTIONAL

from . import simulator_parameters


@dataclass(frozen=True)
class LoopExpectation:
    model: LoopModel  # one axis's law, gain, timing (noise and anti-spring: the axis-mean values)
    measured_std_m: np.ndarray  # (3,) measurement frame, exact
    true_std_m: np.ndarray  # (3,)

    def std_standard_error_m(self, n_samples: int) -> float:
        """Standard error (m) of one axis's sample std over n_samples consecutive frames (axis-mean model)."""
        return loop_statistics(self.model).std_standard_error(n_samples)


def loop_model(p_sim: dict, p_ctrl: dict, law: str | None = None, gain_n_per_m: float | None = None,
               anti_spring_n_per_m: np.ndarray | None = None) -> LoopModel:
    """One axis of the loop these node parameters describe (law and gain default to the controller's)."""
    law = law or p_ctrl["mode"]
    if gain_n_per_m is None:
        gain_n_per_m = p_ctrl["proportional_gain_n_per_m"] if law == PROPORTIONAL else p_ctrl["minimum_variance_gain_n_per_m"]
    plant = simulator_parameters.make_plant(p_sim)
    kappa = controller_parameters.make_inverse_model(p_ctrl).anti_spring_n_per_m() if anti_spring_n_per_m is None else anti_spring_n_per_m
    return LoopModel(law, float(gain_n_per_m), plant.drag, plant.bead.diffusion_m2_per_s, p_sim["sample_time_s"],
                     int(p_sim["measurement_delay_steps"]), p_sim["exposure_time_s"],
                     float(np.mean(p_sim["measurement_noise_m"])), float(np.mean(kappa)))


def expected_loop(p_sim: dict, p_ctrl: dict, law: str | None = None, gain_n_per_m: float | None = None) -> LoopExpectation:
    """Exact stationary std per measurement axis (and the axis-mean model for standard errors)."""
    return expected_loops(p_sim, p_ctrl, law, [gain_n_per_m])[0]


def expected_loops(p_sim: dict, p_ctrl: dict, law: str | None, gains_n_per_m) -> list[LoopExpectation]:
    """expected_loop at each gain (N/m; None: the controller's), in one batched recursion: a theory curve."""
    kappa = controller_parameters.make_inverse_model(p_ctrl).anti_spring_n_per_m()
    models = [loop_model(p_sim, p_ctrl, law, gain, kappa) for gain in gains_n_per_m]
    statistics = measurement_frame_statistics_of_models(models, kappa, p_sim["measurement_noise_m"], ROTATION_ACTUATION_TO_MEASUREMENT)
    return [LoopExpectation(model, np.sqrt(np.diag(cov_m)), np.sqrt(np.diag(cov_x))) for model, (cov_m, cov_x) in zip(models, statistics)]


def expected_random_delay_loop(p_sim: dict, p_ctrl: dict, delay_probabilities: dict, delay_model: str | None = None,
                               law_history: str | None = None) -> LoopExpectation:
    """The same for delays (ticks from exposure to action) drawn i.i.d. per tick, {d: p}: the minimum-variance law,
    the paper's ('fixed') or the delay-aware ('measured', the default: the controller's delay_model). With the coil
    output's faults the keys are (d, mode) (closed_loop_theory.output_fault_probabilities), and law_history (default
    the controller's) says whether the law's history holds what was applied or what it commanded."""
    delay_model = delay_model or p_ctrl["delay_model"]
    law_history = law_history or p_ctrl["law_history"]
    kappa = controller_parameters.make_inverse_model(p_ctrl).anti_spring_n_per_m()
    model = loop_model(p_sim, p_ctrl, anti_spring_n_per_m=kappa)
    cov_m, cov_x = measurement_frame_random_delay_statistics(model, kappa, p_sim["measurement_noise_m"], ROTATION_ACTUATION_TO_MEASUREMENT,
                                                             delay_probabilities, delay_model, law_history)
    return RandomDelayExpectation(model, np.sqrt(np.diag(cov_m)), np.sqrt(np.diag(cov_x)), dict(delay_probabilities), delay_model, law_history)


@dataclass(frozen=True)
class RandomDelayExpectation(LoopExpectation):
    delay_probabilities: dict = None
    delay_model: str = "measured"
    law_history: str = "applied"

    def std_standard_error_m(self, n_samples: int) -> float:
        """Standard error (m) of one axis's sample std over n_samples consecutive frames (axis-mean model, Gaussian approximation)."""
        return random_delay_statistics(self.model, self.delay_probabilities, self.delay_model,
                                       law_history=self.law_history).std_standard_error(n_samples)


def defaults() -> tuple[dict, dict]:
    """The simulator's and the controller's default parameters."""
    return dict(simulator_parameters.DEFAULTS), dict(controller_parameters.DEFAULTS)

