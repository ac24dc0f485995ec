"""Bright-field optics of the bead (paper Sec. III-A, Fig. 3): the radial image
intensity I(r; z) of a 2.8 um bead at defocus z, with concentric rings that
grow with |z| and differ above and below focus.

Model (scalar, coherent, docs/tracking.md "Optics"):
  - Illumination: a plane wave along the optical axis (condenser aperture
    stopped down, as the paper does to extend the depth of field).
  - Bead: a thin object in the projection approximation, transmission
    t(r) = exp(i k0 (n_bead - n_medium) L(r)) with L(r) = 2 sqrt(a^2 - r^2) and
    complex n_bead (the imaginary part is the iron-oxide absorption).
  - Imaging: the scattered field s = t - 1 is Hankel-transformed, propagated by
    the angular spectrum over the defocus z, cut by the pupil |k| <= NA / lambda,
    given a spherical-aberration phase chi = 2 pi W40 rho^4 (rho = k / k_pupil),
    damped by the partial-coherence envelope exp(-s^2 (d chi_total / dk)^2 / 2)
    of an illumination disc of NA_c (s = NA_c / (2 lambda), the quasi-coherent
    approximation of Frank 1973), and transformed back; the unscattered wave
    passes unchanged, so far from the bead I = 1 (relative to the background).
  - z > 0: the bead is above the focal plane (further from the inverted
    microscope's objective); light travels down, so the focal plane sees the
    field propagated forward by z. W40 != 0 and the absorption make
    I(r; z) != I(r; -z), which is what makes the sign of z observable.

All lengths are SI (metres) in the API; the Hankel grids are built in metres too.
"""

from __future__ import annotations

from dataclasses import dataclass
import numpy as np
from scipy.special import j0


@dataclass(frozen=True)
class OpticsConfig:
    """Microscope and bead optics, SI units (defaults: the paper's 60x NA 0.70, Sec. IV-A)."""

    wavelength_m: float = 0.60e-6  # vacuum wavelength of the (filtered) illumination
    numerical_aperture: float = 0.70
    medium_index: float = 1.33  # water
    bead_radius_m: float = 1.4e-6
    bead_index_real: float = 1.58  # polystyrene matrix with iron oxide
    bead_index_imag: float = 0.030  # iron-oxide absorption: amplitude exp(-k0 * 0.03 * 2.8 um) = 0.41 through the centre
    spherical_aberration_waves: float = 0.30  # W40, pupil phase W40 rho^4 in waves
    condenser_aperture: float = 0.15  # effective illumination NA (partial coherence envelope); 0 = coherent
    radial_step_m: float = 5e-9  # fine radial grid for I(r; z)
    max_radius_m: float = 12e-6  # I(r; z) is computed on [0, max_radius_m)
    pupil_samples: int = 700  # midpoint samples of the pupil radius 0 .. NA / lambda

    def __post_init__(self) -> None:
        positive = ("wavelength_m", "numerical_aperture", "medium_index", "bead_radius_m", "radial_step_m", "max_radius_m")
        for name in positive:
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"OpticsConfig.{name} must be finite and positive, got {value!r}")
        if self.numerical_aperture >= self.medium_index:
            raise ValueError("numerical_aperture must be below medium_index (no evanescent pupil)")
        if not (np.isfinite(self.condenser_aperture) and 0 <= self.condenser_aperture < self.numerical_aperture):
            raise ValueError(f"condenser_aperture must be in [0, numerical_aperture), got {self.condenser_aperture!r}")
        if self.pupil_samples < 16:
            raise ValueError(f"pupil_samples must be >= 16, got {self.pupil_samples!r}")
        if self.max_radius_m <= 2 * self.bead_radius_m:
            raise ValueError("max_radius_m must exceed the bead diameter")

    @property
    def pupil_cutoff_per_m(self) -> float:
        """Spatial-frequency radius of the coherent pupil, NA / lambda (cycles per metre)."""
        return self.numerical_aperture / self.wavelength_m


