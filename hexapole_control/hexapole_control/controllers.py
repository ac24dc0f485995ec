"""Control laws on the feedback-linearised bead (paper Sec. IV).

After the inverse model the bead is a pure integrator with a d-step delay
(eq. 17): x_m(k) - x_m(k-1) = (t_s/gamma) q^d F(k-1) + eps(k). Both laws act
elementwise on arrays of any shape (axes, beads, noise channels), with gains
in N/m that may be arrays broadcasting against the error.

- Proportional (eq. 12): F(k) = K_p e(k).
- Minimum variance (eq. 18, generalised to d steps):
  F(k) = K (d+1) e(k) - sum_{i=1..d} F(k-i), i.e. C(q) = K (d+1) / (1 + q + ... + q^d);
  K = gamma / ((d+1) t_s) is the optimum, giving x_m(k) = eps(k) + ... + eps(k-d)
  and var(x_m) = (d+1) 2 k_B T t_s / gamma (eq. 20 for d = 2).

The history of the minimum-variance law holds the forces *applied* (after
scaling to the actuator's capacity), not the ones asked for, so that
saturation cannot wind it up.

Beyond the paper, disturbance rejection (`DisturbanceRejectingController`):
either law plus a disturbance observer. A constant force f (the buoyant
weight, a flow, a force-gain error) leaves the plain laws a steady offset
f / C(1) = f / K. The observer inverts the plant of eq. (17) on the measured
positions and the forces applied, d + 1 ticks apart,

    r(k)     = (gamma / t_s) (m(k) - m(k-1)) - F(k-1-d)      (= f + eps(k-d) gamma / t_s)
    f_hat(k) = f_hat(k-1) + alpha (r(k) - f_hat(k-1)),        alpha = 1 - exp(-t_s / tau)

and the law commands F(k) = F_law(k) - f_hat(k). The minimum-variance law's
history holds F + f_hat (the force that moves the bead once f is cancelled),
so its prediction of the forces in flight stays right. The observer reads
the measured position, not the error, so setpoint moves do not disturb it;
it reads the forces applied (after scaling), so saturation cannot wind it
up. Its exact theory (std, step response, offset) is closed_loop_theory's,
which runs these classes.

Beyond the paper, the delay-aware minimum-variance law
(`DelayAwareMinimumVarianceController`, controller parameter
`delay_model: measured`). The paper's law assumes every frame is d ticks old
when its command acts; a late frame (d + 1, d + 2) then meets a predictor
that counts too few forces in flight, and at a constant d = 3 the law
designed for d = 2 is unstable (pole radius 1.113 with exposure averaging, docs/realtime.md). Written as a predictor,
eq. (18) is F(k) = G (x_d - x_hat(k)) with G = K (d + 1) and

    x_hat(k) = m(k) + (1 / G) sum_{j = k - d_k .. k - 1} F(j)

(at the optimum G = gamma / t_s, x_hat is the prediction of x(k) from the frame
and the forces applied since its exposure). The delay-aware law takes d_k per
tick: the ticks from the frame's exposure to the tick its command acts on,
measured from the stamps (measured_delay.py), and F(j) the forces really
held over each tick j in between (a tick without a new command holds the
previous one, as the amplifiers do). A late frame is then a prediction over
a longer horizon (a slightly larger error), never a wrong one: at the optimal
gain and a point sample, x(k + 1) = eps(k - d_k) + ... + eps(k), stable for
any delay sequence. For a constant d_k = d it is the paper's law exactly.
The forces held are what the coil output reports it applied where it says
(zero in its safe state, a held command, a late one), our commands where it
has not reported yet (applied_force_history.py, `report_applied`).
"""

from __future__ import annotations

import numpy as np

from .applied_force_history import AppliedForceHistory
from .stability import MINIMUM_VARIANCE, PROPORTIONAL, stability_bound_n_per_m


def _gain_against(gain: np.ndarray, error: np.ndarray) -> np.ndarray:
    """A scalar gain as it is; a gain per bead (B,) against errors (B, 3) gets a trailing axis."""
    return gain[..., None] if gain.ndim and np.ndim(error) > gain.ndim else gain


