"""Exact stationary statistics of the controlled Brownian bead, per axis.

The model is the one the simulator implements, linear and time-invariant:

- overdamped bead, gamma dx = F dt + sqrt(2 k_B T gamma) dW, with F held
  constant from tick k to k+1 (zero-order hold);
- frame k is the *average* of x over an exposure E centred on tick k (E = 0
  is the paper's point sample x(k), eq. 17), plus white measurement noise nu;
- the control law at tick k sees the frame taken d ticks earlier.

Over the half windows the exposure integrals of the Brownian path are exact:
for a segment of length T, the increment h = int dW and the weighted
integral g = int (T - s) dW (or int s dW) are jointly Gaussian with
var h = 2 D T, var g = 2 D T^3 / 3, cov(h, g) = D T^2. Then

    x(k+1) = x(k) + (t_s / gamma) F(k) + h_A(k) + h_B(k) + h_C(k)
    a(k)   = x(k) + (E / (8 gamma)) (F(k) - F(k-1)) + (g_A(k) - g_C(k-1)) / E
    m(k)   = a(k - d) + nu(k),    F(k) = law(-m)

where F also carries what feedback linearisation leaves of the actuator's
anti-spring (eq. 8): the inverse model cancels J_p at the *measured*
position, so kappa (x(k) - m(k)) remains, kappa = k_Ihat J_p / l per
actuation axis (first order in kappa t_s / gamma ~ 0.005, which is all that
matters at these gains). The actuation axes are then independent but for
the measurement noise, which is white per *measurement* axis:
`measurement_frame_statistics` combines the three actuation axes exactly.

with segment A = [k, k + E/2], B the middle, C = [k + 1 - E/2, k + 1]. The
measured position is a linear filter of six independent-in-time noise
channels; its stationary variance and autocovariance follow from the impulse
responses of that recursion, which runs the project's own controller classes.
The same recursion with a constant external force from k = 0 on (and no
noise) gives the mean response to a force step: the steady offset a constant
force leaves (f / K under the plain laws, zero with the disturbance observer
of controllers.py) and the time it takes to go.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .controllers import make_controller, observer_gain
from .stability import spectral_radius

CHANNELS = ("h_A", "g_A", "h_B", "h_C", "g_C", "nu")


@dataclass(frozen=True)
class LoopModel:
    """Parameters of one axis of the sampled loop, all SI."""

    law: str
    gain_n_per_m: float
    drag_n_s_per_m: float
    diffusion_m2_per_s: float
    sample_time_s: float = 0.005
    delay_steps: int = 2
    exposure_time_s: float = 0.005
    measurement_noise_m: float = 0.0
    anti_spring_n_per_m: float = 0.0
    observer_time_constant_s: float = 0.0  # > 0: the law plus the disturbance observer of controllers.py

    def noise_covariance(self) -> np.ndarray:
        """Covariance (6, 6) of the channels (h_A, g_A, h_B, h_C, g_C, nu) of one step."""
        d = self.diffusion_m2_per_s
        half = self.exposure_time_s / 2.0
        middle = self.sample_time_s - self.exposure_time_s
        segment = np.array([[2 * d * half, d * half**2], [d * half**2, 2 * d * half**3 / 3.0]])
        q = np.zeros((6, 6))
        q[0:2, 0:2] = segment
        q[2, 2] = 2 * d * middle
        q[3:5, 3:5] = segment
        q[5, 5] = self.measurement_noise_m**2
        return q

    @property
    def observer_gain(self) -> float:
        """alpha of the disturbance observer per tick (0: none)."""
        return observer_gain(self.sample_time_s, self.observer_time_constant_s) if self.observer_time_constant_s > 0 else 0.0

    def is_stable(self) -> bool:
        return spectral_radius(self.law, self.gain_n_per_m, self.delay_steps, self.sample_time_s, self.drag_n_s_per_m, self.exposure_time_s,
                               self.observer_gain) < 1.0

    def controller(self):
        """The project's controller object this model describes."""
        return make_controller(self.law, self.gain_n_per_m, self.delay_steps, self.observer_time_constant_s, self.drag_n_s_per_m, self.sample_time_s)


