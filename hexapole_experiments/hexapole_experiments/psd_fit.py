"""Models of the controlled Brownian PSD and their maximum-likelihood fit (paper Sec. IV-C).

Two models of the one-sided PSD of the measured position under a
proportional law, F = K_p (x_d - x_m) (eq. 12):

- continuous, the paper's eq. (15):
      S(f) = 4 gamma k_B T / |i gamma 2 pi f + K_p exp(-i 2 pi f t_d)|^2 + 2 t_s sigma^2,
  t_d = 2.5 t_s, with a white measurement-noise floor;
- discrete, exact: the sampled loop that the simulator implements and
  hexapole_control.closed_loop_theory models (zero-order-hold force, frames
  exposure-averaged over a full frame half a tick out of phase with the
  control ticks, a two-step delay as in eq. 17, white measurement noise, the
  residual anti-spring kappa (x - x_m) of each actuation axis). Its spectrum
  is built from that module's impulse responses, so the loop is modelled in
  one place only; aliasing and exposure blur are in it by construction.

The fit maximises the likelihood of a blocked periodogram (psd.py): point p,
the mean of n_p independent exponential values, is gamma distributed with
shape n_p and mean mu_p, so -log L = sum_p n_p (P_p / mu_p + ln mu_p) + const.
Its Fisher information is I_ab = sum_p n_p (d_a mu_p)(d_b mu_p) / mu_p^2;
the standard errors are sqrt(diag(I^-1)). mu is the expected periodogram:
the spectrum convolved with the block's Fejer kernel (exactly, from the
model's autocovariance) for the discrete model, the bare spectrum for eq. (15)
as in the paper. Free parameters: K_p (N/m), optionally the diffusion
coefficient D (the thermal amplitude 4 gamma k_B T = 4 gamma^2 D) and the
measurement-noise variance sigma^2 (m^2) of the fitted axis; gamma and t_s
are known. The PSD is linear in D and sigma^2, so these are solved exactly
(Fisher scoring) for every trial K_p, which is found by a bounded 1-D search.
Goodness of fit: Pearson chi2 = sum_p n_p (P_p - mu_p)^2 / mu_p^2, whose
expected value is the dof and whose spread is sqrt(sum_p (2 + 6 / n_p)).
A log-binned point averages values with slightly different means: it is
given the summed shape and the bin-averaged mean (exact in the mean,
approximate in the law); calibrate on unbinned points where it matters.
K_p is the effective gain; force_gain_n turns it into k_Ihat (eq. 12).
The models, the likelihood and measured numbers: docs/psd-calibration.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from typing import Callable, Sequence

import numpy as np
from scipy import optimize

from hexapole_control.closed_loop_theory import LoopModel, impulse_responses
from hexapole_control.stability import PROPORTIONAL, spectral_radius, stability_bound_n_per_m

from .psd import BOXCAR, BlockedPsd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

GAIN = "gain_n_per_m"
DIFFUSION = "diffusion_m2_per_s"
NOISE = "noise_variance_m2"
TAIL_TOLERANCE = 1e-10
"""Relative size of the impulse response at its truncation (the spectrum is then exact to ~1e-10)."""


@dataclass(frozen=True)
class SampledLoop:
    """The simulated loop seen along one measurement axis, all SI.

    anti_spring_n_per_m: kappa per actuation axis (InverseForceModel.anti_spring_n_per_m());
    measurement_noise_m: white-noise std per measurement axis; rotation: R with
    p_m = R p_a (None: identity, actuation and measurement axes alike);
    axis: the measurement axis whose PSD is modelled.
    """

    drag_n_s_per_m: float
    diffusion_m2_per_s: float
    sample_time_s: float = 0.005
    delay_steps: int = 2
    exposure_time_s: float = 0.005
    anti_spring_n_per_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    measurement_noise_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotation: np.ndarray | None = field(default=None, compare=False)
    axis: int = 0
    law: str = PROPORTIONAL

    @property
    def rotation_matrix(self) -> np.ndarray:
        return np.eye(3) if self.rotation is None else np.asarray(self.rotation, dtype=float)

    def loop_model(self, gain_n_per_m: float, anti_spring_n_per_m: float) -> LoopModel:
        """closed_loop_theory's model of one actuation axis, per unit diffusion and without noise."""
        return LoopModel(
            self.law, float(gain_n_per_m), self.drag_n_s_per_m, 1.0, self.sample_time_s,
            self.delay_steps, self.exposure_time_s, 0.0, float(anti_spring_n_per_m),
        )

    def stability_bound_n_per_m(self) -> float:
        """Largest stable gain of this loop (hexapole_control.stability, exposure included), N/m."""
        return _stability_bound(self.law, self.delay_steps, self.sample_time_s, self.drag_n_s_per_m, self.exposure_time_s)

    def coefficients(self) -> np.ndarray:
        """(D, sigma_x^2, sigma_y^2, sigma_z^2): the weights of the four spectral components."""
        return np.r_[self.diffusion_m2_per_s, np.asarray(self.measurement_noise_m, dtype=float) ** 2]