class ProportionalController:
    """F = K_p e (eq. 12); gain in N/m."""

    law = PROPORTIONAL

    def __init__(self, gain_n_per_m, delay_steps: int = 2) -> None:
        self.gain_n_per_m = np.asarray(gain_n_per_m, dtype=float)
        self.delay_steps = int(delay_steps)

    def desired_force(self, error_m: np.ndarray, measured_m: np.ndarray | None = None) -> np.ndarray:
        """Force (N) asked for the position error e = x_d - x_m (m); the measured position is not used."""
        return _gain_against(self.gain_n_per_m, error_m) * np.asarray(error_m, dtype=float)

    def commit(self, applied_force_n: np.ndarray) -> None:
        """Record the force actually applied (the P law keeps no history)."""

    def reset(self) -> None:
        """Forget the history (none for the P law)."""

    @property
    def static_stiffness_n_per_m(self) -> np.ndarray:
        """Force per unit steady error; a constant force f leaves an offset f / stiffness."""
        return self.gain_n_per_m


class MinimumVarianceController:
    """C(q) = K (d+1) / (1 + q + ... + q^d) (eq. 18 for d = 2); gain K in N/m."""

    law = MINIMUM_VARIANCE

    def __init__(self, gain_n_per_m, delay_steps: int = 2) -> None:
        if int(delay_steps) < 1:
            raise ValueError(f"delay_steps must be >= 1, got {delay_steps!r}")
        self.gain_n_per_m = np.asarray(gain_n_per_m, dtype=float)
        self.delay_steps = int(delay_steps)
        self._history: list[np.ndarray] = []  # applied forces, newest first

    @staticmethod
    def optimal_gain_n_per_m(drag_n_s_per_m: float, sample_time_s: float, delay_steps: int = 2) -> float:
        """gamma / ((d+1) t_s): 1.76e-6 N/m for the paper's bead and d = 2."""
        return drag_n_s_per_m / ((delay_steps + 1) * sample_time_s)

    def desired_force(self, error_m: np.ndarray, measured_m: np.ndarray | None = None) -> np.ndarray:
        """Force (N) for the error e = x_d - x_m (m), minus the forces in flight; the measured position is not used."""
        force = _gain_against(self.gain_n_per_m, error_m) * (self.delay_steps + 1) * np.asarray(error_m, dtype=float)
        for past in self._history:
            force = force - past
        return force

    def commit(self, applied_force_n: np.ndarray) -> None:
        self._history.insert(0, np.array(applied_force_n, dtype=float))
        del self._history[self.delay_steps:]

    def reset(self) -> None:
        self._history.clear()

    @property
    def static_stiffness_n_per_m(self) -> np.ndarray:
        """C(q = 1) = K: a constant force f leaves a steady offset f / K."""
        return self.gain_n_per_m


