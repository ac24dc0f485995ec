"""Figure helpers shared by the experiments (matplotlib, Agg backend): one place for the std-against-gain plot and saving."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import matplotlib
import matplotlib.pyplot as plt


def pyplot():

    matplotlib.use("Agg")

    return plt


def save(fig, path: Path, legend_size: float = 7) -> Path:
    for ax in fig.axes:
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=legend_size)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    pyplot().close(fig)
    return path


def std_against_gain(path: Path, table, fine_gain_n_per_m, theory_std_m, theory_optimum: float, measured_optimum: float,
                     xlabel: str, title: str, markers: dict[str, float] | None = None) -> Path:
    """Measured std per axis with error bars (table rows: gain, n, std (3,), theory (3,), SE), the theory curve, optima."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    ax.plot(np.asarray(fine_gain_n_per_m) * 1e6, np.asarray(theory_std_m) * 1e9, "k-", label="exact theory (exposure-averaged)")
    for axis, marker in zip(range(3), "o^s"):
        ax.errorbar([r[0] * 1e6 for r in table], [r[2][axis] * 1e9 for r in table], yerr=[r[4] * 1e9 for r in table],
                    fmt=marker, markersize=4, capsize=2, label=f"measured {'xyz'[axis]}")
    for label, gain in (markers or {}).items():
        ax.axvline(gain * 1e6, color="C2", linestyle=":", label=f"{label} {gain * 1e6:.2f}")
    ax.axvline(theory_optimum * 1e6, color="k", linestyle=":", label=f"exact optimum {theory_optimum * 1e6:.2f}")
    if np.isfinite(measured_optimum):
        ax.axvline(measured_optimum * 1e6, color="C3", linestyle="--", label=f"measured optimum {measured_optimum * 1e6:.2f}")
    ax.set(xlabel=xlabel, ylabel="std (nm)", title=title)
    return save(fig, path)
