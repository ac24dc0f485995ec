"""One-sided power spectral density of a sampled position record, by blocking.

The record (or several independent records of the same process) is cut into
non-overlapping blocks of L samples; each block's mean is removed, and the
one-sided periodogram of every block (scipy.signal.welch with no overlap) is
averaged. Optionally the Fourier frequencies are then merged into bins
equally spaced in log f. Units: metres in, m^2/Hz out.

What the likelihood of the fit (psd_fit.py) needs from this estimator:

- At an interior Fourier frequency j/(L t_s), 0 < j < L/2, one block's
  periodogram of a Gaussian stationary record is exponentially distributed
  about its expectation (a chi-square with 2 degrees of freedom), and values
  at different Fourier frequencies and from different blocks are
  independent up to O(tau_c / L) (tau_c the correlation time). A point that
  averages n such values is then gamma distributed with shape n and mean
  E[P]. The Nyquist value (optional; doubled into a density like the
  others, as it covers only half a bin) has one degree of freedom (shape
  1/2 per block); the DC value is removed with the block mean and not
  returned.
- With no window (the default) this independence holds; the cost is leakage,
  E[P_j] = 2 t_s sum_k (1 - |k|/L) gamma(k) exp(-i 2 pi j k / L), which the
  exact model reproduces from its autocovariance (psd_fit.py), so nothing
  is lost. A Hann window reduces leakage but correlates neighbouring bins
  (coefficient (2/3)^2 = 0.44 between adjacent periodogram values), which a
  likelihood that treats the points as independent would miscount: it is
  offered for display, and the fit refuses it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy import signal

BOXCAR = "boxcar"
HANN = "hann"
WINDOWS = (BOXCAR, HANN)


@dataclass(frozen=True)
class BlockedPsd:
    """A blocked (and optionally log-binned) one-sided PSD, SI units.

    Point p averages n_averaged[p] raw periodogram values: n_blocks blocks at
    each raw Fourier frequency that belongs to it (point_of_raw). Its
    sampling law is gamma with shape gamma_shape[p] (n_averaged, halved for
    the Nyquist value) and mean equal to the expected periodogram.
    """

    frequency_hz: np.ndarray  # (P,) mean frequency of the raw frequencies of each point
    psd_m2_per_hz: np.ndarray  # (P,) mean one-sided periodogram
    n_averaged: np.ndarray  # (P,) number of raw periodogram values averaged
    gamma_shape: np.ndarray  # (P,) shape of each point's gamma law
    raw_frequency_hz: np.ndarray  # (Q,) the Fourier frequencies j / (L t_s) used
    raw_psd_m2_per_hz: np.ndarray  # (Q,) block-averaged periodogram at each raw frequency
    point_of_raw: np.ndarray  # (Q,) index of the point each raw frequency belongs to
    sample_time_s: float
    block_length: int
    n_blocks: int
    window: str = BOXCAR

    @property
    def resolution_hz(self) -> float:
        """Spacing of the Fourier frequencies, 1 / (L t_s)."""
        return 1.0 / (self.block_length * self.sample_time_s)

    @property
    def raw_index(self) -> np.ndarray:
        """Fourier index j of each raw frequency."""
        return np.rint(self.raw_frequency_hz / self.resolution_hz).astype(int)

    def average_over_points(self, raw_values: np.ndarray) -> np.ndarray:
        """Mean of per-raw-frequency values (..., Q) over the members of each point (..., P)."""
        raw_values = np.asarray(raw_values, dtype=float)
        counts = np.bincount(self.point_of_raw, minlength=self.frequency_hz.size)
        flat = raw_values.reshape(-1, raw_values.shape[-1])
        sums = np.stack([np.bincount(self.point_of_raw, weights=row, minlength=counts.size) for row in flat])
        return (sums / counts).reshape(raw_values.shape[:-1] + (counts.size,))

    def variance_m2(self) -> float:
        """Integral of the PSD over the raw frequencies, the Nyquist one over half a bin
        (Parseval: the mean block variance, when the Nyquist value is kept and there is no window)."""
        weight = np.where(2 * self.raw_index == self.block_length, 0.5, 1.0)
        return float(np.sum(weight * self.raw_psd_m2_per_hz) * self.resolution_hz)

    def lag_window(self) -> np.ndarray:
        """c_w(k) = sum_n w_n w_(n+k) / sum_n w_n^2 for k = 0 .. L-1 (1 - k/L with no window)."""
        w = signal.get_window(self.window, self.block_length)
        c = np.correlate(w, w, mode="full")[self.block_length - 1:]
        return c / c[0]

    def band(self, f_min_hz: float = 0.0, f_max_hz: float = np.inf) -> BlockedPsd:
        """The points whose frequency lies in [f_min_hz, f_max_hz], with their raw frequencies."""
        keep = (self.frequency_hz >= f_min_hz) & (self.frequency_hz <= f_max_hz)
        if not keep.any():
            raise ValueError(f"no PSD point in [{f_min_hz}, {f_max_hz}] Hz")
        new_index = np.cumsum(keep) - 1
        raw_keep = keep[self.point_of_raw]
        return replace(
            self,
            frequency_hz=self.frequency_hz[keep],
            psd_m2_per_hz=self.psd_m2_per_hz[keep],
            n_averaged=self.n_averaged[keep],
            gamma_shape=self.gamma_shape[keep],
            raw_frequency_hz=self.raw_frequency_hz[raw_keep],
            raw_psd_m2_per_hz=self.raw_psd_m2_per_hz[raw_keep],
            point_of_raw=new_index[self.point_of_raw[raw_keep]],
        )


def blocked_psd(
    position_m,
    sample_time_s: float,
    block_length: int,
    window: str | None = None,
    bins_per_decade: float | None = None,
    keep_nyquist: bool = False,
) -> BlockedPsd:
    """Mean one-sided periodogram (m^2/Hz) of non-overlapping blocks of a position record.

    position_m: (N,) one record, or (N, R) R independent records of the same
    process (metres, one sample per t_s). Each column gives floor(N / L)
    blocks; the remainder is dropped. window: None or 'boxcar' (no window, what
    the fit needs) or 'hann'. bins_per_decade: merge the Fourier frequencies
    into logarithmic bins (None: one point per Fourier frequency).
    """
    x = np.asarray(position_m, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2:
        raise ValueError(f"position_m must be (N,) or (N, R), got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("position_m must be finite")
    if not (np.isfinite(sample_time_s) and sample_time_s > 0):
        raise ValueError(f"sample_time_s must be positive, got {sample_time_s!r}")
    block_length = int(block_length)
    if block_length < 4:
        raise ValueError(f"block_length must be >= 4, got {block_length!r}")
    per_record = x.shape[0] // block_length
    if per_record < 1:
        raise ValueError(f"the record ({x.shape[0]} samples) is shorter than one block ({block_length})")
    window = BOXCAR if window is None else window
    if window not in WINDOWS:
        raise ValueError(f"window must be one of {WINDOWS} or None, got {window!r}")
    used = x[: per_record * block_length]
    frequency, power = signal.welch(
        used, fs=1.0 / sample_time_s, window=window, nperseg=block_length, noverlap=0,
        detrend="constant", return_onesided=True, scaling="density", axis=0, average="mean",
    )
    power = power.mean(axis=1)  # every record contributes the same number of blocks
    n_blocks = per_record * x.shape[1]
    has_nyquist = block_length % 2 == 0
    last = frequency.size - 1 if (has_nyquist and not keep_nyquist) else frequency.size
    raw_f, raw_p = frequency[1:last], power[1:last].copy()
    shape_per_block = np.ones(raw_f.size)
    if has_nyquist and keep_nyquist:
        raw_p[-1] *= 2.0  # welch's Nyquist value covers half a bin: double it into a density
        shape_per_block[-1] = 0.5
    if bins_per_decade is None:
        point_of_raw = np.arange(raw_f.size)
    else:
        if not (np.isfinite(bins_per_decade) and bins_per_decade > 0):
            raise ValueError(f"bins_per_decade must be positive, got {bins_per_decade!r}")
        label = np.floor(bins_per_decade * np.log10(raw_f / raw_f[0]) + 1e-9).astype(int)
        if has_nyquist and keep_nyquist:
            label[-1] = label.max() + 1  # the Nyquist value (shape 1/2) stays on its own
        _, point_of_raw = np.unique(label, return_inverse=True)
    counts = np.bincount(point_of_raw)
    result = BlockedPsd(
        frequency_hz=np.bincount(point_of_raw, weights=raw_f) / counts,
        psd_m2_per_hz=np.bincount(point_of_raw, weights=raw_p) / counts,
        n_averaged=counts * n_blocks,
        gamma_shape=np.bincount(point_of_raw, weights=shape_per_block) * n_blocks,
        raw_frequency_hz=raw_f,
        raw_psd_m2_per_hz=raw_p,
        point_of_raw=point_of_raw,
        sample_time_s=float(sample_time_s),
        block_length=block_length,
        n_blocks=n_blocks,
        window=window,
    )
    return result