class DelayAwareMinimumVarianceController:
    """The minimum-variance predictor over the measured delay (module doc); gain K in N/m as for the paper's law.

    Per tick: `at(tick, delay_steps)` names the tick the next command acts on and the frame's delay
    (ticks from its exposure to that tick); without it the tick advances by one at the nominal delay,
    which is the paper's law. The history (applied_force_history.py) maps ticks to the force that starts
    there (held until the next): our commands, replaced by what the coil output reports it applied
    (`report_applied`) when it reports something else (its safe state's zero current, a held command).
    """

    law = MINIMUM_VARIANCE

    def __init__(self, gain_n_per_m, delay_steps: int = 2, max_delay_steps: int = 10) -> None:
        if int(delay_steps) < 1 or int(max_delay_steps) < int(delay_steps):
            raise ValueError(f"need 1 <= delay_steps <= max_delay_steps, got {delay_steps!r}, {max_delay_steps!r}")
        self.gain_n_per_m = np.asarray(gain_n_per_m, dtype=float)
        self.delay_steps = int(delay_steps)  # nominal d: G = K (d + 1)
        self.max_delay_steps = int(max_delay_steps)
        self.history = AppliedForceHistory(self.max_delay_steps)
        self._tick: int | None = None  # tick of the next command
        self._delay = self.delay_steps
        self._last_command_tick: int | None = None

    def at(self, tick: int, delay_steps: int) -> None:
        """The next command acts on `tick`; its frame was exposed `delay_steps` ticks before (0 .. max_delay_steps)."""
        if not 0 <= int(delay_steps) <= self.max_delay_steps:
            raise ValueError(f"delay_steps must be in 0 .. {self.max_delay_steps}, got {delay_steps!r}")
        last = self._last_command_tick
        if last is not None and int(tick) < last:
            raise ValueError(f"tick {tick} is before the last commanded tick {last}: reset() first")
        self._tick, self._delay = int(tick), int(delay_steps)

    def held_force_n(self, tick: int) -> np.ndarray | float:
        """The force held over `tick` (N): the newest command or report starting at or before it (0 before any)."""
        return self.history.held_force_n(tick)

    def forces_in_flight_n(self, tick: int, delay_steps: int) -> np.ndarray | float:
        """Sum of the forces held over ticks tick - delay_steps .. tick - 1, N."""
        return self.history.forces_in_flight_n(tick, delay_steps)

    def _next(self) -> tuple[int, int]:
        if self._tick is not None:
            return self._tick, self._delay
        last = self._last_command_tick
        return (-1 if last is None else last) + 1, self.delay_steps

    def desired_force(self, error_m: np.ndarray, measured_m: np.ndarray | None = None) -> np.ndarray:
        """Force (N) for the error e = x_d - x_m (m) of a frame `delay` ticks old, minus the forces held since its exposure."""
        tick, delay = self._next()
        force = _gain_against(self.gain_n_per_m, error_m) * (self.delay_steps + 1) * np.asarray(error_m, dtype=float)
        return force - self.forces_in_flight_n(tick, delay)

    def commit(self, applied_force_n: np.ndarray, currents_a: np.ndarray | None = None) -> None:
        """Record the force applied from the command's tick on (after scaling), and the currents commanded for it (A),
        by which the output's report of this command is recognised."""
        tick, delay = self._next()
        self.history.command(tick, applied_force_n, currents_a, frame=tick - delay)
        self._tick, self._last_command_tick = None, tick

    def report_applied(self, tick: int, currents_a: np.ndarray, frame: int | None, force_of) -> str:
        """The coil output applied `currents_a` (A) from `tick` on, answering `frame` (None: no frame); force_of maps
        currents to the force (N) they give. Returns what it was (applied_force_history.AS_COMMANDED, HELD, OTHER)."""
        return self.history.report(tick, currents_a, frame, force_of)

    def reset(self) -> None:
        self.history.reset()
        self._tick, self._delay, self._last_command_tick = None, self.delay_steps, None

    @property
    def static_stiffness_n_per_m(self) -> np.ndarray:
        """K, as the paper's law: a constant force f leaves a steady offset f / K."""
        return self.gain_n_per_m


FIXED_DELAY, MEASURED_DELAY = "fixed", "measured"
DELAY_MODELS = (FIXED_DELAY, MEASURED_DELAY)


def observer_gain(sample_time_s: float, time_constant_s: float) -> float:
    """alpha = 1 - exp(-t_s / tau) of the disturbance observer's first-order filter (0 for tau = inf)."""
    return float(-np.expm1(-sample_time_s / time_constant_s))


class DisturbanceObserver:
    """Estimate f_hat (N) of a slowly varying force on the bead from measured positions and applied forces."""

    def __init__(self, drag_n_s_per_m: float, sample_time_s: float, time_constant_s: float, delay_steps: int = 2) -> None:
        for name, value in (("drag_n_s_per_m", drag_n_s_per_m), ("sample_time_s", sample_time_s), ("time_constant_s", time_constant_s)):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and positive, got {value!r}")
        self.mobility_inverse = drag_n_s_per_m / sample_time_s  # gamma / t_s, N s/m per s
        self.alpha = observer_gain(sample_time_s, time_constant_s)
        self.delay_steps = int(delay_steps)
        self.estimate_n: np.ndarray | float = 0.0
        self._previous_m: np.ndarray | None = None
        self._applied: list[np.ndarray] = []  # applied forces, newest first (d + 1 kept)

    def update(self, measured_m: np.ndarray) -> np.ndarray:
        """Take the newest measured position (m); returns f_hat (N)."""
        measured_m = np.array(measured_m, dtype=float)
        if self._previous_m is not None and len(self._applied) > self.delay_steps:
            raw = self.mobility_inverse * (measured_m - self._previous_m) - self._applied[self.delay_steps]
            self.estimate_n = self.estimate_n + self.alpha * (raw - self.estimate_n)
        self._previous_m = measured_m
        return np.broadcast_to(self.estimate_n, measured_m.shape).copy()

    def commit(self, applied_force_n: np.ndarray) -> None:
        self._applied.insert(0, np.array(applied_force_n, dtype=float))
        del self._applied[self.delay_steps + 1:]

    def reset(self) -> None:
        self.estimate_n, self._previous_m = 0.0, None
        self._applied.clear()


