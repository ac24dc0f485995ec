"""Cramer-Rao bound of the bead position for a pixelated camera image (issue 3).

For independent pixels with mean mu_p(theta) and variance mu_p + sigma^2
(shot noise, read noise, quantisation), in the Gaussian approximation used
throughout the tracking literature the Fisher information is
    F_ij = sum_p (d mu_p / d theta_i)(d mu_p / d theta_j) / (mu_p + sigma^2),
and the bound on the std of any unbiased estimator of theta_i is sqrt((F^-1)_ii).
The derivatives come from the renderer by central finite differences, so the
bound is for exactly the image model that the simulator draws frames from.
Optional nuisance parameters (the illumination scale) enlarge the bound.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

ImageModel = Callable[[np.ndarray], np.ndarray]
"""theta -> mu: expected photoelectrons per pixel for the parameter vector theta."""


def fisher_information(
    model: ImageModel,
    theta: Sequence[float],
    steps: Sequence[float],
    extra_variance_e2: float,
) -> np.ndarray:
    """F (n, n) for parameters theta with finite-difference steps; extra_variance = read^2 + gain^2 / 12."""
    theta = np.asarray(theta, dtype=float)
    steps = np.asarray(steps, dtype=float)
    if theta.shape != steps.shape or theta.ndim != 1 or np.any(steps <= 0):
        raise ValueError("theta and steps must be 1-D of equal length, steps positive")
    mu = np.asarray(model(theta), dtype=float)
    variance = mu + extra_variance_e2
    if np.any(variance <= 0):
        raise ValueError("pixel variance must be positive")
    derivatives = []
    for i, h in enumerate(steps):
        e = np.zeros_like(theta)
        e[i] = h
        derivatives.append(((model(theta + e) - model(theta - e)) / (2 * h)).ravel())
    d = np.array(derivatives)
    return (d / variance.ravel()) @ d.T


def cramer_rao_std(fisher: np.ndarray) -> np.ndarray:
    """Lower bound on the std of each parameter, sqrt(diag(F^-1))."""
    return np.sqrt(np.diag(np.linalg.inv(fisher)))