def impulse_responses(model: LoopModel, n_lags: int) -> tuple[np.ndarray, np.ndarray]:
    """Responses (n_lags, 6) of the measured m(k) and the true x(k) to a unit impulse in each channel at k = 0."""
    return _responses(model, n_lags, np.eye(len(CHANNELS)), 0.0)


def force_step_response(model: LoopModel, n_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean measured and true position (n_steps,), metres per newton, for a constant force of 1 N
    on the bead from tick 0 on (along the axis, no noise): the plain laws settle at 1 / K."""
    measured, true = _responses(model, n_steps, np.zeros((len(CHANNELS), 1)), 1.0)
    return measured[:, 0], true[:, 0]


def constant_force_offset_m(model: LoopModel, force_n: float, n_steps: int = 8192) -> float:
    """Steady mean offset of the measured position (m) that a constant force (N) leaves."""
    measured, _ = force_step_response(model, n_steps)
    tail = measured[-n_steps // 8:]
    if np.ptp(tail) > 1e-9 * max(np.abs(measured).max(), 1e-300):
        raise ValueError("the force step response has not settled: increase n_steps")
    return float(force_n * tail[-1])


def settling_time_s(model: LoopModel, fraction: float = 0.02, n_steps: int = 8192) -> float:
    """Time (s) after a force step from which the mean measured offset stays within `fraction`
    of the offset the plain law would leave (f / K) about its own final value."""
    measured, _ = force_step_response(model, n_steps)
    outside = np.flatnonzero(np.abs(measured - measured[-1]) > fraction / model.gain_n_per_m)
    return float((outside[-1] + 1) * model.sample_time_s) if outside.size else 0.0


def measurement_frame_step_response(model: LoopModel, anti_spring_a_n_per_m, rotation: np.ndarray, force_m_n: np.ndarray, n_steps: int) -> np.ndarray:
    """Mean measured position (n_steps, 3), measurement frame, metres, after a constant force force_m_n (3,)
    (newtons, measurement frame) starts at tick 0: per actuation axis with its own kappa, rotated back."""
    force_a = rotation.T @ np.asarray(force_m_n, dtype=float)
    per_axis = np.column_stack([
        force_step_response(LoopModel(**{**model.__dict__, "anti_spring_n_per_m": float(kappa)}), n_steps)[0] * f
        for kappa, f in zip(np.asarray(anti_spring_a_n_per_m, dtype=float), force_a)
    ])
    return per_axis @ rotation.T


def _responses(model: LoopModel, n_lags: int, impulse: np.ndarray, step_force_n: float) -> tuple[np.ndarray, np.ndarray]:
    """The loop's recursion, one column per input: channel impulses at k = 0 (impulse[channel, column])
    and a constant external force step_force_n from k = 0 on in every column."""
    if not model.is_stable():
        raise ValueError(f"the loop is unstable at gain {model.gain_n_per_m!r} N/m; no stationary statistics")
    ts, drag, e, d = model.sample_time_s, model.drag_n_s_per_m, model.exposure_time_s, model.delay_steps
    controller = model.controller()
    n = impulse.shape[1]
    x = np.zeros(n)  # one column per input, run side by side
    force_prev = np.zeros(n)
    g_c_prev = np.zeros(n)
    frames: list[np.ndarray] = [np.zeros(n)] * d  # a(k-d) ... a(k-1)
    measured = np.zeros((n_lags, n))
    true = np.zeros((n_lags, n))
    quiet = np.zeros_like(impulse)
    for k in range(n_lags):
        noise = impulse if k == 0 else quiet  # noise[channel_value, column]
        m = frames[0] + noise[5]
        applied = controller.desired_force(-m, m)
        controller.commit(applied)
        force = applied + model.anti_spring_n_per_m * (x - m) + step_force_n
        if e > 0:
            frame = x + (e / (8.0 * drag)) * (force - force_prev) + (noise[1] - g_c_prev) / e
        else:
            frame = x.copy()
        measured[k], true[k] = m, x
        frames = frames[1:] + [frame]
        x = x + (ts / drag) * force + noise[0] + noise[2] + noise[3]
        force_prev, g_c_prev = force, noise[4]
    return measured, true


@dataclass(frozen=True)
class LoopStatistics:
    """Stationary statistics of one axis (metres)."""

    measured_std_m: float
    true_std_m: float
    measured_autocovariance_m2: np.ndarray  # lags 0, 1, ...

    def std_standard_error(self, n_samples: int) -> float:
        """Standard error (m) of the sample std of n_samples consecutive measured samples.

        For a Gaussian stationary series, var(sample variance) ~= (2 / N) sum_tau gamma(tau)^2
        (over all integer lags), and the std's error is half the variance's relative error.
        """
        acov = self.measured_autocovariance_m2
        sum_sq = acov[0] ** 2 + 2.0 * np.sum(acov[1:] ** 2)
        var_of_var = 2.0 * sum_sq / n_samples
        return 0.5 * np.sqrt(var_of_var) / acov[0] * self.measured_std_m

    def mean_standard_error(self, n_samples: int) -> float:
        """Standard error (m) of the mean of n_samples consecutive measured samples:
        var = (1 / N) sum_{|tau| < N} (1 - |tau| / N) gamma(tau)."""
        acov = self.measured_autocovariance_m2[:n_samples]
        lags = np.arange(acov.size)
        weights = np.where(lags == 0, 1.0, 2.0) * (1.0 - lags / n_samples)
        return float(np.sqrt(max(np.sum(weights * acov), 0.0) / n_samples))


def loop_statistics(model: LoopModel, n_lags: int = 4096, max_lag: int = 1024) -> LoopStatistics:
    """Exact stationary std of the measured and true positions, and the measured autocovariance."""
    measured, true = impulse_responses(model, n_lags)
    tail = np.abs(measured[-n_lags // 8:]).max()
    if tail > 1e-9 * np.abs(measured).max():
        raise ValueError("impulse response has not decayed: increase n_lags (gain close to the bound?)")
    q = model.noise_covariance()
    # whiten the channels: gamma(tau) = sum_k r(k)^T Q r(k + tau) = sum_k w(k) . w(k + tau)
    w = measured @ _matrix_sqrt(q)
    spectrum = np.fft.rfft(w, n=2 * n_lags, axis=0)
    acov = np.fft.irfft(np.sum(np.abs(spectrum) ** 2, axis=1), n=2 * n_lags)[:max_lag]
    true_var = np.einsum("ki,ij,kj->", true, q, true)
    return LoopStatistics(float(np.sqrt(acov[0])), float(np.sqrt(true_var)), acov)


def measurement_frame_statistics(model: LoopModel, anti_spring_a_n_per_m, noise_m, rotation: np.ndarray, n_lags: int = 4096) -> tuple[np.ndarray, np.ndarray]:
    """Exact covariance (3, 3) of the measured and of the true position in the measurement frame.

    model: one axis's law, gain and timing (its noise and anti-spring fields are ignored);
    anti_spring_a_n_per_m: kappa per actuation axis (3,); noise_m: measurement-noise std
    per measurement axis (3,); rotation: R with p_m = R p_a.
    """
    thermal_m, thermal_x, nu_response = [], [], []
    for kappa in np.asarray(anti_spring_a_n_per_m, dtype=float):
        axis = LoopModel(**{**model.__dict__, "measurement_noise_m": 0.0, "anti_spring_n_per_m": float(kappa)})
        measured, true = impulse_responses(axis, n_lags)
        q = axis.noise_covariance()
        thermal_m.append(np.einsum("ki,ij,kj->", measured, q, measured))
        thermal_x.append(np.einsum("ki,ij,kj->", true, q, true))
        nu_response.append((measured[:, 5], true[:, 5]))
    noise_a = rotation.T @ np.diag(np.asarray(noise_m, dtype=float) ** 2) @ rotation
    cov_m_a = np.diag(thermal_m) + noise_a * np.array([[a[0] @ b[0] for b in nu_response] for a in nu_response])
    cov_x_a = np.diag(thermal_x) + noise_a * np.array([[a[1] @ b[1] for b in nu_response] for a in nu_response])
    return rotation @ cov_m_a @ rotation.T, rotation @ cov_x_a @ rotation.T


def _matrix_sqrt(q: np.ndarray) -> np.ndarray:
    """S with S S^T = q for a positive semi-definite q (segments may be empty)."""
    values, vectors = np.linalg.eigh(q)
    return vectors * np.sqrt(np.clip(values, 0.0, None))
