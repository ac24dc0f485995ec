"""Recorded frames for the offline tools (scripts/calibrate-z --from-stack, scripts/track-stack); no rclpy.

Sources: a multi-page TIFF (8 or 16 bit, hexapole_camera's TiffStackSource,
OpenCV), a video file (OpenCV), or a rosbag2 bag (hexapole_bag's reader) with
sensor_msgs/Image frames and, for a calibration, the stage offset of each
frame (geometry_msgs/PointStamped on the stage-state topic, stamped like the
frame it applies to, as the simulator and graph calibration publish it).

Every problem is a RecordedDataError (a ValueError) that names the file and
what is wrong: missing, empty or corrupt files, colour or float pages, pages
of different sizes, a page count that does not match the z positions,
non-monotonic z, a pixel size in the TIFF that is not the one given, a bag
without the image or stage topics.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hexapole_common.image_format import encoding_format
from hexapole_camera.image_sources import ImageSourceError, to_mono, TiffStackSource, make_source
from PIL import Image
from hexapole_bag.bag_reader import BagReadError, decode_messages, open_info

PIXEL_SIZE_TOLERANCE = 0.01
"""A TIFF whose resolution tags give a pixel size more than 1 % from the one the user gives is refused."""


class RecordedDataError(ValueError):
    """Recorded data that cannot be used; the message names the file and the problem."""


@dataclass(frozen=True)
class Frames:
    """Frames of one recording, in order, with what the file says about them."""

    path: Path
    frames: list  # 2-D uint8 / uint16 arrays
    stamps_ns: list | None = None  # bag: the header stamp of each frame
    pixel_size_m: float | None = None  # TIFF: from its resolution tags, when it has them


def is_bag(path: Path) -> bool:
    path = Path(path)
    return path.suffix == ".mcap" or (path.is_dir() and (any(path.glob("*.mcap")) or (path / "metadata.yaml").is_file()))


def is_tiff(path: Path) -> bool:
    return Path(path).suffix.lower() in (".tif", ".tiff")


def _mono(path: Path, frame: np.ndarray, index: int) -> np.ndarray:

    try:
        return to_mono(frame)
    except ImageSourceError as error:
        raise RecordedDataError(f"{path}: page {index}: {error}") from None


def tiff_pixel_size_m(path: Path) -> float | None:
    """The pixel size from a TIFF's resolution tags (ImageJ's unit=micron or a cm / inch unit), None without them."""

    try:
        with Image.open(path) as image:
            tags = image.tag_v2
            x_resolution = tags.get(282)
            unit = tags.get(296, 2)
            description = str(tags.get(270, ""))
    except Exception:  # noqa: BLE001 - PIL cannot parse it: OpenCV's reading decides whether it is a TIFF
        return None
    if not x_resolution or float(x_resolution) <= 0:
        return None
    per_unit = float(x_resolution)
    match = re.search(r"unit=(\S+)", description)
    if match and match.group(1).lower() in ("micron", "um", "\\u00b5m", "µm"):
        return 1e-6 / per_unit
    if match and match.group(1).lower() == "nm":
        return 1e-9 / per_unit
    if unit == 3:
        return 1e-2 / per_unit
    if unit == 2 and per_unit not in (72.0, 96.0, 300.0):  # 72 / 96 / 300 dpi: a writer's default, not a microscope's
        return 0.0254 / per_unit
    return None


def read_tiff(path, expected_pixel_size_m: float | None = None) -> Frames:
    """All pages of a multi-page TIFF (8 or 16 bit grey); RecordedDataError for anything else."""

    path = Path(path)
    if not path.is_file():
        raise RecordedDataError(f"{path}: no such file")
    if path.stat().st_size == 0:
        raise RecordedDataError(f"{path}: the file is empty")
    source = TiffStackSource(str(path))
    try:
        source.open()
    except ImageSourceError as error:
        raise RecordedDataError(f"{path}: not a readable TIFF stack ({error})") from None
    frames = []
    try:
        while (page := source.read()) is not None:
            frames.append(_mono(path, page, len(frames)))
    finally:
        source.close()
    if len(frames) < source.pages:
        raise RecordedDataError(f"{path}: only {len(frames)} of its {source.pages} pages could be read (corrupt file?)")
    _check_shapes(path, frames)
    size = tiff_pixel_size_m(path)
    if expected_pixel_size_m is not None and size is not None and abs(size / expected_pixel_size_m - 1) > PIXEL_SIZE_TOLERANCE:
        raise RecordedDataError(f"{path}: its resolution tags give a pixel size of {size * 1e9:.1f} nm, not the "
                                f"{expected_pixel_size_m * 1e9:.1f} nm given (--pixel-size-m)")
    return Frames(path, frames, pixel_size_m=size)


def read_video(path) -> Frames:
    """All frames of a video file (OpenCV), converted to grey."""

    path = Path(path)
    if not path.is_file():
        raise RecordedDataError(f"{path}: no such file")
    source = make_source("video_file", path=str(path))
    try:
        source.open()
        frames = []
        while (frame := source.read()) is not None:
            frames.append(_mono(path, frame, len(frames)))
    except ImageSourceError as error:
        raise RecordedDataError(f"{path}: {error}") from None
    finally:
        source.close()
    if not frames:
        raise RecordedDataError(f"{path}: no frames could be read")
    _check_shapes(path, frames)
    return Frames(path, frames)


def _check_shapes(path: Path, frames: list) -> None:
    if not frames:
        raise RecordedDataError(f"{path}: no pages")
    shapes = {(f.shape, f.dtype.name) for f in frames}
    if len(shapes) > 1:
        raise RecordedDataError(f"{path}: pages of different sizes or depths {sorted(shapes)}")


def _bag_messages(path: Path, topics: list[str]) -> Iterator[tuple[str, object]]:

    try:
        info = open_info(path)
    except BagReadError as error:
        raise RecordedDataError(str(error)) from None
    missing = [t for t in topics if t not in info.topics or info.topics[t].count == 0]
    if missing:
        raise RecordedDataError(f"{path}: the bag has no messages on {', '.join(missing)} "
                                f"(it has {', '.join(sorted(info.topics)) or 'no topics'})")
    messages, skipped = decode_messages(path, topics)
    if skipped:
        raise RecordedDataError(f"{path}: no message definition for {skipped}")
    try:
        for topic, _, _, message in messages:
            yield topic, message
    except BagReadError as error:
        raise RecordedDataError(str(error)) from None


def _stamp_ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def image_to_frame(message) -> np.ndarray:
    """A sensor_msgs/Image (rosbags object) as a 2-D array; RecordedDataError unless mono8 / mono16."""
    try:
        _, dtype = encoding_format(message.encoding)
    except ValueError as error:
        raise RecordedDataError(f"image of encoding {message.encoding!r}: {error}") from None
    dtype = np.dtype(dtype).newbyteorder(">" if message.is_bigendian else "<")
    rows, cols = int(message.height), int(message.width)
    data = np.asarray(message.data, dtype=np.uint8)
    if rows <= 0 or cols <= 0 or data.size != rows * int(message.step) or int(message.step) != cols * dtype.itemsize:
        raise RecordedDataError(f"malformed image: {rows} x {cols}, step {message.step}, {data.size} bytes")
    return data.view(dtype).reshape(rows, cols).astype(dtype.newbyteorder("="))


def read_bag(path, image_topic: str, stage_topic: str | None = None) -> tuple[Frames, dict]:
    """The bag's frames on image_topic in stamp order and {stamp ns: stage offset (3,) m} from stage_topic."""
    path = Path(path)
    if not path.exists():
        raise RecordedDataError(f"{path}: no such bag")
    topics = [image_topic] + ([stage_topic] if stage_topic else [])
    images, offsets = [], {}
    for topic, message in _bag_messages(path, topics):
        stamp = _stamp_ns(message.header.stamp)
        if topic == image_topic:
            try:
                images.append((stamp, image_to_frame(message)))
            except RecordedDataError as error:
                raise RecordedDataError(f"{path}: {image_topic}: {error}") from None
        else:
            offsets[stamp] = np.array([message.point.x, message.point.y, message.point.z])
    images.sort(key=lambda item: item[0])
    frames = [frame for _, frame in images]
    _check_shapes(path, frames)
    return Frames(path, frames, [stamp for stamp, _ in images]), offsets


