"""Safety layer between the controller and the coil amplifiers.

Invariants (docs/graph.md, safety): never a current beyond the configured limit,
never a NaN or an infinity, and a safe state (zero current, or a configured
hold) when commands stop arriving for longer than a timeout or the tracker
reports the bead lost. Every rejection is counted and carries a reason.

Amplifiers that must not see a current step can be given ramp_time_s > 0:
the output then moves linearly into the safe state (from the last output) and
out of it (towards the newest command) over that time. Every intermediate
value lies between two values already within the limit.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

N_COILS = 6


def clamp_currents(currents_a: np.ndarray, limit_a: float) -> tuple[np.ndarray, np.ndarray]:
    """Currents (..., 6) clipped to +-limit_a, and a (...,) mask of which were clipped."""
    currents = np.asarray(currents_a, dtype=float)
    clipped = np.clip(currents, -limit_a, limit_a)
    return clipped, np.any(clipped != currents, axis=-1)


@dataclass(frozen=True)
class OutputDecision:
    """What the amplifiers get now."""

    currents_a: np.ndarray  # (6,) amperes, finite and within the limit
    clamped: bool
    safe_state: bool
    reason: str


@dataclass
class SafetyCounters:
    accepted: int = 0
    clamped: int = 0
    rejected_non_finite: int = 0
    rejected_shape: int = 0
    rejected_stale: int = 0
    watchdog_trips: int = 0
    tracking_lost_trips: int = 0


@dataclass
class CoilOutputSafety:
    """Clamp, reject and watchdog; times in seconds on whatever clock the caller uses."""

    current_limit_a: float = 1.2
    command_timeout_s: float = 0.05
    safe_currents_a: tuple = (0.0,) * N_COILS
    ramp_time_s: float = 0.0
    tracking_lost_timeout_s: float = 0.0
    counters: SafetyCounters = field(default_factory=SafetyCounters)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.current_limit_a) and self.current_limit_a > 0):
            raise ValueError(f"current_limit_a must be finite and positive, got {self.current_limit_a!r}")
        if not (np.isfinite(self.command_timeout_s) and self.command_timeout_s > 0):
            raise ValueError(f"command_timeout_s must be finite and positive, got {self.command_timeout_s!r}")
        safe = np.asarray(self.safe_currents_a, dtype=float)
        if safe.shape != (N_COILS,) or not np.all(np.isfinite(safe)) or np.any(np.abs(safe) > self.current_limit_a):
            raise ValueError(f"safe_currents_a must be {N_COILS} finite currents within the limit, got {self.safe_currents_a!r}")
        if not (np.isfinite(self.ramp_time_s) and self.ramp_time_s >= 0):
            raise ValueError(f"ramp_time_s must be finite and >= 0, got {self.ramp_time_s!r}")
        if not (np.isfinite(self.tracking_lost_timeout_s) and self.tracking_lost_timeout_s >= 0):
            raise ValueError(f"tracking_lost_timeout_s must be finite and >= 0, got {self.tracking_lost_timeout_s!r}")
        self._lost_since: float | None = None
        self._safe = safe
        self._last_command_time: float | None = None
        self._command = safe.copy()  # the newest accepted (clamped) command
        self._ramp: tuple[str, np.ndarray, float] | None = None  # ('to_safe' | 'from_safe', start currents, start time)
        self._output = self._safe_decision("no command yet")

    @property
    def ramping(self) -> bool:
        return self._ramp is not None

    def _ramped(self, target: np.ndarray, now_s: float) -> np.ndarray:
        """Currents on the way from the ramp's start to target at now_s; ends the ramp when there."""
        _, start, t0 = self._ramp
        fraction = min(1.0, max(0.0, (now_s - t0) / self.ramp_time_s))
        if fraction >= 1.0:
            self._ramp = None
        return start + fraction * (target - start)

    def _enter_safe(self, reason: str, now_s: float | None) -> OutputDecision:
        if self.ramp_time_s > 0 and now_s is not None:
            self._ramp = ("to_safe", self._output.currents_a.copy(), now_s)
            currents = self._ramped(self._safe, now_s)
            self._output = OutputDecision(currents, False, True, reason + f" (ramping to the safe currents over {self.ramp_time_s} s)")
        else:
            self._ramp = None
            self._output = self._safe_decision(reason)
        return self._output

    @property
    def output(self) -> OutputDecision:
        return self._output

    def _safe_decision(self, reason: str) -> OutputDecision:
        return OutputDecision(self._safe.copy(), False, True, reason)

    def on_command(self, currents_a, now_s: float, stamp_s: float | None = None) -> tuple[OutputDecision, str | None]:
        """Apply a command; returns the decision and a rejection reason (None when accepted).

        stamp_s: when the command was computed (its header stamp, same clock as now_s). A
        command stamped further than the watchdog timeout from now is refused as stale: a
        backlog of old commands must never reach the coils, nor keep the watchdog from
        tripping; one from the future means a clock that is not the loop's (clocks of a
        two-machine rig must agree to better than the timeout).
        """
        currents = np.asarray(currents_a, dtype=float)
        if stamp_s is not None and abs(now_s - stamp_s) > self.command_timeout_s:
            self.counters.rejected_stale += 1
            return self._output, f"stale command, stamped {now_s - stamp_s:+.3f} s from now (timeout {self.command_timeout_s} s)"
        if currents.shape != (N_COILS,):
            self.counters.rejected_shape += 1
            return self._output, f"expected {N_COILS} currents, got shape {currents.shape}"
        if not np.all(np.isfinite(currents)):
            self.counters.rejected_non_finite += 1
            return self._output, f"non-finite current in {currents.tolist()}"
        clipped, clamped_mask = clamp_currents(currents, self.current_limit_a)
        clamped = bool(clamped_mask)
        self.counters.accepted += 1
        self.counters.clamped += int(clamped)
        self._last_command_time = now_s
        self._command = clipped
        reason = f"clamped to +-{self.current_limit_a} A" if clamped else ""
        if self.ramp_time_s > 0 and (self._output.safe_state or (self._ramp and self._ramp[0] == "to_safe")):
            self._ramp = ("from_safe", self._output.currents_a.copy(), now_s)
        if self._ramp is not None and self._ramp[0] == "from_safe":
            out = self._ramped(clipped, now_s)
            reason = "; ".join(filter(None, (reason, "ramping out of the safe state" if self._ramp else "")))
            self._output = OutputDecision(out, clamped, False, reason)
        else:
            self._output = OutputDecision(clipped, clamped, False, reason)
        return self._output, None

    def on_tick(self, now_s: float) -> OutputDecision:
        """Watchdog: go to the safe state when the newest command is older than the timeout; advance ramps."""
        if self._ramp is not None:
            kind = self._ramp[0]
            target = self._safe if kind == "to_safe" else self._command
            self._output = OutputDecision(self._ramped(target, now_s), self._output.clamped, kind == "to_safe", self._output.reason)
        if self._output.safe_state:
            return self._output
        if self._last_command_time is None or now_s - self._last_command_time > self.command_timeout_s:
            self.counters.watchdog_trips += 1
            age = "never" if self._last_command_time is None else f"{now_s - self._last_command_time:.3f} s ago"
            return self._enter_safe(f"watchdog: last command {age} (timeout {self.command_timeout_s} s)", now_s)
        return self._output

    def on_tracking_status(self, tracking: bool, reason: str, now_s: float) -> OutputDecision | None:
        """A bead position's status: not usable (LOST, OUT_OF_RANGE, or LATERAL_ONLY when z is controlled) for
        tracking_lost_timeout_s (0: at once) means the safe state.

        Returns the new decision when it went to the safe state, else None.
        """
        if tracking:
            self._lost_since = None
            return None
        if self._lost_since is None:
            self._lost_since = now_s
        if self._output.safe_state or now_s - self._lost_since < self.tracking_lost_timeout_s:
            return None
        lasted = now_s - self._lost_since
        return self.on_tracking_lost(f"{reason} for {lasted:.3f} s" if lasted > 0 else reason, now_s)

    def enter_safe_state(self, reason: str, now_s: float | None = None) -> OutputDecision:
        """Go to the safe state for a reason of the caller's (e.g. commands of unknown origin); commands must resume it."""
        self._last_command_time = None
        if self._output.safe_state:
            return self._output
        return self._enter_safe(reason, now_s)

    def on_tracking_lost(self, reason: str, now_s: float | None = None) -> OutputDecision:
        """Go to the safe state at once (ramping from now_s if configured): the bead position is not usable."""
        self._last_command_time = None
        if self._output.safe_state:
            return self._output
        self.counters.tracking_lost_trips += 1
        return self._enter_safe(f"tracking: {reason}", now_s)
