"""The bead and its fluid (paper Sec. IV-B): drag, diffusion, buoyant weight.

Defaults: a 2.8 um superparamagnetic bead (radius 1.4 um) in water at 293 K,
viscosity 1.0 mPa s, so that Stokes drag gamma = 6 pi eta a = 2.64e-8 N s/m as
the paper implies. Bead density 1.4 g/cm^3 is our choice; it gives a buoyant
weight of 0.045 pN (a 26 nm offset under the minimum-variance gain).
"""

from __future__ import annotations

from dataclasses import dataclass
import math

BOLTZMANN_J_PER_K = 1.380649e-23
STANDARD_GRAVITY_M_S2 = 9.80665
WATER_DENSITY_KG_M3 = 998.2  # at 20 degC


@dataclass(frozen=True)
class BeadProperties:
    """Physical properties of the bead and its surroundings, all SI."""

    radius_m: float = 1.4e-6
    density_kg_m3: float = 1400.0
    viscosity_pa_s: float = 1.0e-3
    temperature_k: float = 293.0

    def __post_init__(self) -> None:
        for name in ("radius_m", "viscosity_pa_s", "temperature_k", "density_kg_m3"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"BeadProperties.{name} must be finite and positive, got {value!r}")

    @property
    def drag_n_s_per_m(self) -> float:
        """Stokes drag coefficient gamma = 6 pi eta a, N s/m."""
        return 6.0 * math.pi * self.viscosity_pa_s * self.radius_m

    @property
    def thermal_energy_j(self) -> float:
        """k_B T, joules."""
        return BOLTZMANN_J_PER_K * self.temperature_k

    @property
    def diffusion_m2_per_s(self) -> float:
        """Diffusion coefficient D = k_B T / gamma, m^2/s."""
        return self.thermal_energy_j / self.drag_n_s_per_m

    @property
    def buoyant_weight_n(self) -> float:
        """Weight minus buoyancy (positive means it sinks along -z_m), newtons."""
        volume = 4.0 / 3.0 * math.pi * self.radius_m**3
        return volume * (self.density_kg_m3 - WATER_DENSITY_KG_M3) * STANDARD_GRAVITY_M_S2

    def brownian_step_std_m(self, sample_time_s: float) -> float:
        """Std of the free Brownian displacement per axis over one sample, sqrt(2 D t_s)."""
        return math.sqrt(2.0 * self.diffusion_m2_per_s * sample_time_s)