class BeadOptics:
    """Radial intensity profiles I(r; z) of the bead image, relative to the background."""

    def __init__(self, config: OpticsConfig = OpticsConfig()) -> None:
        self.config = c = config
        n_r = int(np.ceil(c.max_radius_m / c.radial_step_m))
        self.radii_m = (np.arange(n_r) + 0.5) * c.radial_step_m
        dk = c.pupil_cutoff_per_m / c.pupil_samples
        self.frequencies_per_m = (np.arange(c.pupil_samples) + 0.5) * dk
        k, a = self.frequencies_per_m, c.bead_radius_m
        # Forward Hankel transform (order 0) of the scattered field, support r < a.
        inside = self.radii_m < a
        r_in = self.radii_m[inside]
        k0 = 2 * np.pi / c.wavelength_m
        delta_n = complex(c.bead_index_real - c.medium_index, c.bead_index_imag)
        thickness = 2.0 * np.sqrt(a**2 - r_in**2)
        scattered = np.exp(1j * k0 * delta_n * thickness) - 1.0
        forward = 2 * np.pi * j0(2 * np.pi * np.outer(k, r_in)) * (r_in * c.radial_step_m)
        self._spectrum = forward @ scattered  # S(k) inside the pupil
        rho = k / c.pupil_cutoff_per_m
        self._aberration = np.exp(2j * np.pi * c.spherical_aberration_waves * rho**4)
        n_over_lambda = c.medium_index / c.wavelength_m
        self._axial_frequency = np.sqrt(n_over_lambda**2 - k**2) - n_over_lambda  # cycles per metre of z
        self._axial_slope = -k / np.sqrt(n_over_lambda**2 - k**2)  # d(axial_frequency)/dk
        self._aberration_slope = 2 * np.pi * c.spherical_aberration_waves * 4 * rho**3 / c.pupil_cutoff_per_m
        # Illumination tilts q uniform in the disc |q| <= NA_c / lambda: per-component std NA_c / (2 lambda).
        self._tilt_std_per_m = c.condenser_aperture / (2 * c.wavelength_m)
        # Inverse transform (K, n_r), real: applied to the real and imaginary parts of the spectrum
        # separately (a complex @ real product would first copy the 13 MB matrix to complex).
        self._inverse_t = np.ascontiguousarray((2 * np.pi * j0(2 * np.pi * np.outer(self.radii_m, k)) * (k * dk)).T)

    def scattered_field(self, z_m) -> tuple[np.ndarray, np.ndarray]:
        """Real and imaginary parts of the scattered image field U - 1 on radii_m, each (len(z), n_r)."""
        z = np.atleast_1d(np.asarray(z_m, dtype=float))
        if not np.all(np.isfinite(z)):
            raise ValueError("defocus must be finite")
        phase_slope = 2 * np.pi * np.outer(z, self._axial_slope) + self._aberration_slope  # d chi / dk, rad m
        envelope = np.exp(-0.5 * (self._tilt_std_per_m * phase_slope) ** 2)
        propagated = self._spectrum * self._aberration * envelope * np.exp(2j * np.pi * np.outer(z, self._axial_frequency))
        back = np.concatenate((propagated.real, propagated.imag)) @ self._inverse_t
        return back[: z.size], back[z.size :]

    def field(self, z_m) -> np.ndarray:
        """Complex image field U(r; z) on radii_m for each defocus z (shape (len(z), n_r)), background 1."""
        real, imag = self.scattered_field(z_m)
        return (1.0 + real) + 1j * imag

    def intensity(self, z_m) -> np.ndarray:
        """I(r; z) = |U|^2 on radii_m, shape (len(z), n_r); 1 far from the bead."""
        real, imag = self.scattered_field(z_m)
        real += 1.0
        return real * real + imag * imag
