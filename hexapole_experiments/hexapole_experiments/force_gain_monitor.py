"""Force-gain monitoring (beyond the paper): k_Ihat from the running closed-loop spectrum, with a warning.

While the bead is held, the PSD of its deviation from the reference depends on
the actuator's true force gain: the controller scales every force by
k_Ihat,true / k_Ihat,configured, which for the P and minimum-variance laws is
exactly a change of the law's gain K (C(q) is linear in K). Over a sliding
window of the last `window_s` seconds the monitor fits the exact discrete
model (psd_fit.fit_discrete_psd, the fit of the force calibration, with the
running law) to each measurement axis, turns the fitted K into k_Ihat
(psd_fit.force_gain_n, eq. 12) and combines the axes by inverse-variance
weighting (force_calibration.inverse_variance_mean). It warns when the
estimate is more than `threshold_se` standard errors from the configured
value.

Why here and not in hexapole_control: the fit lives in hexapole_experiments,
which imports hexapole_control, never the reverse; the monitor is an
observer of the loop, not part of it, so it sits beside the fit (and its node,
force_gain_monitor_node.py, beside the other experiment tools).

The window restarts whenever the law, its gain or the reference changes (the
spectrum of a move is not that of a hold) and is not fitted with the
disturbance observer on (its loop is not a rescaled plain law). Detection
time: with a relative standard error s of one full window, a step of the true
gain by a fraction g is flagged once a share phi ~ threshold s / g of the
window holds new data (the fitted K moves about linearly with the share), so
after about phi window_s, at the latest after one full window (then the
deviation is g / s standard errors: s = 0.77 % at the default 60 s window
under minimum variance, so 13 SE for 10 %, phi = 0.23, about 14 s).
False alarms: at the true gain each independent window exceeds 3 SE with
probability 0.27 %, so over a time T about 1 - 0.9973^(T / window_s) (2.7 %
over 10 minutes at 60 s; 8 % with 20 s windows, which is why the default is
the longer window: detection is only sqrt(3) times slower).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from hexapole_control.stability import MINIMUM_VARIANCE, PROPORTIONAL

from .force_calibration import BINS_PER_DECADE, inverse_variance_mean, sampled_loop
from .psd import blocked_psd
from .psd_fit import fit_discrete_psd, force_gain_n

DEFAULT_WINDOW_S = 60.0
DEFAULT_UPDATE_PERIOD_S = 5.0
DEFAULT_THRESHOLD_SE = 3.0
MONITOR_BLOCK_LENGTH = 256
"""Samples per PSD block (1.28 s at 200 Hz), as the force calibration."""


@dataclass(frozen=True)
class ForceGainEstimate:
    """One fit over the window ending at time_s."""

    time_s: float
    force_gain_n: float  # k_Ihat estimated, N
    force_gain_se_n: float  # its standard error, N
    configured_force_gain_n: float  # the controller's k_Ihat, N
    window_samples: int
    threshold_se: float

    @property
    def deviation_in_se(self) -> float:
        """(estimate - configured) / standard error."""
        return (self.force_gain_n - self.configured_force_gain_n) / self.force_gain_se_n

    @property
    def warning(self) -> bool:
        return abs(self.deviation_in_se) > self.threshold_se


class ForceGainMonitor:
    """Feed one tick at a time (`add`); every update_period_s of a full window it returns a ForceGainEstimate.

    The window and the update period are rounded to whole PSD blocks (60 s -> 47 blocks, 60.2 s; 5 s -> 4 blocks, 5.12 s).
    """

    def __init__(self, p_sim: dict, p_ctrl: dict, window_s: float = DEFAULT_WINDOW_S, update_period_s: float = DEFAULT_UPDATE_PERIOD_S,
                 threshold_se: float = DEFAULT_THRESHOLD_SE, block_length: int = MONITOR_BLOCK_LENGTH) -> None:
        self.sample_time_s = float(p_sim["sample_time_s"])
        # whole blocks, on a grid fixed at the window's restart: successive windows share their blocks
        # exactly (a shifted partition of the same data would move the estimate by about one SE)
        self.window = block_length * int(round(window_s / self.sample_time_s / block_length))
        self.update_every = block_length * max(1, int(round(update_period_s / self.sample_time_s / block_length)))
        if self.window < 4 * block_length:
            raise ValueError(f"window_s = {window_s} s holds fewer than four PSD blocks of {block_length} samples")
        if not threshold_se > 0:
            raise ValueError(f"threshold_se must be positive, got {threshold_se!r}")
        self.threshold_se, self.block_length = float(threshold_se), int(block_length)
        self.configured_force_gain_n = float(p_ctrl["force_gain_n"])
        self._loops = {law: [sampled_loop(p_sim, p_ctrl, axis, law) for axis in range(3)] for law in (PROPORTIONAL, MINIMUM_VARIANCE)}
        self._samples: deque = deque(maxlen=self.window)
        self._state: tuple | None = None
        self._since_update = 0
        self.last: ForceGainEstimate | None = None

    def add(self, time_s: float, deviation_m: np.ndarray, law: str, gain_n_per_m: float, reference_m: np.ndarray,
            observer: bool = False) -> ForceGainEstimate | None:
        """One control tick: the measured deviation from the reference (3,), metres, and the loop it ran under."""
        state = (law, float(gain_n_per_m), tuple(np.round(np.asarray(reference_m, dtype=float), 12)), bool(observer))
        usable = law in self._loops and not observer and gain_n_per_m > 0 and np.all(np.isfinite(deviation_m))
        if state != self._state or not usable:
            self._samples.clear()
            self._since_update = 0
            self._state = state
            if not usable:
                return None
        self._samples.append(np.asarray(deviation_m, dtype=float))
        self._since_update += 1
        if len(self._samples) < self.window or self._since_update < self.update_every:
            return None
        self._since_update = 0
        self.last = self.estimate(np.array(self._samples), law, float(gain_n_per_m), time_s)
        return self.last

    def estimate(self, deviation_m: np.ndarray, law: str, gain_n_per_m: float, time_s: float = 0.0) -> ForceGainEstimate:
        """k_Ihat from a record (N, 3) of the deviation under `law` at gain_n_per_m."""
        values, errors = [], []
        for loop in self._loops[law]:
            psd = blocked_psd(deviation_m[:, loop.axis], self.sample_time_s, self.block_length, bins_per_decade=BINS_PER_DECADE)
            fit = fit_discrete_psd(psd, loop, gain_guess_n_per_m=gain_n_per_m)
            value, error = force_gain_n(fit, gain_n_per_m, self.configured_force_gain_n)
            values.append(value)
            errors.append(error)
        k, se = inverse_variance_mean(np.array(values), np.array(errors))
        return ForceGainEstimate(float(time_s), k, se, self.configured_force_gain_n, deviation_m.shape[0], self.threshold_se)

