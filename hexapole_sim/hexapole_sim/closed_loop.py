"""The offline closed loop: plant, servo and output clamp in a plain Python loop.

This is the offline mode of the three ways the cores run (offline, lock-step graph, real-time graph; README "Layout"): fast, seeded, batched over independent
beads. The ROS graph runs the very same objects, one per node, with messages
in between; for one seed both give the same trajectory sample by sample.
Per tick k: the plant delivers frame k - d, the servo turns it into currents,
the clamp of the output node limits them, and the plant holds them until k + 1.
With output faults (output_faults.py) the output applies zero or held currents
at chosen ticks instead, and every applied current is reported to the servo
(servo.report_applied), as the output node's applied topic does in the graph.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from hexapole_control.output_safety import clamp_currents
from hexapole_control.servo import VisualServo

from .late_frames import LateFrames
from .output_faults import LOST, OutputFaults
from .plant import BeadPlant


@dataclass(frozen=True)
class LoopRecord:
    """Per-tick arrays of a run, shape (ticks, beads, ...), SI units."""

    time_s: np.ndarray  # (N,) tick times
    measured_m: np.ndarray  # (N, B, 3) position the controller saw at tick k (frame k - d)
    true_m: np.ndarray  # (N, B, 3) true bead position at tick k
    setpoint_m: np.ndarray  # (N, B, 3)
    currents_a: np.ndarray  # (N, B, 6) currents applied from tick k to k + 1
    applied_force_n: np.ndarray  # (N, B, 3) force the servo asked of the actuator after scaling
    saturated: np.ndarray  # (N, B) the law asked more than the capacity
    clamped: np.ndarray  # (N, B) the output clamp limited a current

    def save_npz(self, path, **metadata) -> None:
        """Write the record and metadata (stored as strings) to an .npz file."""
        np.savez_compressed(path, **{k: getattr(self, k) for k in self.__dataclass_fields__}, **{f"meta_{k}": str(v) for k, v in metadata.items()})


def run_offline_loop(
    plant: BeadPlant,
    servo: VisualServo,
    n_steps: int,
    current_limit_a: float,
    setpoint: Callable[[int], np.ndarray] | np.ndarray = np.zeros(3),
    late_frames: LateFrames | None = None,
    output_faults: OutputFaults | None = None,
) -> LoopRecord:
    """Run n_steps control ticks; `setpoint` is an array (3,) / (B, 3) or a function of the tick.

    late_frames: at chosen ticks the servo gets an older frame (late_frames.py) and is told its delay
    (the tick and the delay in ticks, as the controller node measures them from the stamps).
    output_faults: at chosen ticks the output applies zero or held currents, or the frame is LOST (no command; the output
    holds, then goes to zero); each applied current is reported to the servo (its law uses it with law_history 'applied')."""
    b = plant.batch
    out = {name: np.zeros((n_steps, b, width)) for name, width in (("measured_m", 3), ("true_m", 3), ("setpoint_m", 3), ("currents_a", 6), ("applied_force_n", 3))}
    saturated = np.zeros((n_steps, b), dtype=bool)
    clamped = np.zeros((n_steps, b), dtype=bool)
    times = np.zeros(n_steps)
    applied = np.zeros((b, 6))  # what the output applied over the tick before
    lost_run = 0  # frames of a lost bead in a row
    for k in range(n_steps):
        target = setpoint(plant.tick) if callable(setpoint) else setpoint
        frame = plant.measurement if late_frames is None else late_frames.deliver(plant.measurement)[0]
        measured = frame.position_m
        mode = output_faults.mode(plant.tick) if output_faults is not None else None
        lost_run = lost_run + 1 if mode == LOST else 0
        if mode == LOST:  # no command; the output answers the frame: held for lost_hold_frames, then its safe state
            currents = applied if lost_run <= output_faults.lost_hold_frames else np.zeros((b, 6))
            force = np.full((b, 3), np.nan)
        else:
            if late_frames is None and output_faults is None:
                command = servo.update(measured, target)
            else:
                command = servo.update(measured, target, tick=plant.tick, delay_steps=plant.tick - frame.frame_index)
            currents, clamped[k] = clamp_currents(command.allocation.currents_a, current_limit_a)
            currents = {"zero": np.zeros((b, 6)), "hold": applied}.get(mode, currents)
            force = command.allocation.applied_force_n
            saturated[k] = command.allocation.saturated
        if output_faults is not None:
            answered = None if mode == "zero" else frame.frame_index  # the watchdog answers no frame; a refusal and a lost frame do
            servo.report_applied(plant.tick, currents, answered)
        times[k] = plant.time_s
        out["measured_m"][k], out["true_m"][k], out["setpoint_m"][k] = measured, plant.position_m, target
        out["currents_a"][k], out["applied_force_n"][k] = currents, force
        applied = currents
        plant.step(currents)
    return LoopRecord(times, saturated=saturated, clamped=clamped, **out)