# ---------------------------------------------------------------- discrete model


@lru_cache(maxsize=64)
def _stability_bound(law: str, delay_steps: int, sample_time_s: float, drag: float, exposure_time_s: float) -> float:
    return stability_bound_n_per_m(law, delay_steps, sample_time_s, drag, exposure_time_s)


def _responses(loop: SampledLoop, gain_n_per_m: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per actuation axis: closed_loop_theory's measured impulse responses (n, 6) and the square
    root (5, 5) of the thermal channels' covariance per unit diffusion."""
    rho = spectral_radius(loop.law, gain_n_per_m, loop.delay_steps, loop.sample_time_s, loop.drag_n_s_per_m, loop.exposure_time_s)
    if not rho < 1.0:
        raise ValueError(f"the loop is unstable at gain {gain_n_per_m!r} N/m")
    n_lags = int(np.clip(np.ceil(np.log(TAIL_TOLERANCE) / np.log(max(rho, 1e-3))) + 4 * loop.delay_steps + 16, 64, 1 << 16))
    cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}
    out = []
    for kappa in np.asarray(loop.anti_spring_n_per_m, dtype=float):
        if kappa not in cache:
            model = loop.loop_model(gain_n_per_m, kappa)
            while True:
                measured, _ = impulse_responses(model, n_lags)
                scale = np.abs(measured).max()
                if np.abs(measured[-max(n_lags // 8, 8):]).max() <= 100 * TAIL_TOLERANCE * scale or n_lags >= 1 << 16:
                    break
                n_lags *= 2
            values, vectors = np.linalg.eigh(model.noise_covariance()[:5, :5])
            cache[kappa] = (measured, vectors * np.sqrt(np.clip(values, 0.0, None)))
        out.append(cache[kappa])
    return out


def _components(loop: SampledLoop, responses: list[tuple[np.ndarray, np.ndarray]], transfer: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """Two-sided spectra (4, n_omega), m^2 per unit of each coefficient (D, sigma_x^2, sigma_y^2, sigma_z^2).

    transfer maps impulse responses (n, 6) to their transforms (n_omega, 6) at the wanted
    frequencies. Thermal part: sum_a R_ia^2 |H_a S_a|^2 (independent actuation axes); noise
    of measurement axis j: |sum_a R_ia R_ja H_nu,a|^2 (white per measurement axis).
    """
    rotation, i = loop.rotation_matrix, loop.axis
    thermal = 0.0
    noise = 0.0
    for a, (measured, root) in enumerate(responses):
        h = transfer(measured)
        thermal = thermal + rotation[i, a] ** 2 * np.sum(np.abs(h[:, :5] @ root) ** 2, axis=1)
        noise = noise + rotation[i, a] * rotation[:, a][:, None] * h[None, :, 5]
    return np.vstack([thermal, np.abs(noise) ** 2])


def _grid_components(loop: SampledLoop, gain_n_per_m: float, block_length: int) -> tuple[np.ndarray, int]:
    """Two-sided spectra (4, M/2 + 1) on the grid 2 pi m / M, M a multiple of the block length
    at least twice the response and the block (so the autocovariance does not wrap)."""
    responses = _responses(loop, gain_n_per_m)
    m = block_length
    while m < 2 * max(block_length, max(r.shape[0] for r, _ in responses)):
        m *= 2
    return _components(loop, responses, lambda r: np.fft.rfft(r, n=m, axis=0)), m


def _autocovariance_components(loop: SampledLoop, gain_n_per_m: float, block_length: int) -> tuple[np.ndarray, np.ndarray, int]:
    grid, m = _grid_components(loop, gain_n_per_m, block_length)
    return np.fft.irfft(grid, n=m, axis=1)[:, :block_length], grid, m


def _periodogram_components(loop: SampledLoop, gain_n_per_m: float, psd: BlockedPsd, exact_periodogram: bool) -> np.ndarray:
    """One-sided expected periodogram (4, Q) at the raw frequencies, per unit coefficient.

    Exact: E[P_j] = 2 t_s sum_|k|<L c_w(k) gamma(k) exp(-i 2 pi j k / L), c_w the block's lag
    window; otherwise the spectrum itself, 2 t_s S(2 pi j / L) (psd.py doubles Nyquist too).
    """
    length, j = psd.block_length, psd.raw_index
    factor = 2.0 * psd.sample_time_s
    acov, grid, m = _autocovariance_components(loop, gain_n_per_m, length)
    if not exact_periodogram:
        return factor * grid[:, j * (m // length)]
    weighted = acov * psd.lag_window()
    circular = weighted.copy()
    circular[:, 1:] += weighted[:, :0:-1]  # lag -(L - k) falls on k modulo L
    return factor * np.fft.fft(circular, axis=1).real[:, j]


def discrete_spectrum_m2_per_hz(loop: SampledLoop, gain_n_per_m: float, frequency_hz) -> np.ndarray:
    """Exact one-sided PSD (m^2/Hz) of the sampled measurement at frequencies in [0, 1 / (2 t_s)]."""
    f = np.atleast_1d(np.asarray(frequency_hz, dtype=float))
    omega = 2.0 * np.pi * f * loop.sample_time_s

    kernels: dict[int, np.ndarray] = {}

    def transfer(r: np.ndarray) -> np.ndarray:
        n = r.shape[0]
        if n not in kernels:
            kernels[n] = np.exp(-1j * np.outer(omega, np.arange(n)))
        return kernels[n] @ r

    return 2.0 * loop.sample_time_s * (loop.coefficients() @ _components(loop, _responses(loop, gain_n_per_m), transfer))


def discrete_autocovariance_m2(loop: SampledLoop, gain_n_per_m: float, max_lag: int) -> np.ndarray:
    """Exact autocovariance (m^2) of the measurement at lags 0 .. max_lag - 1."""
    acov, _, _ = _autocovariance_components(loop, gain_n_per_m, int(max_lag))
    return loop.coefficients() @ acov


def discrete_expected_periodogram_m2_per_hz(loop: SampledLoop, gain_n_per_m: float, psd: BlockedPsd, exact_periodogram: bool = True) -> np.ndarray:
    """Expected value (m^2/Hz) of each point of `psd` under the discrete model (leakage included if exact)."""
    return psd.average_over_points(loop.coefficients() @ _periodogram_components(loop, gain_n_per_m, psd, exact_periodogram))


# -------------------------------------------------------------- continuous model


def continuous_spectrum_m2_per_hz(
    frequency_hz, gain_n_per_m: float, drag_n_s_per_m: float, diffusion_m2_per_s: float,
    delay_s: float, noise_m: float = 0.0, sample_time_s: float = 0.005,
) -> np.ndarray:
    """Eq. (15), 4 gamma k_B T / |i gamma w + K_p exp(-i w t_d)|^2 with k_B T = gamma D, plus 2 t_s sigma^2."""
    return np.array([diffusion_m2_per_s, noise_m**2]) @ _continuous_components(np.asarray(frequency_hz, dtype=float), gain_n_per_m, drag_n_s_per_m, delay_s, sample_time_s)


def _continuous_components(frequency_hz: np.ndarray, gain_n_per_m: float, drag: float, delay_s: float, sample_time_s: float) -> np.ndarray:
    omega = 2.0 * np.pi * frequency_hz
    denominator = np.abs(1j * drag * omega + gain_n_per_m * np.exp(-1j * omega * delay_s)) ** 2
    return np.vstack([4.0 * drag**2 / denominator, np.full_like(omega, 2.0 * sample_time_s)])


# ------------------------------------------------------------------------- fit


@dataclass(frozen=True)
class PsdFit:
    """Maximum-likelihood fit of a model to a blocked PSD."""

    model: str  # 'discrete' or 'continuous'
    parameters: dict  # gain_n_per_m, diffusion_m2_per_s, noise_variance_m2 (fitted or held)
    standard_errors: dict  # of the fitted parameters only
    covariance: np.ndarray  # of the fitted parameters, in the order of `fitted`
    fitted: tuple  # names of the fitted parameters
    chi2: float  # Pearson: sum n_p (P_p - mu_p)^2 / mu_p^2
    dof: int  # points - fitted parameters
    chi2_per_dof_spread: float  # expected std of chi2 / dof: sqrt(sum (2 + 6 / n_p)) / dof
    negative_log_likelihood: float
    frequency_hz: np.ndarray
    data_m2_per_hz: np.ndarray
    model_m2_per_hz: np.ndarray
    gamma_shape: np.ndarray
    converged: bool

    @property
    def gain_n_per_m(self) -> float:
        return float(self.parameters[GAIN])

    @property
    def gain_se_n_per_m(self) -> float:
        return float(self.standard_errors[GAIN])

    @property
    def chi2_per_dof(self) -> float:
        return self.chi2 / self.dof

    @property
    def normalised_residuals(self) -> np.ndarray:
        """(P - mu) / (mu / sqrt(n)): zero mean, unit variance under the model."""
        return (self.data_m2_per_hz - self.model_m2_per_hz) / self.model_m2_per_hz * np.sqrt(self.gamma_shape)

    @property
    def noise_std_m(self) -> float:
        return float(np.sqrt(max(self.parameters[NOISE], 0.0)))


def force_gain_n(fit: PsdFit, commanded_gain_n_per_m: float, model_force_gain_n: float) -> tuple[float, float]:
    """k_Ihat and its standard error (N) from the fitted K_p (eq. 12, K_p = k_p k_Ihat).

    The controller turned the commanded K_p into the normalised digital gain
    k_p = K_p,commanded / k_Ihat,model (1/m); the actuator's true k_Ihat is K_p,fitted / k_p.
    """
    digital_gain = commanded_gain_n_per_m / model_force_gain_n
    return fit.gain_n_per_m / digital_gain, fit.gain_se_n_per_m / digital_gain


def fit_discrete_psd(
    psd: BlockedPsd,
    loop: SampledLoop,
    gain_guess_n_per_m: float | None = None,
    fit_diffusion: bool = False,
    fit_noise: bool = True,
    exact_periodogram: bool = True,
) -> PsdFit:
    """Fit K_p (and optionally D and the fitted axis's noise variance) of the exact discrete model.

    Held parameters take their values from `loop` (diffusion, the other axes' noise).
    exact_periodogram=False fits the bare spectrum instead of the expected periodogram.
    """
    _check_window(psd)
    free = np.array([fit_diffusion] + [fit_noise and j == loop.axis for j in range(3)])
    names = [DIFFUSION] + [NOISE if j == loop.axis else f"noise_variance_{j}_m2" for j in range(3)]
    bound = loop.stability_bound_n_per_m()

    def basis(gain: float) -> np.ndarray:
        return psd.average_over_points(_periodogram_components(loop, gain, psd, exact_periodogram))

    result = _fit(psd, "discrete", basis, loop.coefficients(), free, names, _guess(psd, loop.drag_n_s_per_m, loop.diffusion_m2_per_s, gain_guess_n_per_m), 0.98 * bound)
    keep = {GAIN, DIFFUSION, NOISE}
    return PsdFit(**{**result.__dict__, "parameters": {k: v for k, v in result.parameters.items() if k in keep}})


def fit_continuous_psd(
    psd: BlockedPsd,
    drag_n_s_per_m: float,
    diffusion_m2_per_s: float,
    delay_s: float | None = None,
    noise_m: float = 0.0,
    gain_guess_n_per_m: float | None = None,
    fit_diffusion: bool = False,
    fit_noise: bool = True,
) -> PsdFit:
    """Fit K_p (and optionally D and the noise floor) of eq. (15); t_d defaults to 2.5 t_s."""
    _check_window(psd)
    delay = 2.5 * psd.sample_time_s if delay_s is None else float(delay_s)

    def basis(gain: float) -> np.ndarray:
        return psd.average_over_points(_continuous_components(psd.raw_frequency_hz, gain, drag_n_s_per_m, delay, psd.sample_time_s))

    guess = _guess(psd, drag_n_s_per_m, diffusion_m2_per_s, gain_guess_n_per_m)
    return _fit(psd, "continuous", basis, np.array([diffusion_m2_per_s, noise_m**2]), np.array([fit_diffusion, fit_noise]), [DIFFUSION, NOISE], guess, np.inf)


def _check_window(psd: BlockedPsd) -> None:
    if psd.window != BOXCAR:
        raise ValueError(f"the likelihood needs independent points: fit a PSD taken with no window, not {psd.window!r}")


def _guess(psd: BlockedPsd, drag: float, diffusion: float, gain_guess: float | None) -> float:
    """K_p from the low-frequency plateau, S(0) = 4 gamma^2 D / K_p^2, unless given."""
    if gain_guess is not None:
        return float(gain_guess)
    low = psd.psd_m2_per_hz[: max(3, psd.frequency_hz.size // 50)].mean()
    return float(np.sqrt(4.0 * drag**2 * diffusion / low))


def _negative_log_likelihood(data: np.ndarray, shape: np.ndarray, mu: np.ndarray) -> float:
    return float(np.sum(shape * (data / mu + np.log(mu))))


def _solve_linear(data: np.ndarray, shape: np.ndarray, basis: np.ndarray, coefficients: np.ndarray, free: np.ndarray) -> np.ndarray:
    """Maximum-likelihood coefficients (>= 0) of mu = coefficients @ basis for the free ones (Fisher scoring)."""
    c = coefficients.astype(float).copy()
    if not free.any():
        return c
    held = c[~free] @ basis[~free]
    contribution = np.mean(basis[free], axis=1)
    reference = np.where(c[free] > 0, c[free], 1e-3 * data.mean() / np.where(contribution > 0, contribution, 1.0))
    rows = basis[free] * reference[:, None]  # parameters theta = c / reference, of order one
    theta = np.maximum(c[free] / reference, 0.1)

    def nll(t: np.ndarray) -> float:
        mu = held + t @ rows
        return np.inf if np.any(mu <= 0) else _negative_log_likelihood(data, shape, mu)

    current = nll(theta)
    for _ in range(200):
        mu = held + theta @ rows
        score = rows @ (shape * (data - mu) / mu**2)
        active = ~((theta <= 0) & (score < 0))
        if not active.any():
            break
        info = (rows[active] * (shape / mu**2)) @ rows[active].T
        step = np.zeros_like(theta)
        step[active] = np.linalg.solve(info, score[active])
        t = 1.0
        while t > 1e-12:
            candidate = np.maximum(theta + t * step, 0.0)
            value = nll(candidate)
            if value <= current:
                break
            t *= 0.5
        else:
            break
        change = np.max(np.abs(candidate - theta))
        theta, current = candidate, value
        if change < 1e-12 * max(1.0, np.max(np.abs(theta))):
            break
    c[free] = theta * reference
    return c


def _fit(
    psd: BlockedPsd,
    name: str,
    basis: Callable[[float], np.ndarray],
    coefficients: np.ndarray,
    free: np.ndarray,
    names: Sequence[str],
    guess: float,
    upper_bound: float,
) -> PsdFit:
    data, shape = psd.psd_m2_per_hz, psd.gamma_shape
    low, high = guess / 3.0, min(3.0 * guess, upper_bound)
    best: dict = {}

    def profile(log_gain: float) -> float:
        gain = float(np.exp(log_gain))
        b = basis(gain)
        c = _solve_linear(data, shape, b, best.get("c", coefficients), free)
        value = _negative_log_likelihood(data, shape, c @ b)
        if value < best.get("nll", np.inf):
            best.update(nll=value, c=c, gain=gain, basis=b)
        return value

    converged = False
    for _ in range(4):
        found = optimize.minimize_scalar(profile, bounds=(np.log(low), np.log(high)), method="bounded", options={"xatol": 1e-5})
        gain = float(np.exp(found.x))
        at_low, at_high = gain < low * 1.001, gain > high * 0.999
        if at_low and low > 1e-12 * guess:
            low /= 3.0
        elif at_high and high < upper_bound:
            high = min(3.0 * high, upper_bound)
        else:
            converged = not (at_low or at_high)
            break
    gain, c, b = best["gain"], best["c"], best["basis"]
    mu = c @ b
    # Fisher information over (K_p, free coefficients); dmu/dK_p by a central difference
    h = 1e-4
    d_gain = (c @ basis(gain * (1 + h)) - c @ basis(gain * (1 - h))) / (2 * h * gain)
    derivatives = np.vstack([d_gain, b[free]])
    info = (derivatives * (shape / mu**2)) @ derivatives.T
    covariance = np.linalg.inv(info)
    fitted = (GAIN,) + tuple(n for n, f in zip(names, free) if f)
    se = np.sqrt(np.diag(covariance))
    chi2 = float(np.sum(shape * (data - mu) ** 2 / mu**2))
    dof = int(data.size - len(fitted))
    return PsdFit(
        model=name,
        parameters={GAIN: gain, **{n: float(v) for n, v in zip(names, c)}},
        standard_errors=dict(zip(fitted, map(float, se))),
        covariance=covariance,
        fitted=fitted,
        chi2=chi2,
        dof=dof,
        chi2_per_dof_spread=float(np.sqrt(np.sum(2.0 + 6.0 / shape)) / dof),
        negative_log_likelihood=_negative_log_likelihood(data, shape, mu),
        frequency_hz=psd.frequency_hz,
        data_m2_per_hz=data,
        model_m2_per_hz=mu,
        gamma_shape=shape,
        converged=converged,
    )


# ------------------------------------------------------------------------ plot


def plot_psd_fits(fits: PsdFit | Sequence[PsdFit], path, title: str = "") -> None:
    """Data (of the first fit), each fit's model, and normalised residuals below, to a PNG (Agg)."""

    fits = [fits] if isinstance(fits, PsdFit) else list(fits)
    figure = Figure(figsize=(7.0, 6.5), layout="constrained")
    FigureCanvasAgg(figure)
    top, bottom = figure.subplots(2, 1, sharex=True, height_ratios=(2.2, 1.0))
    first = fits[0]
    top.loglog(first.frequency_hz, first.data_m2_per_hz, ".", color="0.55", markersize=3, label="data")
    for fit in fits:
        label = (f"{fit.model}: K_p = {fit.gain_n_per_m * 1e6:.4f} +- {fit.gain_se_n_per_m * 1e6:.4f} uN/m, "
                 f"chi2/dof = {fit.chi2_per_dof:.3f}")
        line, = top.loglog(fit.frequency_hz, fit.model_m2_per_hz, "-", linewidth=1.4, label=label)
        bottom.semilogx(fit.frequency_hz, fit.normalised_residuals, ".", markersize=3, color=line.get_color())
    for level in (-3.0, 0.0, 3.0):
        bottom.axhline(level, color="0.3", linewidth=0.6, linestyle="-" if level == 0 else ":")
    top.set_ylabel("PSD (m$^2$/Hz)")
    top.legend(fontsize=7)
    if title:
        top.set_title(title, fontsize=9)
    bottom.set_xlabel("frequency (Hz)")
    bottom.set_ylabel("(P - mu) sqrt(n) / mu")
    figure.savefig(path, dpi=120)
