"""The simulated bead and camera timing: overdamped Langevin dynamics, exposure
averaging and the paper's measurement delay (Secs. III-D and IV-B).

Physics (eq. 11): gamma dx = (F_magnetic(x, I) + F_buoyant) dt + sqrt(2 k_B T gamma) dW.
Each sample t_s is split into an even number of substeps dt. Over a substep
the force is held at its value at the substep's start and the step is the
exact solution for that constant force: x += F dt / gamma + h, h ~ N(0, 2 D dt).
The camera integrates the path: the mean of x over a substep is exactly
x + F dt / (2 gamma) + h / 2 + b, with the Brownian-bridge term
b ~ N(0, 2 D dt / 12) independent of h, so exposure averages are exact.

Timing (docs/graph.md, the lock-step protocol): frame n is exposed over [n - E/2, n + E/2] t_s-ticks,
i.e. half a tick out of phase with the control ticks when E = t_s. The
measurement handed to the controller at tick k is frame k - d (default d = 2:
half an exposure, one frame of transfer and half a frame of processing),
plus Gaussian measurement noise. The coil currents received at tick k hold
until tick k + 1 (zero-order hold). E = 0 gives the paper's point sample.

Coverslip (Sec. III-B: the bead pulled down onto the surface for the z
calibration): a hard wall at z = coverslip_z_m of the plant's frame (the
measurement axes, without the stage offset), which the bead centre cannot
pass: z >= coverslip_z_m + radius. Within a
substep the force is constant, so the bead is a Brownian motion with drift,
and the exact no-flux (reflecting) solution is its Skorokhod reflection:
z_end = z_free + max(0, floor - m), m the minimum of the free path. Given the
free end point, m is the minimum of a Brownian bridge, sampled exactly as
m = (a + b - sqrt((a - b)^2 - 2 var ln U)) / 2 (var = 2 D dt), from its own
random stream (WALL_STREAM), and only where the path can reach the wall
(crossing probability exp(-2 (a - floor)(b - floor) / var) above e^-50): far
from the wall the draws, and so a seeded run, are exactly those without it.
The time average of a substep that touched the wall is taken as the mean of
its two (reflected) end points, and that of any substep near it is kept at or
above the floor (its bridge term is drawn independently of the minimum):
right on average for a bead resting on the wall, it overstates the spread of
exposure averages when the relaxation time gamma k_B T / F^2 (0.4 ms at
0.55 pN) is shorter than the substep. Not
modelled: hindered diffusion near the wall (Faxen, Brenner): at a gap of
about 10 nm the lateral drag is 3-4 times Stokes' and the normal drag some
100 times; the simulated bead keeps the bulk mobility on the wall.
The default coverslip, 100 um below the workspace centre (the working range
is +-9 um), is never reached by a trapped bead.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from hexapole_control.bead import BeadProperties

from .actuator_truth import ActuatorTruth

VERTICAL_M = np.array([0.0, 0.0, 1.0])
"""z_m, the optical axis, points up: the buoyant weight acts along -z_m."""
WALL_STREAM = 2
"""SeedSequence spawn key of the wall's bridge-minimum draws (the camera noise uses 1, the plant the seed)."""
DEFAULT_COVERSLIP_Z_M = -100e-6
"""The coverslip surface, plant frame: far below the +-9 um working range (a trapped bead never touches it)."""


@dataclass(frozen=True)
class PlantConfig:
    """Timing and measurement of the simulated bead, SI units."""

    sample_time_s: float = 0.005
    substeps: int = 2
    exposure_time_s: float = 0.005
    measurement_delay_steps: int = 2
    measurement_noise_m: tuple = (3e-9, 3e-9, 8e-9)
    buoyancy: bool = True
    coverslip_z_m: float = DEFAULT_COVERSLIP_Z_M  # surface of the bottom wall, m (-inf: no wall)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.sample_time_s) and self.sample_time_s > 0):
            raise ValueError(f"sample_time_s must be positive, got {self.sample_time_s!r}")
        if self.substeps < 2 or self.substeps % 2:
            raise ValueError(f"substeps must be even and >= 2, got {self.substeps!r}")
        if not 0 <= self.exposure_time_s <= self.sample_time_s:
            raise ValueError(f"exposure_time_s must be in [0, sample_time_s], got {self.exposure_time_s!r}")
        half_in_substeps = self.exposure_time_s / 2 / self.substep_s
        if abs(half_in_substeps - round(half_in_substeps)) > 1e-9:
            raise ValueError("exposure_time_s / 2 must be a whole number of substeps (sample_time_s / substeps)")
        if self.measurement_delay_steps < 1:
            raise ValueError(f"measurement_delay_steps must be >= 1, got {self.measurement_delay_steps!r}")
        noise = np.asarray(self.measurement_noise_m, dtype=float)
        if noise.shape != (3,) or np.any(noise < 0) or not np.all(np.isfinite(noise)):
            raise ValueError(f"measurement_noise_m must be three non-negative stds, got {self.measurement_noise_m!r}")
        if np.isnan(self.coverslip_z_m) or self.coverslip_z_m == np.inf:
            raise ValueError(f"coverslip_z_m must be finite or -inf (no wall), got {self.coverslip_z_m!r}")

    @property
    def substep_s(self) -> float:
        return self.sample_time_s / self.substeps


