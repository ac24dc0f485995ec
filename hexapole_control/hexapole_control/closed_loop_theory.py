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

from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np
from scipy.linalg import block_diag, solve_discrete_lyapunov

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


def impulse_responses(model: LoopModel, n_lags: int) -> tuple[np.ndarray, np.ndarray]:
    """Responses (n_lags, 6) of the measured m(k) and the true x(k) to a unit impulse in each channel at k = 0.

    They do not depend on the noise (diffusion, measurement noise), so models that differ in noise only share one
    recursion: the arrays are cached and read-only."""
    return _cached_impulse_responses(replace(model, diffusion_m2_per_s=0.0, measurement_noise_m=0.0), int(n_lags))


@lru_cache(maxsize=16)  # a few MB each at most (psd_fit asks up to 65536 lags near the bound)
def _cached_impulse_responses(model: LoopModel, n_lags: int) -> tuple[np.ndarray, np.ndarray]:
    measured, true = impulse_responses_of_models([model], n_lags)[0]
    measured.flags.writeable = False
    true.flags.writeable = False
    return measured, true


def impulse_responses_of_models(models, n_lags: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """impulse_responses of several models at once (one recursion over all their columns, so a curve over gains or
    the three actuation axes costs about one model's time). The models may differ in gain and anti-spring only."""
    measured, true = _responses(models, n_lags, np.eye(len(CHANNELS)), 0.0)
    return list(zip(measured, true))


def force_step_response(model: LoopModel, n_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean measured and true position (n_steps,), metres per newton, for a constant force of 1 N
    on the bead from tick 0 on (along the axis, no noise): the plain laws settle at 1 / K."""
    measured, true = _responses([model], n_steps, np.zeros((len(CHANNELS), 1)), 1.0)
    return measured[0, :, 0], true[0, :, 0]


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


SHARED_FIELDS = ("law", "drag_n_s_per_m", "sample_time_s", "delay_steps", "exposure_time_s", "observer_time_constant_s")
"""What the models of one batched recursion must share (gain and anti-spring may differ; noise does not enter it)."""
MAX_BATCH_COLUMNS = 1024  # columns per recursion: beyond this the arrays, not Python, set the time (and the memory)


def _responses(models, n_lags: int, impulse: np.ndarray, step_force_n: float) -> tuple[np.ndarray, np.ndarray]:
    """The loop's recursion (models, n_lags, columns), one column per input: channel impulses at k = 0
    (impulse[channel, column]) and a constant external force step_force_n from k = 0 on in every column.

    Every model's columns run side by side in one recursion through the project's controller, which takes a gain per
    column; each model's results equal those of a recursion of its own (the same operations per element)."""
    models = list(models)
    if not models:
        return np.zeros((0, n_lags, impulse.shape[1])), np.zeros((0, n_lags, impulse.shape[1]))
    first = models[0]
    for model in models:
        if any(getattr(model, name) != getattr(first, name) for name in SHARED_FIELDS):
            raise ValueError(f"a batched recursion needs the same {', '.join(SHARED_FIELDS)}: {model} against {first}")
        if not model.is_stable():
            raise ValueError(f"the loop is unstable at gain {model.gain_n_per_m!r} N/m; no stationary statistics")
    per_batch = max(1, MAX_BATCH_COLUMNS // impulse.shape[1])
    if len(models) > per_batch:
        parts = [_responses(models[i:i + per_batch], n_lags, impulse, step_force_n) for i in range(0, len(models), per_batch)]
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
    ts, drag, e, d = first.sample_time_s, first.drag_n_s_per_m, first.exposure_time_s, first.delay_steps
    columns = impulse.shape[1]
    gain = np.repeat([m.gain_n_per_m for m in models], columns)  # model-major, as np.tile below
    anti_spring = np.repeat([m.anti_spring_n_per_m for m in models], columns)
    impulse = np.tile(impulse, (1, len(models)))
    controller = make_controller(first.law, gain, d, first.observer_time_constant_s, drag, ts)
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
        force = applied + anti_spring * (x - m) + step_force_n
        if e > 0:
            frame = x + (e / (8.0 * drag)) * (force - force_prev) + (noise[1] - g_c_prev) / e
        else:
            frame = x.copy()
        measured[k], true[k] = m, x
        frames = frames[1:] + [frame]
        x = x + (ts / drag) * force + noise[0] + noise[2] + noise[3]
        force_prev, g_c_prev = force, noise[4]
    shape = (n_lags, len(models), columns)
    return measured.reshape(shape).transpose(1, 0, 2), true.reshape(shape).transpose(1, 0, 2)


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
    return measurement_frame_statistics_of_models([model], anti_spring_a_n_per_m, noise_m, rotation, n_lags)[0]


def measurement_frame_statistics_of_models(models, anti_spring_a_n_per_m, noise_m, rotation: np.ndarray,
                                           n_lags: int = 4096) -> list[tuple[np.ndarray, np.ndarray]]:
    """measurement_frame_statistics for several models that differ in gain only (a theory curve over gains),
    with every model's three actuation axes in one batched recursion."""
    kappas = np.asarray(anti_spring_a_n_per_m, dtype=float)
    axes = [LoopModel(**{**model.__dict__, "measurement_noise_m": 0.0, "anti_spring_n_per_m": float(kappa)})
            for model in models for kappa in kappas]
    responses = impulse_responses_of_models(axes, n_lags)
    noise_a = rotation.T @ np.diag(np.asarray(noise_m, dtype=float) ** 2) @ rotation
    out = []
    for i in range(len(models)):
        thermal_m, thermal_x, nu_response = [], [], []
        for axis, (measured, true) in zip(axes[i * kappas.size:(i + 1) * kappas.size], responses[i * kappas.size:(i + 1) * kappas.size]):
            q = axis.noise_covariance()
            thermal_m.append(np.einsum("ki,ij,kj->", measured, q, measured))
            thermal_x.append(np.einsum("ki,ij,kj->", true, q, true))
            nu_response.append((measured[:, 5], true[:, 5]))
        cov_m_a = np.diag(thermal_m) + noise_a * np.array([[a[0] @ b[0] for b in nu_response] for a in nu_response])
        cov_x_a = np.diag(thermal_x) + noise_a * np.array([[a[1] @ b[1] for b in nu_response] for a in nu_response])
        out.append((rotation @ cov_m_a @ rotation.T, rotation @ cov_x_a @ rotation.T))
    return out


def _matrix_sqrt(q: np.ndarray) -> np.ndarray:
    """S with S S^T = q for a positive semi-definite q (segments may be empty)."""
    values, vectors = np.linalg.eigh(q)
    return vectors * np.sqrt(np.clip(values, 0.0, None))


# --- random delays: the jump-linear loop -----------------------------------------------------------------------------
#
# With a delay d_k that changes from tick to tick (late frames), the loop is a jump-linear system: with the state
#     s(k) = [x(k), a(k-1) .. a(k-D), F(k-1) .. F(k-H), force(k-1), g_C(k-1), x(k-1)]
# (a(j) the frame j *with its measurement noise*: the noise belongs to the frame, so a frame delivered twice keeps
# its noise; for a constant delay this is the model above), each tick is s(k+1) = A_d s(k) + B_d w(k) for the
# delay d = d_k of that tick, w(k) the six channels (h_A, g_A, h_B, h_C, g_C, nu) with covariance Q, and
#     m(k) = a(k - d_k),  F(k) = -G m(k) - sum_{i=1..L} F(k-i),  G = K (d_0 + 1),
# L = d_k for the delay-aware law ('measured'), L = d_0 for the paper's ('fixed'). For delays drawn i.i.d. with
# probabilities p_d, independent of the state, the second moment P = E[s s^T] obeys exactly
#     P(k+1) = sum_d p_d (A_d P(k) A_d^T + B_d Q B_d^T),
# mean-square stable iff the spectral radius of sum_d p_d A_d (x) A_d is below 1; its fixed point gives the stationary
# std, and with the mean dynamics A = sum_d p_d A_d (future delays are independent of the past) the autocovariance:
#     E[s(k+tau) s(k)^T] = A^tau P,   E[m(k+tau) m(k)] = C A^(tau-1) sum_d p_d A_d P C_d^T  (tau >= 1),
# C_d the row reading a(k-d), C = sum_d p_d C_d. The same holds with the coil output's mode per tick drawn i.i.d. as
# well (modes (d, output): our command, zero current, the currents of the tick before held; jump_linear_loop's doc).


@dataclass(frozen=True)
class JumpLinearLoop:
    """The per-mode matrices of one axis's loop (state layout above); a mode is a delay d, or (d, output) with output faults."""

    transitions: dict  # mode -> A (n, n)
    inputs: dict  # mode -> B (n, 6)
    readouts: dict  # mode -> C (n,): the measured position m(k) = C s(k)
    noise_covariance: np.ndarray  # Q (6, 6), with the measurement noise nu in the frame


COMMAND, ZERO, HOLD = "command", "zero", "hold"
"""What the coil output applies at a tick: our command; zero current (its safe state); the currents of the tick before, held."""
OUTPUT_MODES = (COMMAND, ZERO, HOLD)


def jump_linear_loop(model: LoopModel, delays, delay_model: str = "measured", outputs=None, law_history: str = "applied") -> JumpLinearLoop:
    """The matrices of the loop (law minimum_variance, gain model.gain_n_per_m, nominal delay model.delay_steps)
    for each delay in `delays` (ticks from a frame's exposure to the tick its command acts on); keyed by the delay.

    outputs (beyond the paper's loop): the coil output's modes (COMMAND, ZERO, HOLD); the matrices are then keyed by
    (d, mode). law_history 'applied': the law's history holds what was applied (zero, the held force); 'commanded':
    its own commands, whatever was applied. The force on the bead: the command plus the anti-spring left at the
    measured position, kappa (x - m); zero current gives no force at all; held currents give the force of the tick
    before plus the anti-spring's change with the bead, kappa (x(k) - x(k-1)). The last is exact when the held
    currents are not zero (no HOLD after a ZERO: mixes of COMMAND with either one)."""
    if model.law != "minimum_variance" or model.observer_time_constant_s > 0:
        raise ValueError("the jump-linear theory covers the minimum-variance law without the disturbance observer")
    delays = sorted({int(d) for d in delays})
    if delays[0] < 1:
        raise ValueError(f"delays must be >= 1, got {delays}")
    if law_history not in ("applied", "commanded"):
        raise ValueError(f"law_history must be 'applied' or 'commanded', got {law_history!r}")
    modes = [(d, COMMAND) for d in delays] if outputs is None else [(d, o) for d in delays for o in outputs]
    if any(o not in OUTPUT_MODES for _, o in modes):
        raise ValueError(f"output modes must be among {OUTPUT_MODES}, got {outputs!r}")
    d0, ts, drag, e = model.delay_steps, model.sample_time_s, model.drag_n_s_per_m, model.exposure_time_s
    n_frames, n_forces = max(delays), max(max(delays), d0)
    ix, ia, iforce = 0, 1, 1 + n_frames
    iprev, igc = iforce + n_forces, iforce + n_forces + 1
    ixp = igc + 1  # x(k-1)
    n = ixp + 1
    unit = np.eye(n)
    gain = model.gain_n_per_m * (d0 + 1)
    transitions, inputs, readouts = {}, {}, {}
    for d, output in modes:
        span = d if delay_model == "measured" else d0
        a, b = np.zeros((n, n)), np.zeros((n, len(CHANNELS)))
        read = np.zeros(n)
        read[ia + d - 1] = 1.0  # m(k) = a(k - d)
        commanded = -gain * read
        commanded[iforce:iforce + span] -= 1.0
        if output == COMMAND:
            force, book = commanded + model.anti_spring_n_per_m * (unit[ix] - read), commanded
        elif output == ZERO:
            force, book = np.zeros(n), np.zeros(n) if law_history == "applied" else commanded
        else:
            force = unit[iprev] + model.anti_spring_n_per_m * (unit[ix] - unit[ixp])
            book = unit[iforce] if law_history == "applied" else commanded
        a[ix] = unit[ix] + (ts / drag) * force  # x(k+1) = x + (t_s/gamma) force + h_A + h_B + h_C
        b[ix, [0, 2, 3]] = 1.0
        if e > 0:  # the new frame a(k) = x + (E / 8 gamma)(force - force(k-1)) + (g_A - g_C(k-1)) / E + nu
            a[ia] = unit[ix] + (e / (8.0 * drag)) * (force - unit[iprev])
            a[ia, igc] -= 1.0 / e
            b[ia, 1] = 1.0 / e
        else:
            a[ia] = unit[ix]
        b[ia, 5] = 1.0
        for i in range(1, n_frames):  # the older frames shift down
            a[ia + i, ia + i - 1] = 1.0
        a[iforce] = book
        for i in range(1, n_forces):
            a[iforce + i, iforce + i - 1] = 1.0
        a[iprev] = force
        b[igc, 4] = 1.0
        a[ixp] = unit[ix]
        key = d if outputs is None else (d, output)
        transitions[key], inputs[key], readouts[key] = a, b, read
    return JumpLinearLoop(transitions, inputs, readouts, model.noise_covariance())


def _probabilities(delay_probabilities: dict) -> dict:
    p = {(int(d[0]), d[1]) if isinstance(d, tuple) else int(d): float(w) for d, w in delay_probabilities.items() if w > 0}
    total = sum(p.values())
    if not p or abs(total - 1.0) > 1e-9 or min(p.values()) < 0:
        raise ValueError(f"delay probabilities must be non-negative and sum to 1, got {delay_probabilities!r}")
    return p


def _loop_for(model: LoopModel, p: dict, delay_model: str, law_history: str) -> JumpLinearLoop:
    """The loop whose modes are the keys of p: delays d, or (d, output mode) pairs."""
    if all(isinstance(key, tuple) for key in p):
        return jump_linear_loop(model, {d for d, _ in p}, delay_model, sorted({o for _, o in p}), law_history)
    return jump_linear_loop(model, p, delay_model)


def output_fault_probabilities(fault_probabilities: dict, delay_steps: int) -> dict:
    """{(d, mode): p} at the constant delay d for the coil output's modes drawn i.i.d. per tick: {ZERO: p_0, HOLD: p_h}
    (the rest COMMAND)."""
    faults = {str(o): float(w) for o, w in fault_probabilities.items()}
    if set(faults) - {ZERO, HOLD} or any(w < 0 for w in faults.values()) or sum(faults.values()) > 1:
        raise ValueError(f"fault probabilities must be {{'zero': p, 'hold': p}}, non-negative, summing to at most 1, got {fault_probabilities!r}")
    return {(int(delay_steps), COMMAND): 1.0 - sum(faults.values()), **{(int(delay_steps), o): w for o, w in faults.items()}}


def mean_square_spectral_radius(model: LoopModel, delay_probabilities: dict, delay_model: str = "measured", law_history: str = "applied") -> float:
    """Spectral radius of sum_d p_d A_d (x) A_d: below 1 means the second moments converge (mean-square stable);
    for a constant delay it is the square of the largest pole radius. Keys: delays d, or (d, output mode) pairs
    (output_fault_probabilities)."""
    p = _probabilities(delay_probabilities)
    loop = _loop_for(model, p, delay_model, law_history)
    second = sum(w * np.kron(loop.transitions[d], loop.transitions[d]) for d, w in p.items())
    return float(np.max(np.abs(np.linalg.eigvals(second))))


def _stationary_second_moment(loop: JumpLinearLoop, p: dict) -> np.ndarray:
    """The fixed point P of P = sum_d p_d (A_d P A_d^T + B_d Q B_d^T); ValueError when not mean-square stable."""
    n = next(iter(loop.transitions.values())).shape[0]
    second = sum(w * np.kron(loop.transitions[d], loop.transitions[d]) for d, w in p.items())
    radius = float(np.max(np.abs(np.linalg.eigvals(second))))
    if radius >= 1.0:
        raise ValueError(f"not mean-square stable (spectral radius {radius:.4f}); no stationary statistics")
    q = loop.noise_covariance
    forcing = sum(w * loop.inputs[d] @ q @ loop.inputs[d].T for d, w in p.items())
    cov = np.linalg.solve(np.eye(n * n) - second, forcing.reshape(-1)).reshape(n, n)
    return 0.5 * (cov + cov.T)


def random_delay_statistics(model: LoopModel, delay_probabilities: dict, delay_model: str = "measured",
                            max_lag: int = 1024, law_history: str = "applied") -> LoopStatistics:
    """Exact stationary std of the measured and the true position (m) for delays drawn i.i.d. per tick with these
    probabilities ({d: p}; or {(d, output mode): p} with the coil output's faults, output_fault_probabilities), and the
    measured autocovariance; raises ValueError when not mean-square stable."""
    p = _probabilities(delay_probabilities)
    loop = _loop_for(model, p, delay_model, law_history)
    cov = _stationary_second_moment(loop, p)
    mean_a = sum(w * loop.transitions[d] for d, w in p.items())
    mean_c = sum(w * loop.readouts[d] for d, w in p.items())
    var_m = sum(w * loop.readouts[d] @ cov @ loop.readouts[d] for d, w in p.items())
    cross = sum(w * loop.transitions[d] @ cov @ loop.readouts[d] for d, w in p.items())  # E[s(k+1) m(k)]
    acov = np.empty(max_lag)
    acov[0] = var_m
    v = cross
    for lag in range(1, max_lag):
        acov[lag] = mean_c @ v
        v = mean_a @ v
    return LoopStatistics(float(np.sqrt(var_m)), float(np.sqrt(cov[0, 0])), acov)


def measurement_frame_random_delay_statistics(model: LoopModel, anti_spring_a_n_per_m, noise_m, rotation: np.ndarray,
                                              delay_probabilities: dict, delay_model: str = "measured",
                                              law_history: str = "applied") -> tuple[np.ndarray, np.ndarray]:
    """Exact covariance (3, 3) of the measured and of the true position in the measurement frame under i.i.d. delays:
    the three actuation axes (each its own kappa) as one jump-linear system, the delay shared, the measurement
    noise white per measurement axis (so correlated between actuation axes), as measurement_frame_statistics."""

    p = _probabilities(delay_probabilities)
    joint, true_rows = _measurement_frame_loop(model, anti_spring_a_n_per_m, noise_m, rotation, p, delay_model, law_history)
    cov = _stationary_second_moment(joint, p)
    cov_m_a = sum(w * joint.readouts[d] @ cov @ joint.readouts[d].T for d, w in p.items())
    cov_x_a = true_rows @ cov @ true_rows.T
    return rotation @ cov_m_a @ rotation.T, rotation @ cov_x_a @ rotation.T


def _measurement_frame_loop(model: LoopModel, anti_spring_a_n_per_m, noise_m, rotation: np.ndarray, modes, delay_model: str,
                            law_history: str) -> tuple[JumpLinearLoop, np.ndarray]:
    """The three actuation axes (each its own kappa) as one jump-linear loop over `modes` (delays, or (d, output mode)
    pairs), the measurement noise white per measurement axis; and the rows (3, 3n) reading the true actuation-axis
    positions from the joint state."""
    p = dict.fromkeys(modes, 1.0)
    axes = [_loop_for(LoopModel(**{**model.__dict__, "anti_spring_n_per_m": float(kappa), "measurement_noise_m": 0.0}), p, delay_model, law_history)
            for kappa in np.asarray(anti_spring_a_n_per_m, dtype=float)]
    q = block_diag(*[axis.noise_covariance for axis in axes])
    nu = [i * len(CHANNELS) + 5 for i in range(3)]
    q[np.ix_(nu, nu)] = rotation.T @ np.diag(np.asarray(noise_m, dtype=float) ** 2) @ rotation
    joint = JumpLinearLoop({d: block_diag(*[a.transitions[d] for a in axes]) for d in p},
                           {d: block_diag(*[a.inputs[d] for a in axes]) for d in p},
                           {d: block_diag(*[a.readouts[d][None, :] for a in axes]) for d in p}, q)
    n = axes[0].transitions[next(iter(p))].shape[0]
    true_rows = np.zeros((3, 3 * n))
    true_rows[range(3), [i * n for i in range(3)]] = 1.0
    return joint, true_rows


# --- a known sequence of modes --------------------------------------------------------------------------------------
#
# When the modes that occurred are known tick by tick (a real-time run: which frame's command the plant held over each
# tick, or none), the loop is a linear time-varying system along that sequence, and as long as the sequence does not
# depend on the bead (a busy computer's stalls do not), the second moment follows it exactly:
#     P(k+1) = A_{m_k} P(k) A_{m_k}^T + B_{m_k} Q B_{m_k}^T,
# whatever the correlation of the modes in time (runs of late ticks, a stall). The expected sample variance over the
# window is the mean of P(k) over its ticks (zero mean). The i.i.d. theory above gives the same only for modes drawn
# independently per tick; runs of holds or late frames make a larger spread than their frequencies alone.


def mode_sequence_mean_second_moment(loop: JumpLinearLoop, sequence, initial: np.ndarray, rtol: float = 1e-12) -> tuple[np.ndarray, np.ndarray]:
    """Mean over k = 1..N of P(k) along sequence (N modes, keys of loop.transitions) from P(0) = initial, and the mean
    of the readout's second moment C_{m_k} P(k) C_{m_k}^T (the measured position at each tick). A run of one mode is
    stepped until P settles to rtol (then the rest of the run adds the settled P), so long runs cost little."""
    sequence = list(sequence)
    if not sequence:
        raise ValueError("an empty sequence of modes has no mean")
    missing = set(sequence) - set(loop.transitions)
    if missing:
        raise ValueError(f"modes {sorted(missing, key=str)} are not modes of the loop")
    forcing = {m: loop.inputs[m] @ loop.noise_covariance @ loop.inputs[m].T for m in set(sequence)}
    cov, total, total_read = np.array(initial, dtype=float), np.zeros_like(initial, dtype=float), 0.0
    k = 0
    while k < len(sequence):
        mode, a, c = sequence[k], loop.transitions[sequence[k]], loop.readouts[sequence[k]]
        run_end = k
        while run_end < len(sequence) and sequence[run_end] == mode:
            run_end += 1
        while k < run_end:
            new = a @ cov @ a.T + forcing[mode]
            settled = np.max(np.abs(new - cov)) <= rtol * np.max(np.abs(new))
            cov = 0.5 * (new + new.T)
            repeat = run_end - k if settled else 1
            total += repeat * cov
            total_read = total_read + repeat * (c @ cov @ c.T)
            k += repeat
    return total / len(sequence), total_read / len(sequence)


def mode_sequence_monte_carlo(loop: JumpLinearLoop, sequence, initial: np.ndarray, realizations: int,
                              rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Monte Carlo of the same loop along the same sequence: for each of `realizations` independent runs (start drawn
    from N(0, initial)), the mean over the sequence's ticks of x^2 and of x (x the state's first entry, the true
    position). The first averages to mode_sequence_mean_second_moment's P[0, 0]; mean x^2 - (mean x)^2 is each run's
    sample variance, whose spread says how far one run's std can fall from its theory when a few long runs of faults
    carry much of the variance."""
    values, vectors = np.linalg.eigh(np.asarray(initial, dtype=float))
    state = (vectors * np.sqrt(np.clip(values, 0.0, None))) @ rng.standard_normal((len(values), realizations))
    root = _matrix_sqrt(loop.noise_covariance)
    total, total_sq = np.zeros(realizations), np.zeros(realizations)
    for mode in sequence:
        state = loop.transitions[mode] @ state + loop.inputs[mode] @ (root @ rng.standard_normal((root.shape[1], realizations)))
        total += state[0]
        total_sq += state[0] ** 2
    return total_sq / len(sequence), total / len(sequence)


def measurement_frame_mode_sequence_statistics(model: LoopModel, anti_spring_a_n_per_m, noise_m, rotation: np.ndarray, sequence,
                                               delay_model: str = "measured", law_history: str = "applied",
                                               initial_mode=None) -> tuple[np.ndarray, np.ndarray]:
    """Exact covariance (3, 3), averaged over the ticks of `sequence`, of the measured and of the true position in the
    measurement frame, for that known sequence of modes (delays d, or (d, output mode) pairs, one per tick), starting
    from the stationary state of initial_mode (default: the most frequent mode of the sequence)."""
    sequence = [(int(m[0]), m[1]) if isinstance(m, tuple) else int(m) for m in sequence]
    if not sequence:
        raise ValueError("an empty sequence of modes has no mean")
    modes = sorted(set(sequence), key=str)
    if initial_mode is None:
        values, counts = np.unique(np.array([str(m) for m in sequence]), return_counts=True)
        initial_mode = next(m for m in modes if str(m) == values[np.argmax(counts)])
    joint, true_rows = _measurement_frame_loop(model, anti_spring_a_n_per_m, noise_m, rotation, [*modes, initial_mode], delay_model, law_history)
    a = joint.transitions[initial_mode]
    if np.max(np.abs(np.linalg.eigvals(a))) >= 1.0:
        raise ValueError(f"the initial mode {initial_mode} is not stable: no stationary state to start from")
    b = joint.inputs[initial_mode]
    initial = solve_discrete_lyapunov(a, b @ joint.noise_covariance @ b.T)  # P = A P A^T + B Q B^T
    cov, cov_m_a = mode_sequence_mean_second_moment(joint, sequence, initial)
    return rotation @ cov_m_a @ rotation.T, rotation @ (true_rows @ cov @ true_rows.T) @ rotation.T
