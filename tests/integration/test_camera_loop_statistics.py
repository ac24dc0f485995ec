"""The minimum-variance loop closed through images (simulator camera -> tracker node -> controller), in lock-step,
matches the exact theory of the foundation issue (closed_loop_theory via hexapole_sim.loop_theory).

3000 frames (15 s simulated) with the default minimum-variance gain. The
tracker replaces the simulator's white measurement noise by its own error,
which is not an input of the theory: the measured std per axis must lie
within 4 standard errors (from the theory's own autocovariance and the
sample size) of the interval between the theory without measurement noise
and the theory with the paper's tracking resolution (3, 3, 12 nm).
"""

from __future__ import annotations

import numpy as np

from hexapole_bringup.graph_session import Plan, SessionOptions, run_plan
from hexapole_experiments.run_data import load_run
from hexapole_experiments.segments import steady_segments
from hexapole_bringup.graph import CONTROLLER
from hexapole_sim.loop_theory import defaults, expected_loop

FRAMES = 3000


def test_minimum_variance_std_through_images_matches_the_theory(tmp_path, z_model_file):
    plan = Plan("mv_through_images", FRAMES * 0.005, [], {CONTROLLER: {"mode": "minimum_variance"}})
    run = load_run(run_plan(plan, tmp_path / "run", SessionOptions(measurement="camera", z_model_file=str(z_model_file), seed=21)))
    segment = max(steady_segments(run, 0.5), key=lambda s: len(s.time_s))
    n = len(segment.time_s)
    assert n >= 0.85 * FRAMES
    assert np.all(run.positions["status"] == 0)  # every frame TRACKING
    std = segment.deviation_m.std(axis=0)
    p_sim, p_ctrl = defaults()
    noiseless = expected_loop({**p_sim, "measurement_noise_m": (0.0, 0.0, 0.0)}, p_ctrl)
    resolution = expected_loop({**p_sim, "measurement_noise_m": (3e-9, 3e-9, 12e-9)}, p_ctrl)
    se = resolution.std_standard_error_m(n)
    print(f"\nthrough images: std {std * 1e9} nm over {n} frames; theory {noiseless.measured_std_m * 1e9} .. "
          f"{resolution.measured_std_m * 1e9} nm, SE {se * 1e9:.2f} nm")
    assert 4 * se < 0.10 * resolution.measured_std_m.mean()  # the test can tell a 10 % error
    assert np.all(std > noiseless.measured_std_m - 4 * se) and np.all(std < resolution.measured_std_m + 4 * se)