class DisturbanceRejectingController:
    """A plain law plus a disturbance observer: F = F_law(e) - f_hat (see the module doc)."""

    def __init__(self, law, observer: DisturbanceObserver) -> None:
        self.law, self.observer = law, observer
        self._estimate: np.ndarray | float = 0.0

    @property
    def gain_n_per_m(self) -> np.ndarray:
        return self.law.gain_n_per_m

    @property
    def delay_steps(self) -> int:
        return self.law.delay_steps

    def desired_force(self, error_m: np.ndarray, measured_m: np.ndarray | None = None) -> np.ndarray:
        if measured_m is None:
            raise ValueError("the disturbance observer needs the measured position")
        self._estimate = self.observer.update(measured_m)
        return self.law.desired_force(error_m) - self._estimate

    def commit(self, applied_force_n: np.ndarray) -> None:
        applied = np.asarray(applied_force_n, dtype=float)
        self.observer.commit(applied)
        self.law.commit(applied + self._estimate)

    def reset(self) -> None:
        self.law.reset()
        self.observer.reset()
        self._estimate = 0.0

    @property
    def disturbance_estimate_n(self) -> np.ndarray | float:
        """f_hat of the last tick, N."""
        return self._estimate

    @property
    def static_stiffness_n_per_m(self) -> float:
        """Infinite: a constant force leaves no steady offset."""
        return float("inf")


def make_controller(law: str, gain_n_per_m, delay_steps: int = 2, observer_time_constant_s: float = 0.0,
                    drag_n_s_per_m: float = 0.0, sample_time_s: float = 0.0, delay_model: str = FIXED_DELAY, max_delay_steps: int = 10):
    """The controller for a law name ('proportional' or 'minimum_variance'); with a disturbance
    observer when observer_time_constant_s > 0 (then drag and sample time are needed);
    delay_model 'measured': the delay-aware minimum-variance law (no observer)."""
    if delay_model not in DELAY_MODELS:
        raise ValueError(f"unknown delay model {delay_model!r}: use one of {DELAY_MODELS}")
    if delay_model == MEASURED_DELAY and law == MINIMUM_VARIANCE:
        if observer_time_constant_s > 0:
            raise ValueError("delay_model 'measured' does not combine with the disturbance observer")
        return DelayAwareMinimumVarianceController(gain_n_per_m, delay_steps, max_delay_steps)
    if law == PROPORTIONAL:
        plain = ProportionalController(gain_n_per_m, delay_steps)
    elif law == MINIMUM_VARIANCE:
        plain = MinimumVarianceController(gain_n_per_m, delay_steps)
    else:
        raise ValueError(f"unknown control law {law!r}: use {PROPORTIONAL!r} or {MINIMUM_VARIANCE!r}")
    if observer_time_constant_s > 0:
        return DisturbanceRejectingController(plain, DisturbanceObserver(drag_n_s_per_m, sample_time_s, observer_time_constant_s, delay_steps))
    return plain


def carry_history(source, target) -> bool:
    """Give `target` the state of `source` (the forces in flight, the observer's estimate and its last position) when it
    means the same there: the same law, delay and observer, so only gains or the observer's time constant changed.
    Returns whether it did; a P law has no history to carry."""
    if type(source) is not type(target) or source.delay_steps != target.delay_steps:
        return False
    if isinstance(target, DisturbanceRejectingController):
        if not carry_history(source.law, target.law):
            return False
        target.observer.estimate_n, target.observer._previous_m = source.observer.estimate_n, source.observer._previous_m
        target.observer._applied = list(source.observer._applied)
        target._estimate = source._estimate
    elif isinstance(target, MinimumVarianceController):
        target._history = list(source._history)
    elif isinstance(target, DelayAwareMinimumVarianceController):
        if source.max_delay_steps != target.max_delay_steps:
            return False
        target.history = source.history.copy()
        target._tick, target._delay, target._last_command_tick = source._tick, source._delay, source._last_command_tick
    return True


def paper_stability_bound_n_per_m(law: str, delay_steps: int, sample_time_s: float, drag_n_s_per_m: float) -> float:
    """Largest stable gain of the paper's point-sampled discrete model (3.26e-6 N/m for P, d = 2)."""
    return stability_bound_n_per_m(law, delay_steps, sample_time_s, drag_n_s_per_m, exposure_time_s=0.0)
