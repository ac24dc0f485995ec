"""The simulated bead and camera timing: overdamped Langevin dynamics, exposure
averaging and the paper's measurement delay (Secs. III-D and IV-B).

Physics (eq. 11): gamma dx = (F_magnetic(x, I) + F_buoyant) dt + sqrt(2 k_B T gamma) dW.
Each sample t_s is split into an even number of substeps dt. Over a substep
the force is held at its value at the substep's start and the step is the
exact solution for that constant force: x += F dt / gamma + h, h ~ N(0, 2 D dt).
The camera integrates the path: the mean of x over a substep is exactly
x + F dt / (2 gamma) + h / 2 + b, with the Brownian-bridge term
b ~ N(0, 2 D dt / 12) independent of h, so exposure averages are exact.

Timing (physics.md): frame n is exposed over [n - E/2, n + E/2] t_s-ticks,
i.e. half a tick out of phase with the control ticks when E = t_s. The
measurement handed to the controller at tick k is frame k - d (default d = 2:
half an exposure, one frame of transfer and half a frame of processing),
plus Gaussian measurement noise. The coil currents received at tick k hold
until tick k + 1 (zero-order hold). E = 0 gives the paper's point sample.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from hexapole_control.bead import BeadProperties

from .actuator_truth import ActuatorTruth

VERTICAL_M = np.array([0.0, 0.0, 1.0])
"""z_m, the optical axis, points up: the buoyant weight acts along -z_m."""


@dataclass(frozen=True)
class PlantConfig:
    """Timing and measurement of the simulated bead, SI units."""

    sample_time_s: float = 0.005
    substeps: int = 2
    exposure_time_s: float = 0.005
    measurement_delay_steps: int = 2
    measurement_noise_m: tuple = (3e-9, 3e-9, 8e-9)
    buoyancy: bool = True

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
        self._external_force = -bead.buoyant_weight_n * VERTICAL_M if config.buoyancy else np.zeros(3)
        half = round(config.exposure_time_s / 2 / dt)
        s = np.arange(config.substeps)
        self._in_this_frame = s < half  # substeps in [k, k + E/2]: end of frame k
        self._in_next_frame = s >= config.substeps - half  # in [k + 1 - E/2, k + 1]: start of frame k + 1
        self.stage_offset_m = np.zeros(3)
        self.position_m = np.broadcast_to(np.asarray(initial_position_m, dtype=float), (self.batch, 3)).copy()
        self.tick = 0
        d = config.measurement_delay_steps
        self._frames = deque([self.position_m.copy() for _ in range(d)], maxlen=d)  # frames k-d .. k-1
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

    def _deliver(self) -> Measurement:
        noise = self.rng.standard_normal((self.batch, 3)) * self._noise_std
        n = self.tick - self.config.measurement_delay_steps
        return Measurement(self._frames[0] + noise, n, n * self.config.sample_time_s, self._frame_means[0])

    def force_n(self, position_m: np.ndarray, currents_a: np.ndarray) -> np.ndarray:
        """Total deterministic force on the beads (magnetic plus buoyant weight), newtons."""
        return self.actuator.force_n(position_m, currents_a) + self._external_force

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
        for s in range(self.config.substeps):
            drift = self.force_n(x, currents) * (dt / self.drag)
            draws = self.rng.standard_normal((2, self.batch, 3))
            increment = draws[0] * self._step_std
            if self._in_this_frame[s] or self._in_next_frame[s]:
                mean = x + drift / 2.0 + increment / 2.0 + draws[1] * self._bridge_std
                if self._in_this_frame[s]:
                    this_frame = this_frame + mean * dt
                    this_means.append(mean)
                else:
                    next_frame = next_frame + mean * dt
                    next_means.append(mean)
            x = x + drift + increment
        frame = this_frame / exposure if exposure > 0 else point_sample
        self._frames.append(frame + self.stage_offset_m)
        self._frame_means.append(np.array(this_means if exposure > 0 else [point_sample]) + self.stage_offset_m)
        self._partial, self._partial_means = next_frame, next_means
        self.position_m = x
        self.tick += 1
        self._measurement = self._deliver()
        return self._measurement
