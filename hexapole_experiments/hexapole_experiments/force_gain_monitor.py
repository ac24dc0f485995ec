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
gain by a fraction g first puts the estimate beyond the threshold once a share
phi ~ threshold s / g of the window holds new data (the fitted K moves about
linearly with the share), so after about phi window_s (s = 0.77 % at the
default 60 s window under minimum variance, so 13 SE for 10 %, phi = 0.23,
about 14 s). The warning is raised once the estimate has stayed beyond the
threshold, on the same side, for `confirm_s` (default half a window: 6 updates
of 5.12 s, 30.7 s), so a 10 % step is flagged after about phi window_s +
confirm_s = 45 s, within one window.

False alarms: why the confirmation. Successive estimates share all but 4 of
their 47 PSD blocks, so one 3 SE crossing somewhere among the 117 updates of
10 minutes is not rare: under the Gaussian approximation (each estimate a
moving sum of independent block contributions) some single estimate at the
true gain crosses 3 SE in 13 % of 10-minute records, 32 % if the standard
errors are 14 % optimistic, as measured over 48 independent windows. Asking
the crossing to persist over half a window lowers that to 0.8 % (2.8 % with
the optimistic SE); `python -m hexapole_experiments.force_gain_monitor`
prints that table (a Monte Carlo of the approximation).
"""

from __future__ import annotations

import argparse
import dataclasses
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
DEFAULT_CONFIRM_S = 30.0
"""The estimate must stay beyond the threshold this long (rounded to whole updates) before the warning, s."""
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
    beyond_for: int = 1
    """How many successive estimates, this one included, were beyond the threshold on the same side (0: this one is not)."""
    confirm_updates: int = 1
    """How many it takes to warn."""

    @property
    def deviation_in_se(self) -> float:
        """(estimate - configured) / standard error."""
        return (self.force_gain_n - self.configured_force_gain_n) / self.force_gain_se_n

    @property
    def beyond_threshold(self) -> bool:
        return abs(self.deviation_in_se) > self.threshold_se

    @property
    def warning(self) -> bool:
        """Beyond the threshold for confirm_updates successive estimates: the monitor's alarm."""
        return self.beyond_threshold and self.beyond_for >= self.confirm_updates


class ForceGainMonitor:
    """Feed one tick at a time (`add`); every update_period_s of a full window it returns a ForceGainEstimate.

    The window and the update period are rounded to whole PSD blocks (60 s -> 47 blocks, 60.2 s; 5 s -> 4 blocks, 5.12 s),
    confirm_s to whole updates (30 s -> 6 updates; 0 warns on the first estimate beyond the threshold).
    """

    def __init__(self, p_sim: dict, p_ctrl: dict, window_s: float = DEFAULT_WINDOW_S, update_period_s: float = DEFAULT_UPDATE_PERIOD_S,
                 threshold_se: float = DEFAULT_THRESHOLD_SE, block_length: int = MONITOR_BLOCK_LENGTH,
                 confirm_s: float = DEFAULT_CONFIRM_S) -> None:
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
        if not confirm_s >= 0:
            raise ValueError(f"confirm_s must be zero or positive, got {confirm_s!r}")
        self.confirm_updates = max(1, int(round(confirm_s / self.sample_time_s / self.update_every)))
        self._beyond: tuple[int, float] = (0, 0.0)  # (successive estimates beyond the threshold, their side)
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
            self._beyond = (0, 0.0)
            self._state = state
            if not usable:
                return None
        self._samples.append(np.asarray(deviation_m, dtype=float))
        self._since_update += 1
        if len(self._samples) < self.window or self._since_update < self.update_every:
            return None
        self._since_update = 0
        estimate = self.estimate(np.array(self._samples), law, float(gain_n_per_m), time_s)
        side = float(np.sign(estimate.deviation_in_se)) if estimate.beyond_threshold else 0.0
        count = self._beyond[0] + 1 if side != 0.0 and side == self._beyond[1] else int(side != 0.0)
        self._beyond = (count, side)
        self.last = dataclasses.replace(estimate, beyond_for=count, confirm_updates=self.confirm_updates)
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



def false_alarm_probability(window_blocks: int, update_blocks: int, confirm_updates: int, minutes: float = 10.0,
                            se_optimism: float = 1.0, trials: int = 20000, seed: int = 1) -> float:
    """P(some warning in `minutes` of record at the true gain), Gaussian approximation (Monte Carlo).

    Each estimate's deviation in SE is a moving sum of independent standard-normal block contributions over
    window_blocks, times se_optimism (the true spread over the fitted SE); updates every update_blocks blocks
    at 200 Hz and 256-sample blocks; a warning is confirm_updates successive estimates beyond 3 SE on one side.
    """
    rng = np.random.default_rng(seed)
    updates = int(minutes * 60.0 / (update_blocks * MONITOR_BLOCK_LENGTH * 0.005))
    noise = rng.standard_normal((trials, window_blocks + update_blocks * updates))
    sums = np.cumsum(np.pad(noise, ((0, 0), (1, 0))), axis=1)
    starts = np.arange(updates) * update_blocks
    z = se_optimism * (sums[:, starts + window_blocks] - sums[:, starts]) / np.sqrt(window_blocks)
    alarmed = np.zeros(trials, dtype=bool)
    for beyond in (z > DEFAULT_THRESHOLD_SE, z < -DEFAULT_THRESHOLD_SE):
        run = np.zeros(trials, dtype=int)
        for k in range(updates):
            run = np.where(beyond[:, k], run + 1, 0)
            alarmed |= run >= confirm_updates
    return float(alarmed.mean())


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m hexapole_experiments.force_gain_monitor",
                                     description="False-alarm probability of the k_Ihat warning over 10 minutes at the true gain "
                                                 "(Gaussian approximation of overlapping windows, Monte Carlo).")
    parser.add_argument("--trials", type=int, default=20000)
    args = parser.parse_args()
    window, update = 47, 4  # the defaults: 60 s and 5 s in 256-sample blocks at 200 Hz
    print("| confirm (updates) | P(false alarm in 10 min) | with SEs 14 % optimistic |")
    print("| --- | --- | --- |")
    for confirm in (1, 3, 6, 8):
        plain = false_alarm_probability(window, update, confirm, trials=args.trials)
        optimistic = false_alarm_probability(window, update, confirm, se_optimism=1.14, trials=args.trials)
        print(f"| {confirm}{' (default)' if confirm == 6 else ''} | {100 * plain:.2f} % | {100 * optimistic:.2f} % |")


if __name__ == "__main__":
    main()