def read_frames(path, image_topic: str = "/hexapole/camera/image_raw") -> Frames:
    """A TIFF stack, a bag (its image_topic) or a video file, by what path is."""
    path = Path(path)
    if is_bag(path):
        return read_bag(path, image_topic)[0]
    if is_tiff(path):
        return read_tiff(path)
    return read_video(path)


def read_z_positions(path) -> np.ndarray:
    """One z (metres) per line of a text file (blank lines and # comments ignored)."""
    path = Path(path)
    if not path.is_file():
        raise RecordedDataError(f"{path}: no such file")
    values = []
    for number, line in enumerate(path.read_text().splitlines(), 1):
        line = line.split("#")[0].strip()
        if not line:
            continue
        try:
            value = float(line)
        except ValueError:
            raise RecordedDataError(f"{path}, line {number}: {line!r} is not a number (one z in metres per line)") from None
        if not np.isfinite(value):
            raise RecordedDataError(f"{path}, line {number}: z must be finite")
        values.append(value)
    if not values:
        raise RecordedDataError(f"{path}: no z positions")
    return np.array(values)


def group_pages(path: Path, pages: int, z_per_group: np.ndarray) -> list[tuple[float, range]]:
    """(z, pages) per calibration step: len(z) groups of equal size (one z per page or per group of pages), sorted by z.

    RecordedDataError when the page count is not a multiple of the z count or when z is not strictly monotonic.
    """
    z = np.asarray(z_per_group, dtype=float)
    if z.size == 0 or pages % z.size:
        raise RecordedDataError(f"{path}: {pages} pages do not match {z.size} z positions (one per page or per group of pages)")
    steps = np.diff(z)
    if not (np.all(steps > 0) or np.all(steps < 0)):
        bad = int(np.flatnonzero(np.sign(steps) != np.sign(steps[0]))[0]) + 1 if np.any(steps) else 1
        raise RecordedDataError(f"{path}: z positions are not strictly monotonic (at position {bad}: "
                                f"{z[bad - 1]:.4g} m then {z[bad]:.4g} m)")
    size = pages // z.size
    groups = [(float(zi), range(i * size, (i + 1) * size)) for i, zi in enumerate(z)]
    return sorted(groups, key=lambda g: g[0])


def group_bag_frames(path: Path, frames: Frames, offsets: dict, settle_s: float, tolerance_m: float = 1e-12
                     ) -> list[tuple[float, list]]:
    """(stage z, frames) per stage offset of a bag: frames matched to their stage state by stamp, the first settle_s of
    frame time after each change of offset left out, sorted by z."""
    groups: dict[float, list] = {}
    previous, changed_at = None, 0
    matched = 0
    for stamp, frame in zip(frames.stamps_ns, frames.frames):
        offset = offsets.get(stamp)
        if offset is None:
            continue
        matched += 1
        z = float(offset[2])
        if previous is None or abs(z - previous) > tolerance_m:
            previous, changed_at = z, stamp
        if stamp - changed_at < settle_s * 1e9:
            continue
        key = next((k for k in groups if abs(k - z) <= tolerance_m), z)
        groups.setdefault(key, []).append(frame)
    if matched == 0:
        raise RecordedDataError(f"{path}: no image has a stage state with its stamp (the stage offset of each frame)")
    if len(groups) < 4:
        raise RecordedDataError(f"{path}: frames at only {len(groups)} stage z offsets after settling (a z model needs 4 or more)")
    return sorted(groups.items())
