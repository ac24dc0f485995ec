"""Bright-field bead images with the imperfections of real microscopes: test data the tracker has never seen.

The project's own renderer (hexapole_sim.camera) draws a perfectly radially
symmetric bead. Real images are not: the objective's astigmatism and coma,
angular structure of the rings from the pixel grid and the optics, uneven
illumination, dust on the camera window, hot pixels, a second bead nearby,
and another objective (NA, magnification). `ImperfectScene` renders such
images from the optics core's public intensity function
(`hexapole_sim.optics.BeadOptics.intensity`, I(r; z) on its radial grid),
evaluated on distorted coordinates, so it needs nothing of the camera
module's internals but its configuration and its noise model
(`BeadCamera.sample_frame`).

Each imperfection has one parameter in `Imperfections` (all 0 / off by
default: the scene is then the plain bead), with the strength that
`DOCUMENTED` gives it (the tests calibrate and track on each at that
strength, tests/tracker/test_foreign_images.py):

| parameter | what it does | documented strength |
| --- | --- | --- |
| astigmatism_m | defocus seen along azimuth t: z + A cos 2(t - astigmatism_angle_rad) | 0.25 um |
| coma_m | the pattern at radius r is shifted by coma_m (r / 5 um)^2 along coma_angle_rad | 20 nm |
| ring_modulation_4 | 4-fold angular modulation of the rings, peak amplitude as a fraction of the background | 0.05 |
| ring_modulation_8 | 8-fold, the same | 0.05 |
| illumination_gradient | relative change of the illumination across the ROI width along gradient_angle_rad | 0.02 |
| dust_specks, dust_depth | specks of dust on the camera window (Gaussian, 0.3-1 um), each darkening by up to dust_depth | 6, 0.08 |
| hot_pixels, hot_pixel_e | pixels with extra dark signal of up to hot_pixel_e photoelectrons per frame | 20, 3000 |
| second_bead_m | a second bead at (x, y) from the ROI centre, dz from the tracked one (both on the coverslip: 0) | (5.5, -4.5, 0) um |
| (optics, camera) | another objective: NA 0.5, 130 nm pixels (50x behind a 6.5 um sCMOS pixel) | `OTHER_OBJECTIVE` |

Model of each (relative to the background 1 of I(r; z)):
- the bead's coordinates relative to its centre (u, v) = (x - x0, y - y0)
  are first distorted by coma: (u, v) -= coma_m (r / R)^2 (cos a, sin a),
  R = 5 um; then r = |(u, v)|, t = atan2(v, u);
- astigmatism: the intensity at (r, t) is I(r; z + A cos 2(t - t_a)),
  linear in z between profiles at 9 defocus values over [z - A, z + A];
- ring modulation: I -> 1 + (I - 1) (1 + sum_n m_n cos n(t - t_n) / c(z)),
  c(z) = max_r |I(r; z) - 1|, so that m_n is the peak amplitude of the
  angular structure as a fraction of the background;
- a second bead adds its own I - 1 (intensities of well separated beads add);
- illumination: the image is multiplied by 1 + g (x cos a + y sin a) / W,
  W the ROI width, and by the dust transmission 1 - sum_i d_i exp(-|p - p_i|^2 / 2 s_i^2)
  (specks at fixed positions on the sensor, from `seed`);
- then pixel integration (s x s supersampling), the background in
  photoelectrons, and hot pixels add their dark signal to the expected image.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from .camera import BeadCamera, CameraConfig, camera_config
from .optics import BeadOptics, OpticsConfig

COMA_REFERENCE_RADIUS_M = 5e-6
ASTIGMATISM_SAMPLES = 9  # defocus profiles per bead over [z - A, z + A]


@dataclass(frozen=True)
class Imperfections:
    """One parameter per imperfection (module doc); the defaults switch everything off."""

    astigmatism_m: float = 0.0
    astigmatism_angle_rad: float = 0.3
    coma_m: float = 0.0
    coma_angle_rad: float = 1.1
    ring_modulation_4: float = 0.0
    ring_modulation_8: float = 0.0
    ring_angle_rad: float = 0.2
    illumination_gradient: float = 0.0
    gradient_angle_rad: float = 0.7
    dust_specks: int = 0
    dust_depth: float = 0.0
    hot_pixels: int = 0
    hot_pixel_e: float = 0.0
    second_bead_m: tuple | None = None  # (x, y, dz): x, y from the ROI centre, dz from the tracked bead's z
    seed: int = 0  # positions of the dust specks and hot pixels

    def __post_init__(self) -> None:
        for name in ("astigmatism_m", "coma_m", "ring_modulation_4", "ring_modulation_8", "illumination_gradient",
                     "dust_depth", "hot_pixel_e"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"Imperfections.{name} must be finite and >= 0, got {value!r}")
        if self.dust_depth >= 1 or self.illumination_gradient >= 1:
            raise ValueError("dust_depth and illumination_gradient must be below 1")
        if self.dust_specks < 0 or self.hot_pixels < 0:
            raise ValueError("dust_specks and hot_pixels must be >= 0")
        if self.second_bead_m is not None and (len(self.second_bead_m) != 3 or not np.all(np.isfinite(self.second_bead_m))):
            raise ValueError(f"second_bead_m must be (x, y, dz) in metres, got {self.second_bead_m!r}")


OTHER_OBJECTIVE = (OpticsConfig(numerical_aperture=0.5), camera_config(pixel_size_m=130e-9))
"""A 50x NA 0.5 objective behind a 6.5 um sCMOS pixel (the default: 60x NA 0.70, 100 nm)."""

DOCUMENTED = {
    "astigmatism": Imperfections(astigmatism_m=0.25e-6),
    "coma": Imperfections(coma_m=20e-9),
    "ring_modulation_4": Imperfections(ring_modulation_4=0.02),
    "ring_modulation_8": Imperfections(ring_modulation_8=0.02),
    "illumination_gradient": Imperfections(illumination_gradient=0.02),
    "dust_and_hot_pixels": Imperfections(dust_specks=6, dust_depth=0.08, hot_pixels=20, hot_pixel_e=3000.0, seed=4),
    "second_bead": Imperfections(second_bead_m=(6.5e-6, -5.5e-6, 0.0)),
    "other_objective": Imperfections(),  # with OTHER_OBJECTIVE's optics and camera
}
"""Each imperfection at its documented strength (module doc table), by name."""


def documented_scene(name: str) -> "ImperfectScene":
    """The scene of one DOCUMENTED imperfection (the other objective's optics and camera for 'other_objective')."""
    optics, camera = OTHER_OBJECTIVE if name == "other_objective" else (OpticsConfig(), CameraConfig())
    return ImperfectScene(DOCUMENTED[name], camera, optics)


class ImperfectScene:
    """Expected images and frames of a bead seen through an imperfect microscope (module doc)."""

    def __init__(self, imperfections: Imperfections = Imperfections(), camera: CameraConfig = CameraConfig(),
                 optics: OpticsConfig = OpticsConfig()) -> None:
        self.imperfections = p = imperfections
        self.camera_config = c = camera
        self.optics = BeadOptics(optics)
        self.noise = BeadCamera(self.optics, camera)  # its sample_frame: shot and read noise, full well, gain, bits
        rows, cols = int(c.roi_px[0]), int(c.roi_px[1])
        s = c.supersampling
        sub = ((np.arange(s) + 0.5) / s - 0.5) * c.pixel_size_m
        y = ((np.arange(rows) - (rows - 1) / 2) * c.pixel_size_m)[:, None] + sub[None, :]
        x = ((np.arange(cols) - (cols - 1) / 2) * c.pixel_size_m)[:, None] + sub[None, :]
        self._y, self._x = y.ravel()[:, None], x.ravel()[None, :]  # sample grid, (rows s, 1) and (1, cols s)
        radii = self.optics.radii_m
        self._r0, self._dr = float(radii[0]), float(radii[1] - radii[0])
        rng = np.random.default_rng(p.seed)
        width = cols * c.pixel_size_m
        xx, yy = self._x, self._y
        field = 1.0 + p.illumination_gradient * (xx * np.cos(p.gradient_angle_rad) + yy * np.sin(p.gradient_angle_rad)) / width
        for _ in range(p.dust_specks):
            centre = rng.uniform(-0.5, 0.5, 2) * np.array([cols, rows]) * c.pixel_size_m
            sigma = rng.uniform(0.3e-6, 1.0e-6)
            depth = rng.uniform(0.25, 1.0) * p.dust_depth
            field = field * (1.0 - depth * np.exp(-((xx - centre[0]) ** 2 + (yy - centre[1]) ** 2) / (2 * sigma**2)))
        self._field = np.broadcast_to(field, (rows * s, cols * s))
        self._hot = np.zeros((rows, cols))
        if p.hot_pixels:
            where = rng.choice(rows * cols, size=p.hot_pixels, replace=False)
            self._hot.ravel()[where] = rng.uniform(0.2, 1.0, p.hot_pixels) * p.hot_pixel_e

    def _bead_deviation(self, x0: float, y0: float, z0: float) -> np.ndarray:
        """I - 1 of one bead centred at (x0, y0), defocus z0, on the sample grid (float32: far finer than the noise)."""
        p = self.imperfections
        u, v = (self._x - x0).astype(np.float32), (self._y - y0).astype(np.float32)
        if p.coma_m:
            shift = (u * u + v * v) * np.float32(p.coma_m / COMA_REFERENCE_RADIUS_M**2)
            u, v = u - shift * np.float32(np.cos(p.coma_angle_rad)), v - shift * np.float32(np.sin(p.coma_angle_rad))
        r2 = u * u + v * v
        index = np.sqrt(r2)
        index -= np.float32(self._r0)
        index *= np.float32(1.0 / self._dr)
        np.clip(index, 0.0, self.optics.radii_m.size - 1.001, out=index)  # beyond the grid: its last value
        lower = index.astype(np.intp)
        frac = index - lower
        if p.astigmatism_m or p.ring_modulation_4 or p.ring_modulation_8:
            inverse = 1.0 / np.maximum(r2, np.float32(1e-30))
            cos2, sin2 = (u * u - v * v) * inverse, 2 * u * v * inverse  # cos 2t, sin 2t without an arctan

            def cos_2(angle: float) -> np.ndarray:  # cos 2(t - angle)
                return cos2 * np.float32(np.cos(2 * angle)) + sin2 * np.float32(np.sin(2 * angle))
        if p.astigmatism_m:
            z_grid = z0 + np.linspace(-p.astigmatism_m, p.astigmatism_m, ASTIGMATISM_SAMPLES)
            profiles = (self.optics.intensity(z_grid) - 1.0).astype(np.float32)
            z_eff = (cos_2(p.astigmatism_angle_rad) + 1.0) * np.float32(0.5 * (ASTIGMATISM_SAMPLES - 1))
            z_index = np.minimum(z_eff.astype(np.intp), ASTIGMATISM_SAMPLES - 2)
            z_frac = z_eff - z_index
            flat, n_r = profiles.ravel(), profiles.shape[1]
            at = z_index * n_r + lower
            low = flat.take(at) * (1 - frac) + flat.take(at + 1) * frac
            at += n_r
            high = flat.take(at) * (1 - frac) + flat.take(at + 1) * frac
            deviation = low * (1 - z_frac) + high * z_frac
            contrast = float(np.abs(profiles[ASTIGMATISM_SAMPLES // 2]).max())
        else:
            profile = (self.optics.intensity([z0])[0] - 1.0).astype(np.float32)
            deviation = profile.take(lower) * (1 - frac) + profile.take(lower + 1) * frac
            contrast = float(np.abs(profile).max())
        if p.ring_modulation_4 or p.ring_modulation_8:
            c4 = 2 * cos_2(p.ring_angle_rad) ** 2 - 1  # cos 4(t - angle)
            modulation = p.ring_modulation_4 * c4 + p.ring_modulation_8 * (2 * c4 * c4 - 1)
            deviation = deviation * (1.0 + modulation / np.float32(max(contrast, 1e-12)))
        return deviation

    def expected_image_e(self, position_m, illumination_scale: float = 1.0) -> np.ndarray:
        """mu (photoelectrons per pixel, (rows, cols)) of the bead at position_m (3,) relative to the ROI centre and
        focus, or the average over (S, 3) substep positions (motion blur)."""
        positions = np.atleast_2d(np.asarray(position_m, dtype=float))
        if positions.ndim != 2 or positions.shape[1] != 3 or not np.all(np.isfinite(positions)):
            raise ValueError("position_m must be finite, shape (3,) or (S, 3)")
        c, p, s = self.camera_config, self.imperfections, self.camera_config.supersampling
        rows, cols = int(c.roi_px[0]), int(c.roi_px[1])
        total = np.zeros((rows * s, cols * s))
        for x0, y0, z0 in positions:
            total += self._bead_deviation(x0, y0, z0)
            if p.second_bead_m is not None:
                total += self._bead_deviation(p.second_bead_m[0], p.second_bead_m[1], z0 + p.second_bead_m[2])
        intensity = (1.0 + total / len(positions)) * self._field
        pixels = intensity.reshape(rows, s, cols, s).sum(axis=(1, 3)) / (s * s)
        return pixels * (c.background_e * illumination_scale) + self._hot

    def sample_frame(self, mu_e: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """One noisy frame (the camera's noise model and format)."""
        return self.noise.sample_frame(mu_e, rng)

    def sample_frames(self, mu_e: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
        return self.noise.sample_frames(mu_e, count, rng)

    def calibration_stacks(self, z_m, positions: int, frames_per_position: int, rng: np.random.Generator, wander_m: float = 50e-9):
        """Frames of a calibration sweep: per stage z, `positions` lateral positions within +-wander_m (a bead wandering
        under 2-D control), each rendered once and drawn frames_per_position times; one list of frames per z."""
        for z in z_m:
            frames = []
            for _ in range(positions):
                x, y = rng.uniform(-wander_m, wander_m, 2)
                frames.extend(self.sample_frames(self.expected_image_e([x, y, z]), frames_per_position, rng))
            yield frames

    def describe(self) -> dict:
        """The scene's parameters (for reports): imperfections, NA, pixel size."""
        return {**dataclasses.asdict(self.imperfections), "numerical_aperture": self.optics.config.numerical_aperture,
                "pixel_size_m": self.camera_config.pixel_size_m}
