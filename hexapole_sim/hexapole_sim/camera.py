"""The simulated scientific CMOS camera (paper Sec. III-D): expected photoelectron
images of the bead from the optics' radial profile, then shot noise, read noise,
full-well clipping and quantisation.

expected_image_e() gives mu, the mean photoelectrons per pixel: the radial
intensity I(r; z) (hexapole_sim.optics) times the background level, integrated
over each pixel's area by s x s supersampling (the intensity is band-limited to
2 NA / lambda = 2.3 cycles/um, far below the 10 per um of the 100 nm pixels, so
the midpoint rule is essentially exact) and averaged over the sub-step positions
of the exposure (motion blur). sample_frame() draws one frame from mu:
Poisson(mu) + N(0, read_noise^2), clipped at the full well, converted with the
gain and offset, rounded and clipped to the bit depth. The Cramer-Rao bound
(hexapole_tracker.cramer_rao) uses mu directly.

Image convention: array [row, col]; x along columns, y along rows, both zero at
the ROI centre ((n - 1) / 2 pixels), metres at the sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hexapole_tracker.image_format import mono_format

from .optics import BeadOptics


@dataclass(frozen=True)
class CameraConfig:
    """sCMOS camera and illumination, SI units (docs/tracking.md "Camera" justifies the defaults)."""

    roi_px: tuple = (128, 128)  # rows, columns: 12.8 um, holds the rings out to |z| = 9 um
    pixel_size_m: float = 100e-9  # at the sample (6.5 um sCMOS pixel behind 60x is 108 nm)
    supersampling: int = 3  # s x s point samples per pixel
    background_e: float = 7000.0  # photoelectrons per pixel per frame away from the bead
    full_well_e: float = 30000.0
    read_noise_e: float = 1.6  # rms
    gain_e_per_adu: float = 0.5
    offset_adu: float = 100.0
    bit_depth: int = 16  # 16: mono16; 8: mono8 (then choose gain ~ full_well / 255)
    frame_rate_hz: float = 200.0
    exposure_time_s: float = 0.005

    def __post_init__(self) -> None:
        rows, cols = self.roi_px
        if int(rows) != rows or int(cols) != cols or rows < 16 or cols < 16:
            raise ValueError(f"roi_px must be two integers >= 16, got {self.roi_px!r}")
        for name in ("pixel_size_m", "background_e", "full_well_e", "gain_e_per_adu", "frame_rate_hz"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"CameraConfig.{name} must be finite and positive, got {value!r}")
        if not (self.read_noise_e >= 0 and self.offset_adu >= 0):
            raise ValueError("read_noise_e and offset_adu must be non-negative")
        mono_format(self.bit_depth)  # ValueError unless 8 or 16
        if self.supersampling < 1:
            raise ValueError(f"supersampling must be >= 1, got {self.supersampling!r}")
        if not 0 < self.exposure_time_s <= 1.0 / self.frame_rate_hz:
            raise ValueError("exposure_time_s must be in (0, 1 / frame_rate_hz]")

    @property
    def max_adu(self) -> int:
        return 2**self.bit_depth - 1

    @property
    def dtype(self) -> type:
        return mono_format(self.bit_depth)[1]

    @property
    def encoding(self) -> str:
        """The sensor_msgs/Image encoding of the frames."""
        return mono_format(self.bit_depth)[0]


def defocus_position_m(bead_position_m, stage_offset_m=(0.0, 0.0, 0.0), focus_m=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Bead position relative to the ROI centre and focal plane: bead + piezo stage offset - focus, metres.

    The same sum as the plant's measurement (position + stage offset). A dry
    objective focusing into water would scale the stage's z by about n_water;
    that focal shift is not modelled (docs/tracking.md).
    """
    return np.asarray(bead_position_m, dtype=float) + np.asarray(stage_offset_m, dtype=float) - np.asarray(focus_m, dtype=float)


@dataclass(frozen=True)
class IlluminationDrift:
    """Slow lamp drift: illumination scale 1 + amplitude sin(2 pi t / period)."""

    relative_amplitude: float = 0.0
    period_s: float = 60.0

    def scale(self, time_s: float) -> float:
        return 1.0 + self.relative_amplitude * float(np.sin(2 * np.pi * time_s / self.period_s))


