"""The stamp of an answer in lock-step: the tick it belongs to, whatever order /clock and the data arrived in.

In lock-step the simulator publishes /clock = t_k and then the frame of tick k;
every answer to that frame (the controller's command and status, the output
node's applied currents) belongs to t_k. But /clock and the data travel on
different topics (and, with Fast DDS, possibly different transports), and
rclpy's time source reads /clock best-effort, so now and then a node handles
the frame before its clock shows t_k and would stamp the answer t_{k-1}: the
same seed would then give different stamps on a busy machine.

Within one run an answer's input stamp and its tick are a fixed lag apart
(the controller: the measurement delay, d t_s; the output node: zero, the
command is stamped with its tick). The largest lag seen so far is that lag
(a late clock only makes it look smaller), so

    stamp = max(clock now, input stamp + largest lag seen)

is the tick exactly. The lag is forgotten when the clock goes backwards (a
restarted simulator). Real time uses the clock as it is.

When the simulator hands over late frames (a frame one or two ticks older
than d, late_frames.py) the lag is no longer fixed and the largest seen would
stamp later answers in the future: the controller then gives the nominal lag
(d t_s, `lag_ns`), stamp = max(clock now, input stamp + d t_s), exact for
every on-time frame and for a late frame whenever /clock has arrived first.
"""

from __future__ import annotations


class AnswerStamp:
    """Stamps of answers in lock-step, in integer nanoseconds (exact), from the node's clock and the stamp of the input answered."""

    def __init__(self, lag_ns: int | None = None) -> None:
        self.lag_ns: int | None = lag_ns
        self._fixed = lag_ns is not None
        self._last_clock_ns: int | None = None

    def __call__(self, clock_now_ns: int, input_stamp_ns: int) -> int:
        if self._fixed:
            return max(clock_now_ns, input_stamp_ns + self.lag_ns)
        if self._last_clock_ns is not None and clock_now_ns < self._last_clock_ns:  # simulated time restarted
            self.lag_ns = None
        self._last_clock_ns = clock_now_ns
        lag = clock_now_ns - input_stamp_ns
        self.lag_ns = lag if self.lag_ns is None else max(self.lag_ns, lag)
        return max(clock_now_ns, input_stamp_ns + self.lag_ns)