@dataclass(frozen=True)
class Measurement:
    """The frame delivered at one control tick."""

    position_m: np.ndarray  # (B, 3), measurement frame, exposure average plus noise plus stage offset
    frame_index: int  # index n of the frame; its exposure is centred on tick n
    exposure_centre_s: float  # n t_s
    substep_means_m: np.ndarray | None = None  # (S, B, 3): the exposure's substep mean positions plus stage offset (no noise)
    stage_offset_m: np.ndarray | None = None  # (3,): the stage offset added to this frame


class BeadPlant:
    """A batch of B independent simulated beads sharing one timing configuration."""

    def __init__(
        self,
        config: PlantConfig = PlantConfig(),
        bead: BeadProperties = BeadProperties(),
        actuator: ActuatorTruth = ActuatorTruth(),
        batch: int = 1,
        seed: int = 0,
        initial_position_m=(0.0, 0.0, 0.0),
    ) -> None:
        self.config, self.bead, self.actuator, self.batch = config, bead, actuator, int(batch)
        self.rng = np.random.Generator(np.random.PCG64(seed))
        self.drag = bead.drag_n_s_per_m
        dt = config.substep_s
        self._step_std = np.sqrt(2.0 * bead.diffusion_m2_per_s * dt)
        self._bridge_std = np.sqrt(2.0 * bead.diffusion_m2_per_s * dt / 12.0)
        self._noise_std = np.asarray(config.measurement_noise_m, dtype=float)
        self.floor_m = config.coverslip_z_m + bead.radius_m  # lowest bead centre
        self._wall_rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(int(seed), spawn_key=(WALL_STREAM,))))
        self._external_force = -bead.buoyant_weight_n * VERTICAL_M if config.buoyancy else np.zeros(3)
        half = round(config.exposure_time_s / 2 / dt)
        s = np.arange(config.substeps)
        self._in_this_frame = s < half  # substeps in [k, k + E/2]: end of frame k
        self._in_next_frame = s >= config.substeps - half  # in [k + 1 - E/2, k + 1]: start of frame k + 1
        self.stage_offset_m = np.zeros(3)
        self.position_m = np.broadcast_to(np.asarray(initial_position_m, dtype=float), (self.batch, 3)).copy()
        if np.any(self.position_m[:, 2] < self.floor_m):
            raise ValueError(f"initial position below the coverslip: bead centre must be >= {self.floor_m!r} m")
        self.tick = 0
        d = config.measurement_delay_steps
        self._frames = deque([self.position_m.copy() for _ in range(d)], maxlen=d)  # frames k-d .. k-1
        self._frame_offsets = deque([self.stage_offset_m.copy() for _ in range(d)], maxlen=d)
        self._partial = self.position_m * (config.exposure_time_s / 2.0)  # frame k's first half, integral of x dt
        # Motion blur for the camera backend: the substep means of each frame's exposure (its average is the frame).
        start = [self.position_m.copy()] * (2 * half if half else 1)
        self._frame_means = deque([np.array(start) for _ in range(d)], maxlen=d)
        self._partial_means = [self.position_m.copy()] * half
        self._measurement = self._deliver()

    @property
    def time_s(self) -> float:
        return self.tick * self.config.sample_time_s

    @property
    def measurement(self) -> Measurement:
        """The frame delivered at the current tick (frame tick - d)."""
        return self._measurement

    def upcoming_exposure(self) -> Measurement | None:
        """The frame the plant will deliver at the next tick (frame tick + 1 - d), when it is already exposed, else None.

        Frame n's exposure ends at tick n + E/2 <= n + 1/2 (module doc, Timing), so at tick k frame k + 1 - d is
        complete when d >= 2: its substep means, stage offset, index and exposure centre are those the next tick's
        `measurement` will carry (the same arrays), whatever currents are applied meanwhile. Its position_m is the
        exposure average without the measurement noise (drawn only when it is delivered). The camera backend renders
        it ahead (hexapole_sim.simulator_node)."""
        d = self.config.measurement_delay_steps
        if d < 2:
            return None
        n = self.tick + 1 - d
        return Measurement(self._frames[1], n, n * self.config.sample_time_s, self._frame_means[1], self._frame_offsets[1])

    def _deliver(self) -> Measurement:
        noise = self.rng.standard_normal((self.batch, 3)) * self._noise_std
        n = self.tick - self.config.measurement_delay_steps
        return Measurement(self._frames[0] + noise, n, n * self.config.sample_time_s, self._frame_means[0], self._frame_offsets[0])

    def force_n(self, position_m: np.ndarray, currents_a: np.ndarray) -> np.ndarray:
        """Total deterministic force on the beads (magnetic plus buoyant weight), newtons."""
        return self.actuator.force_n(position_m, currents_a) + self._external_force

    def _reflect_at_wall(self, start_z: np.ndarray, free_end_z: np.ndarray):
        """End heights (B,) of one substep with the wall (Skorokhod reflection, module doc), the beads near it and
        those that touched it (indices; None when none is near)."""
        floor, variance = self.floor_m, self._step_std**2
        if min(start_z.min(), free_end_z.min()) - floor > 5.0 * self._step_std:  # crossing probability < e^-50
            return free_end_z, None, None
        exponent = 2.0 * (start_z - floor) * (free_end_z - floor) / variance
        near = np.flatnonzero(exponent < 50.0)
        if near.size == 0:
            return free_end_z, None, None
        a, b = start_z[near], free_end_z[near]
        u = 1.0 - self._wall_rng.random(near.size)  # (0, 1]
        minimum = 0.5 * (a + b - np.sqrt((a - b) ** 2 - 2.0 * variance * np.log(u)))
        push = np.maximum(floor - minimum, 0.0)
        touched = near[push > 0]
        end = free_end_z.copy()
        end[near] = b + push
        return end, near, touched

    def step(self, currents_a) -> Measurement:
        """Hold currents (B, 6) or (6,) amperes from this tick to the next; return the next tick's measurement."""
        currents = np.asarray(currents_a, dtype=float)
        if not np.all(np.isfinite(currents)):
            raise ValueError("plant currents must be finite")
        dt, exposure = self.config.substep_s, self.config.exposure_time_s
        x = self.position_m
        this_frame, next_frame = self._partial, np.zeros_like(x)
        this_means, next_means = list(self._partial_means), []
        point_sample = x.copy()
        wall = np.isfinite(self.floor_m)
        for s in range(self.config.substeps):
            drift = self.force_n(x, currents) * (dt / self.drag)
            draws = self.rng.standard_normal((2, self.batch, 3))
            increment = draws[0] * self._step_std
            x_end = x + drift + increment
            near = None
            if wall:
                z_end, near, touched = self._reflect_at_wall(x[:, 2], x_end[:, 2])
                if near is not None:
                    x_end[:, 2] = z_end
            if self._in_this_frame[s] or self._in_next_frame[s]:
                mean = x + drift / 2.0 + increment / 2.0 + draws[1] * self._bridge_std
                if near is not None:  # at the wall: the mean of the reflected end points, never below the floor (module doc)
                    mean[touched, 2] = 0.5 * (x[touched, 2] + x_end[touched, 2])
                    mean[near, 2] = np.maximum(mean[near, 2], self.floor_m)
                if self._in_this_frame[s]:
                    this_frame = this_frame + mean * dt
                    this_means.append(mean)
                else:
                    next_frame = next_frame + mean * dt
                    next_means.append(mean)
            x = x_end
        frame = this_frame / exposure if exposure > 0 else point_sample
        self._frames.append(frame + self.stage_offset_m)
        self._frame_offsets.append(np.array(self.stage_offset_m, dtype=float))
        self._frame_means.append(np.array(this_means if exposure > 0 else [point_sample]) + self.stage_offset_m)
        self._partial, self._partial_means = next_frame, next_means
        self.position_m = x
        self.tick += 1
        self._measurement = self._deliver()
        return self._measurement