def interpolate_uniform(values: np.ndarray, index: np.ndarray) -> np.ndarray:
    """np.interp(index, np.arange(values.size), values): linear interpolation between
    samples at 0, 1, 2, ..., the end values beyond either end.

    The grid is uniform, so the interval is index's integer part: no binary search
    (1.6x faster than np.interp on the camera's 384 x 384 samples). index is
    overwritten.
    """
    padded = np.append(values, values[-1])  # so that the last sample has an upper neighbour
    np.clip(index, 0.0, values.size - 1, out=index)
    lower = np.floor(index)
    index -= lower  # now the fraction towards the next sample
    i = lower.astype(np.intp)
    result = padded.take(i)
    result += index * np.diff(padded).take(i)
    return result


class BeadCamera:
    """Expected images and noisy frames of one bead in the ROI."""

    def __init__(self, optics: BeadOptics | None = None, config: CameraConfig = CameraConfig()) -> None:
        self.optics = optics if optics is not None else BeadOptics()
        self.config = c = config
        rows, cols = int(c.roi_px[0]), int(c.roi_px[1])
        s = c.supersampling
        sub = ((np.arange(s) + 0.5) / s - 0.5) * c.pixel_size_m
        y = (np.arange(rows) - (rows - 1) / 2) * c.pixel_size_m
        x = (np.arange(cols) - (cols - 1) / 2) * c.pixel_size_m
        self._y = (y[:, None] + sub[None, :]).ravel()  # rows * s sample rows
        self._x = (x[:, None] + sub[None, :]).ravel()
        half_diagonal = np.hypot(rows, cols) / 2 * c.pixel_size_m + c.pixel_size_m
        if half_diagonal > self.optics.radii_m[-1]:
            raise ValueError("the ROI's half diagonal exceeds the optics' max_radius_m")
        radii = self.optics.radii_m
        self._radial_step_m = step = float(radii[1] - radii[0])
        if not np.allclose(np.diff(radii), step, rtol=1e-9, atol=0.0):
            raise ValueError("the optics' radial grid must be uniform")
        # Sample coordinates in radial steps, so that r / step - (radii[0] / step) is the profile index.
        self._y_steps, self._x_steps = self._y / step, self._x / step
        self._first_radius_steps = float(radii[0] / step)

    def expected_image_e(self, position_m, illumination_scale: float = 1.0) -> np.ndarray:
        """mu: mean photoelectrons per pixel, float (rows, cols).

        position_m: (3,) bead position relative to ROI centre and focus, or (S, 3)
        sub-step positions within the exposure (the image is their average).
        """
        positions = np.atleast_2d(np.asarray(position_m, dtype=float))
        if positions.ndim != 2 or positions.shape[1] != 3 or not np.all(np.isfinite(positions)):
            raise ValueError("position_m must be finite, shape (3,) or (S, 3)")
        if not (np.isfinite(illumination_scale) and illumination_scale >= 0):
            raise ValueError("illumination_scale must be finite and non-negative")
        c, s = self.config, self.config.supersampling
        rows, cols = int(c.roi_px[0]), int(c.roi_px[1])
        profiles = self.optics.intensity(positions[:, 2])
        step = self._radial_step_m
        total = np.zeros((rows * s, cols * s))
        for (x, y, _), profile in zip(positions, profiles):
            dy2, dx2 = (self._y_steps - y / step) ** 2, (self._x_steps - x / step) ** 2
            index = np.sqrt(dy2[:, None] + dx2[None, :])  # r in radial steps
            index -= self._first_radius_steps
            total += interpolate_uniform(profile, index)
        rows_summed = total.reshape(rows, s, cols * s).sum(axis=1)  # the s sample rows of each pixel row
        pixel_sum = sum(rows_summed[:, j::s] for j in range(s))  # then the s sample columns of each pixel
        return pixel_sum * (c.background_e * illumination_scale / (s * s * len(positions)))

    def sample_frame(self, mu_e: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """One camera frame (uint16 or uint8, ADU) drawn from the expected image mu_e."""
        c = self.config
        electrons = rng.poisson(np.maximum(mu_e, 0.0)) + rng.standard_normal(mu_e.shape) * c.read_noise_e
        electrons = np.minimum(electrons, c.full_well_e)
        adu = np.rint(electrons / c.gain_e_per_adu + c.offset_adu)
        return np.clip(adu, 0, c.max_adu).astype(c.dtype)

    def sample_frames(self, mu_e: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
        """count independent frames of a static expected image, shape (count, rows, cols)."""
        return self.sample_frame(np.broadcast_to(mu_e, (int(count),) + mu_e.shape), rng)

    def pixel_variance_e2(self, mu_e: np.ndarray) -> np.ndarray:
        """Variance of a pixel in e^2: shot noise + read noise + uniform quantisation (gain^2 / 12)."""
        c = self.config
        return mu_e + c.read_noise_e**2 + c.gain_e_per_adu**2 / 12.0
