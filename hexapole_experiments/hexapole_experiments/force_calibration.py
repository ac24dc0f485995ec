"""Force-gain calibration from the PSD of P-controlled Brownian motion (Sec. IV-C): k_Ihat with its standard error.

Per measurement axis: the blocked PSD of the measured deviation (psd.py),
fitted with the exact discrete model and with eq. (15) (psd_fit.py); the
fitted K_p over the controller's digital gain k_p = K_p,commanded /
k_Ihat,model is the actuator's true force gain (eq. 12). The three axes are
combined by inverse-variance weighting.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hexapole_control import controller_parameters
from hexapole_control.actuator_geometry import ROTATION_ACTUATION_TO_MEASUREMENT
from hexapole_control.stability import PROPORTIONAL
from hexapole_sim import simulator_parameters

from .psd import blocked_psd
from .psd_fit import PsdFit, SampledLoop, fit_continuous_psd, fit_discrete_psd, force_gain_n

BLOCK_LENGTH = 256  # samples: 1.28 s blocks, 0.78 Hz resolution
BINS_PER_DECADE = 20.0


@dataclass(frozen=True)
class ForceGainCalibration:
    discrete: list[PsdFit]  # per measurement axis
    continuous: list[PsdFit]
    force_gain_n: np.ndarray  # (3,) k_Ihat per axis from the discrete fits, N
    force_gain_se_n: np.ndarray  # (3,)
    combined_n: float  # inverse-variance mean over the axes
    combined_se_n: float
    continuous_force_gain_n: np.ndarray  # (3,) the same from eq. (15)


def sampled_loop(p_sim: dict, p_ctrl: dict, axis: int, law: str = PROPORTIONAL) -> SampledLoop:
    """The loop these parameters describe along one measurement axis, under `law` (P for the calibration)."""
    plant = simulator_parameters.make_plant(p_sim)
    kappa = controller_parameters.make_inverse_model(p_ctrl).anti_spring_n_per_m()
    return SampledLoop(plant.drag, plant.bead.diffusion_m2_per_s, p_sim["sample_time_s"], int(p_sim["measurement_delay_steps"]),
                       p_sim["exposure_time_s"], tuple(float(k) for k in kappa), tuple(p_sim["measurement_noise_m"]),
                       ROTATION_ACTUATION_TO_MEASUREMENT, axis, law)


def inverse_variance_mean(values: np.ndarray, standard_errors: np.ndarray) -> tuple[float, float]:
    """The inverse-variance weighted mean of independent estimates and its standard error."""
    weights = 1.0 / np.asarray(standard_errors, dtype=float) ** 2
    return float(np.sum(weights * np.asarray(values)) / np.sum(weights)), float(1.0 / np.sqrt(np.sum(weights)))


def calibrate(deviation_m: np.ndarray, commanded_gain_n_per_m: float, p_sim: dict, p_ctrl: dict,
              block_length: int = BLOCK_LENGTH) -> ForceGainCalibration:
    """k_Ihat from the deviation (N, 3) of a P-controlled bead at one commanded gain."""
    model_gain = float(p_ctrl["force_gain_n"])
    plant = simulator_parameters.make_plant(p_sim)
    discrete, continuous, k, se, kc = [], [], [], [], []
    for axis in range(3):
        psd = blocked_psd(deviation_m[:, axis], p_sim["sample_time_s"], block_length, bins_per_decade=BINS_PER_DECADE)
        loop = sampled_loop(p_sim, p_ctrl, axis)
        fit = fit_discrete_psd(psd, loop, gain_guess_n_per_m=commanded_gain_n_per_m)
        eq15 = fit_continuous_psd(psd, plant.drag, plant.bead.diffusion_m2_per_s, noise_m=float(p_sim["measurement_noise_m"][axis]),
                                  gain_guess_n_per_m=commanded_gain_n_per_m)
        discrete.append(fit)
        continuous.append(eq15)
        value, error = force_gain_n(fit, commanded_gain_n_per_m, model_gain)
        k.append(value)
        se.append(error)
        kc.append(force_gain_n(eq15, commanded_gain_n_per_m, model_gain)[0])
    k, se = np.array(k), np.array(se)
    return ForceGainCalibration(discrete, continuous, k, se, *inverse_variance_mean(k, se), np.array(kc))
