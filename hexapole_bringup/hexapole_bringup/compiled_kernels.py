"""Compile every numba kernel of the loop once, into numba's on-disk cache: `python -m hexapole_bringup.compiled_kernels`.

The tracker's radial kernels (hexapole_tracker.radial_kernels, z_model) and the
exact inverse force model (hexapole_control.exact_inverse_force_model) are
compiled by numba the first time any process of a checkout calls them, and
loaded from the cache beside their modules after that (about 0.3 s of CPU).
The compile itself costs about 7 s of CPU, 15-90 s of wall time on a loaded
2-core machine. Without this step the first tracker or controller of a fresh
checkout would pay it inside its first frame, while a lock-step simulator
waits `answer_timeout_s` for the answer, and a run would no longer be
reproducible from its seed. scripts/setup runs this module after the build.

It renders one small calibration (four z steps of ten frames) with the simulated camera,
builds a z model, tracks one frame, and calls the exact inverse within and
beyond its capacity: every code path that has a kernel.
"""

from __future__ import annotations

import time

import numpy as np

from hexapole_control import controller_parameters
from hexapole_sim.camera import BeadCamera
from hexapole_tracker.calibration import build_z_model
from hexapole_tracker.tracker import Tracker, TrackerConfig


def compile_kernels() -> dict[str, float]:
    """Call every kernel once; returns the wall time of each part, s."""
    times = {}
    started = time.perf_counter()
    model = controller_parameters.make_inverse_model({**controller_parameters.DEFAULTS, "inverse_model": "exact"})
    model.allocate(np.zeros(3), np.zeros(3))
    model.allocate(np.array([20e-6, -10e-6, 3e-6]), np.array([1e-9, 1e-9, 1e-9]))  # far beyond capacity: the bounded search
    times["exact inverse force model"] = time.perf_counter() - started

    started = time.perf_counter()
    camera, rng = BeadCamera(), np.random.default_rng(0)
    z_steps_m = np.array([-0.6e-6, -0.2e-6, 0.2e-6, 0.6e-6])
    stacks = [camera.sample_frames(camera.expected_image_e([0.0, 0.0, z]), 10, rng) for z in z_steps_m]
    z_model = build_z_model(Tracker(TrackerConfig()), z_steps_m, stacks)
    Tracker(TrackerConfig(), z_model).track(camera.sample_frame(camera.expected_image_e([30e-9, -20e-9, 0.1e-6]), rng))
    times["tracker"] = time.perf_counter() - started
    return times


def main() -> int:
    for part, seconds in compile_kernels().items():
        print(f"[kernels] {part}: {seconds:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
