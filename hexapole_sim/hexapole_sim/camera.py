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

import dataclasses
from dataclasses import dataclass

import math

import numpy as np
from numba import njit

from hexapole_common.sensor_geometry import SensorGeometry

from .optics import BeadOptics
from .pixel_profile_table import PixelProfileTable, pixel_profile_table


RENDERERS = ("table", "reference")


@dataclass(frozen=True)
class CameraConfig:
    """sCMOS camera and illumination, SI units (docs/tracking.md "Camera" justifies the defaults).

    The sensor (size, pixel size, tracking ROI, bit depth, gain, offset, read noise, full well) is the
    SensorGeometry shared with the camera node and the tracker; its fields read through here too
    (config.roi_px, config.pixel_size_m, ...).
    """

    sensor: SensorGeometry = SensorGeometry()
    supersampling: int = 3  # s x s point samples per pixel
    background_e: float = 7000.0  # photoelectrons per pixel per frame away from the bead
    frame_rate_hz: float = 200.0
    exposure_time_s: float = 0.005
    poisson_below_e: float = 1000.0  # shot noise: Poisson draws below this mean, Gaussian N(mu, mu) at and above (inf: always Poisson)
    table_half_range_m: float = 16e-6  # the fast renderer's precomputed |z| range; beyond it the reference renderer
    renderer: str = "table"  # "table" (precomputed pixel profiles) or "reference" (the optics at every frame: issue 3's renderer, for comparisons)

    def __post_init__(self) -> None:
        if not isinstance(self.sensor, SensorGeometry):
            raise ValueError(f"CameraConfig.sensor must be a SensorGeometry, got {self.sensor!r}")
        for name in ("background_e", "frame_rate_hz", "table_half_range_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"CameraConfig.{name} must be finite and positive, got {value!r}")
        if not self.poisson_below_e >= 0:
            raise ValueError("poisson_below_e must be >= 0")
        if self.renderer not in RENDERERS:
            raise ValueError(f"renderer must be one of {RENDERERS}, got {self.renderer!r}")
        if self.supersampling < 1:
            raise ValueError(f"supersampling must be >= 1, got {self.supersampling!r}")
        if not 0 < self.exposure_time_s <= 1.0 / self.frame_rate_hz:
            raise ValueError("exposure_time_s must be in (0, 1 / frame_rate_hz]")

    def as_dict(self) -> dict:
        """The sensor's fields and the camera's, one flat dict (for metadata)."""
        fields = dataclasses.asdict(self)
        return {**fields.pop("sensor"), **fields}

    roi_px = property(lambda self: self.sensor.roi_px, doc="rows, columns of the tracking ROI (12.8 um: the rings out to |z| = 9 um)")
    pixel_size_m = property(lambda self: self.sensor.pixel_size_m, doc="pixel size at the sample, m")
    full_well_e = property(lambda self: self.sensor.full_well_e)
    read_noise_e = property(lambda self: self.sensor.read_noise_e, doc="rms, e-")
    gain_e_per_adu = property(lambda self: self.sensor.gain_e_per_adu)
    offset_adu = property(lambda self: self.sensor.offset_adu)
    bit_depth = property(lambda self: self.sensor.bit_depth, doc="16: mono16; 8: mono8 (then choose gain ~ full_well / 255)")
    max_adu = property(lambda self: self.sensor.max_adu)
    dtype = property(lambda self: self.sensor.dtype)
    encoding = property(lambda self: self.sensor.encoding, doc="the sensor_msgs/Image encoding of the frames")


def camera_config(supersampling: int = 3, background_e: float = 7000.0, **sensor) -> CameraConfig:
    """CameraConfig(SensorGeometry(**sensor), ...): e.g. camera_config(roi_px=(96, 112)) or camera_config(bit_depth=8, gain_e_per_adu=118.0)."""
    return CameraConfig(SensorGeometry(**sensor), supersampling=supersampling, background_e=background_e)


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


@njit(cache=True, nogil=True)
def _add_profile_image(total, dy, dx, offset, padded, slope, first) -> None:
    """total[i, j] (+)= the profile at radius sqrt(dy[i]^2 + dx[j]^2) + offset (radial steps, offset >= 0 keeps the
    index >= 0), linear between padded's samples (slope = their differences); first: assign instead of add.

    One loop over the pixels doing, in the same order and in float64, the arithmetic of the numpy passes it
    replaced (outer sum, sqrt, offset, integer part, fraction times slope, plus the sample), so the image is the
    same to the last bit (tests/sim/test_fast_renderer.py) at a quarter of the time."""
    rows, cols = total.shape
    for i in range(rows):
        dy2 = dy[i] * dy[i]
        for j in range(cols):
            r = math.sqrt(dy2 + dx[j] * dx[j])
            r += offset
            k = int(r)
            value = padded[k] + (r - k) * slope[k]
            if first:
                total[i, j] = value
            else:
                total[i, j] += value


@njit(cache=True, nogil=True)
def _electrons_to_adu(mu, noise, low, poisson, read_noise_e, full_well_e, inverse_gain, offset_adu, max_adu, out) -> None:
    """out (flat, the frame's dtype) = ADU of each pixel (sample_frame's formula): mu + noise sqrt(mu + read^2) where
    not low, poisson[m] + noise read at the m-th low pixel; then the full well, gain, offset, rounding half to even and
    the bit depth's range. The arithmetic of the numpy passes it replaced, in their order: the same frame to the bit."""
    read2 = read_noise_e**2
    m = 0
    for i in range(mu.size):
        if low[i]:
            e = poisson[m] + noise[i] * read_noise_e
            m += 1
        else:
            e = mu[i] + noise[i] * math.sqrt(mu[i] + read2)
        e = min(e, full_well_e) * inverse_gain + offset_adu
        e = np.rint(e)
        out[i] = min(max(e, 0.0), max_adu)


class BeadCamera:
    """Expected images and noisy frames of one bead in a ROI.

    expected_image_e renders from the precomputed pixel-averaged profile table
    (hexapole_sim.pixel_profile_table: about 0.1 ms per sub-step of a 128 px ROI),
    and with the reference renderer expected_image_supersampled_e (the optics'
    I(r; z) at every call, s x s samples per pixel: about 1.7 ms per sub-step) when
    a z lies outside the table or config.renderer is "reference" (then the table
    only for images beyond the optics' reach, such as a search ROI); the two agree
    to 2e-4 of the background (tests/sim/test_fast_renderer.py).
    """

    def __init__(self, optics: BeadOptics | None = None, config: CameraConfig = CameraConfig()) -> None:
        self.optics = optics if optics is not None else BeadOptics()
        self.config = config
        radii = self.optics.radii_m
        self._radial_step_m = step = float(radii[1] - radii[0])
        if not np.allclose(np.diff(radii), step, rtol=1e-9, atol=0.0):
            raise ValueError("the optics' radial grid must be uniform")
        self._first_radius_steps = float(radii[0] / step)
        self._sample_grids: dict = {}
        self._table: PixelProfileTable | None = None

    @property
    def table(self) -> PixelProfileTable:
        """The pixel-averaged profile table of these optics and pixels (built on first use, shared per process)."""
        if self._table is None:
            c = self.config
            self._table = pixel_profile_table(self.optics, c.pixel_size_m, c.supersampling, c.table_half_range_m)
        return self._table

    def _checked_positions(self, position_m, illumination_scale: float) -> np.ndarray:
        positions = np.atleast_2d(np.asarray(position_m, dtype=float))
        if positions.ndim != 2 or positions.shape[1] != 3 or not np.all(np.isfinite(positions)):
            raise ValueError("position_m must be finite, shape (3,) or (S, 3)")
        if not (np.isfinite(illumination_scale) and illumination_scale >= 0):
            raise ValueError("illumination_scale must be finite and non-negative")
        return positions

    def _shape(self, shape_px) -> tuple[int, int]:
        rows, cols = self.config.roi_px if shape_px is None else shape_px
        if int(rows) != rows or int(cols) != cols or rows < 1 or cols < 1:
            raise ValueError(f"shape_px must be two positive integers, got {shape_px!r}")
        return int(rows), int(cols)

    def expected_image_e(self, position_m, illumination_scale: float = 1.0, shape_px=None) -> np.ndarray:
        """mu: mean photoelectrons per pixel, float (rows, cols).

        position_m: (3,) bead position relative to the image centre ((n - 1) / 2 pixels) and focus, or
        (S, 3) sub-step positions within the exposure (the image is their average). shape_px: (rows,
        cols) of the image, default the config's roi_px. Pixels farther from the bead than the optics'
        max_radius_m get the profile's last value (the background to 2 %).
        """
        positions = self._checked_positions(position_m, illumination_scale)
        rows, cols = self._shape(shape_px)
        covered = self.table.covers(positions[:, 2])
        if not covered or (self.config.renderer == "reference" and self._within_reach((rows, cols))):
            return self.expected_image_supersampled_e(positions, illumination_scale, (rows, cols))
        table = self.table
        step = self._radial_step_m
        pixel_steps = self.config.pixel_size_m / step
        y_steps = (np.arange(rows) - (rows - 1) / 2) * pixel_steps
        x_steps = (np.arange(cols) - (cols - 1) / 2) * pixel_steps
        total = np.empty((rows, cols))
        offset = 1.0 - self._first_radius_steps
        for s, (x, y, z) in enumerate(positions):
            dy, dx = y_steps - y / step, x_steps - x / step
            reach = np.sqrt(max(dy[0] ** 2, dy[-1] ** 2) + max(dx[0] ** 2, dx[-1] ** 2))  # the farthest corner, radial steps
            n = int(reach - self._first_radius_steps) + 3
            profile = table.profile(float(z), n)
            if profile.size < n:  # beyond the optics' reach: the last value
                profile = np.concatenate((profile, np.full(n - profile.size, profile[-1])))
            # One sample before the first radius so that index = r - first + 1 >= 0 needs no clipping.
            padded = np.concatenate((profile[:1], profile, profile[-1:]))
            _add_profile_image(total, dy, dx, offset, padded, np.diff(padded), s == 0)
        total *= self.config.background_e * illumination_scale / len(positions)
        return total

    def _within_reach(self, shape_px: tuple[int, int]) -> bool:
        """True when an image of this shape fits the optics' radial reach (the reference renderer's condition)."""
        return np.hypot(*shape_px) / 2 * self.config.pixel_size_m + self.config.pixel_size_m <= self.optics.radii_m[-1]

    def _supersampled_grid(self, shape_px: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
        """Sample coordinates (rows * s, cols * s) of the reference renderer, in radial steps."""
        if shape_px not in self._sample_grids:
            c, (rows, cols) = self.config, shape_px
            s = c.supersampling
            sub = ((np.arange(s) + 0.5) / s - 0.5) * c.pixel_size_m
            y = (np.arange(rows) - (rows - 1) / 2) * c.pixel_size_m
            x = (np.arange(cols) - (cols - 1) / 2) * c.pixel_size_m
            if not self._within_reach(shape_px):
                raise ValueError("the ROI's half diagonal exceeds the optics' max_radius_m")
            step = self._radial_step_m
            self._sample_grids[shape_px] = ((y[:, None] + sub[None, :]).ravel() / step, (x[:, None] + sub[None, :]).ravel() / step)
        return self._sample_grids[shape_px]

    def expected_image_supersampled_e(self, position_m, illumination_scale: float = 1.0, shape_px=None) -> np.ndarray:
        """mu by the reference renderer: the optics' I(r; z) for every sub-step, averaged over s x s samples per pixel.

        The same model as expected_image_e without its precomputation (the midpoint rule over each
        pixel: the intensity is band-limited to 2 NA / lambda = 2.3 cycles/um, far below the 10 per um
        of the 100 nm pixels); ValueError for an image whose half diagonal exceeds the optics' reach.
        """
        positions = self._checked_positions(position_m, illumination_scale)
        rows, cols = self._shape(shape_px)
        y_steps, x_steps = self._supersampled_grid((rows, cols))
        c, s = self.config, self.config.supersampling
        profiles = self.optics.intensity(positions[:, 2])
        step = self._radial_step_m
        total = np.zeros((rows * s, cols * s))
        for (x, y, _), profile in zip(positions, profiles):
            dy2, dx2 = (y_steps - y / step) ** 2, (x_steps - x / step) ** 2
            index = np.sqrt(dy2[:, None] + dx2[None, :])  # r in radial steps
            index -= self._first_radius_steps
            total += interpolate_uniform(profile, index)
        rows_summed = total.reshape(rows, s, cols * s).sum(axis=1)  # the s sample rows of each pixel row
        pixel_sum = sum(rows_summed[:, j::s] for j in range(s))  # then the s sample columns of each pixel
        return pixel_sum * (c.background_e * illumination_scale / (s * s * len(positions)))

    def sample_frame(self, mu_e: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """One camera frame (uint16 or uint8, ADU) drawn from the expected image mu_e.

        Shot noise: Poisson(mu) where mu < poisson_below_e, else N(mu, mu) (the same mean and
        variance; the Poisson skewness 1 / sqrt(mu) is below 0.032 there), then read noise
        N(0, read^2), the full well, gain, offset, rounding and the bit depth's range.
        """
        c = self.config
        mu = np.maximum(mu_e, 0.0)
        noise = rng.standard_normal(mu.shape)
        low = mu < c.poisson_below_e
        poisson = rng.poisson(mu[low]).astype(float) if low.any() else np.zeros(0)  # the draws in pixel order
        out = np.empty(mu.shape, dtype=c.dtype)
        _electrons_to_adu(mu.ravel(), noise.ravel(), low.ravel(), poisson, float(c.read_noise_e), float(c.full_well_e),
                          1.0 / c.gain_e_per_adu, float(c.offset_adu), float(c.max_adu), out.reshape(-1))
        return out

    def sample_frames(self, mu_e: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
        """count independent frames of a static expected image, shape (count, rows, cols)."""
        return self.sample_frame(np.broadcast_to(mu_e, (int(count),) + mu_e.shape), rng)

    def pixel_variance_e2(self, mu_e: np.ndarray) -> np.ndarray:
        """Variance of a pixel in e^2: shot noise + read noise + uniform quantisation (gain^2 / 12)."""
        c = self.config
        return mu_e + c.read_noise_e**2 + c.gain_e_per_adu**2 / 12.0
