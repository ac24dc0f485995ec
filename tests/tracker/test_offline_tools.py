"""The offline tools end to end (issue 11, item 4): scripts/calibrate-z --from-stack on a written TIFF stack and on a
bag, scripts/track-stack on a TIFF stack and a bag with the CSV checked against the truth, and bad input refused
with the file and the problem named and nothing written."""

import csv

import cv2
import numpy as np
import pytest
from PIL import Image

from hexapole_bag.bag_writer import BagWriter
from hexapole_bag.msg_types import MessageTypes
from hexapole_sim.camera import BeadCamera, camera_config
from hexapole_bringup.offline_tools import CSV_COLUMNS, track_stack_main
from hexapole_bringup.calibrate_z import main as calibrate_main
from hexapole_tracker.z_model import ZModel

SENSOR_PX = 160  # frames larger than the 128 px ROI: the tools cut the ROI about the bead
STEP_M, HALF_RANGE_M, PAGES_PER_STEP = 200e-9, 3.0e-6, 6
BEAD_XY_M = (0.83e-6, -0.41e-6)  # the calibration bead, off the frame centre
IMAGE, POINT = "sensor_msgs/msg/Image", "geometry_msgs/msg/PointStamped"


@pytest.fixture(scope="module")
def sensor():
    return BeadCamera(config=camera_config(roi_px=(SENSOR_PX, SENSOR_PX)))


def stack_z():
    n = int(round(HALF_RANGE_M / STEP_M))
    return np.arange(-n, n + 1) * STEP_M


@pytest.fixture(scope="module")
def calibration_pages(sensor):
    """PAGES_PER_STEP frames per stage step, the bead wandering over 2 positions within +-50 nm (each rendered once)."""
    rng = np.random.default_rng(41)
    pages = []
    for z in stack_z():
        for _ in range(2):
            wander = rng.uniform(-50e-9, 50e-9, 2)
            mu = sensor.expected_image_e([BEAD_XY_M[0] + wander[0], BEAD_XY_M[1] + wander[1], z])
            pages.extend(sensor.sample_frames(mu, PAGES_PER_STEP // 2, rng))
    return pages


def test_frames(sensor, rng, count):
    truth = np.column_stack([BEAD_XY_M[0] + rng.uniform(-0.5e-6, 0.5e-6, count), BEAD_XY_M[1] + rng.uniform(-0.5e-6, 0.5e-6, count),
                             rng.uniform(-2.8e-6, 2.8e-6, count)])
    return truth, [sensor.sample_frame(sensor.expected_image_e(t), rng) for t in truth]


test_frames.__test__ = False


def read_csv(path):
    with open(path, newline="") as handle:
        reader = csv.DictReader(handle)
        assert tuple(reader.fieldnames) == CSV_COLUMNS
        return list(reader)


def check_against_truth(rows, truth):
    assert [int(r["frame"]) for r in rows] == list(range(len(truth)))
    assert all(r["status"] == "TRACKING" for r in rows), [r["status"] for r in rows]
    got = np.array([[float(r["x_m"]), float(r["y_m"]), float(r["z_m"])] for r in rows])
    sigma = np.array([[float(r["sigma_x_m"]), float(r["sigma_y_m"]), float(r["sigma_z_m"])] for r in rows])
    rms = np.sqrt(np.mean((got - truth) ** 2, axis=0))
    print(f"RMS error {np.round(rms * 1e9, 2)} nm, median sigma {np.round(np.median(sigma, axis=0) * 1e9, 2)} nm")
    assert rms[0] <= 5e-9 and rms[1] <= 5e-9 and rms[2] <= 10e-9  # the accuracy (measured 0.5-1, 0.5-1, 2-4 nm)
    assert np.all((sigma > 0) & (sigma < np.array([3e-9, 3e-9, 20e-9])))  # the frames' own uncertainties, finite and small
    assert all(float(r["residual"]) > 0 for r in rows)


def write_tiff(path, pages):
    assert cv2.imwritemulti(str(path), pages)


def test_calibrate_and_track_a_tiff_stack(tmp_path, sensor, calibration_pages):
    rng = np.random.default_rng(42)
    stack = tmp_path / "zstack.tif"
    write_tiff(stack, calibration_pages)
    model = tmp_path / "model.npz"
    z = stack_z()
    assert calibrate_main(["--from-stack", str(stack), f"--z-start-m={z[0]}", f"--z-step-m={STEP_M}",
                           "--pages-per-step", str(PAGES_PER_STEP), "-o", str(model)]) == 0
    loaded = ZModel.load(model)
    np.testing.assert_allclose(loaded.z_m, z, atol=1e-15)
    assert loaded.flat_field is None  # a stack at one lateral position (+-50 nm): no flat field, F = 1
    # the same stack with its positions in a file, one per group of pages
    positions = tmp_path / "z.txt"
    positions.write_text("# stage z per step, m\n" + "\n".join(f"{v:.12g}" for v in z) + "\n")
    assert calibrate_main(["--from-stack", str(stack), "--z-positions", str(positions), "-o", str(tmp_path / "m2.npz")]) == 0
    np.testing.assert_allclose(ZModel.load(tmp_path / "m2.npz").profiles_e, loaded.profiles_e)

    truth, frames = test_frames(sensor, rng, 20)
    write_tiff(tmp_path / "frames.tif", frames)
    out = tmp_path / "positions.csv"
    assert track_stack_main([str(model), str(tmp_path / "frames.tif"), "-o", str(out), "--no-progress"]) == 0
    check_against_truth(read_csv(out), truth)


def bag_of(path, frames, offsets_m=None, start_ns=1_000_000_000, period_ns=5_000_000):
    types = MessageTypes()
    assert types.ensure(IMAGE) and types.ensure(POINT)
    t = types.store.types
    with BagWriter(path, types) as writer:
        images = writer.add_topic("/hexapole/camera/image_raw", IMAGE)
        stage = writer.add_topic("/hexapole/stage/state", POINT) if offsets_m is not None else None
        for i, frame in enumerate(frames):
            ns = start_ns + i * period_ns
            stamp = t["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
            header = t["std_msgs/msg/Header"](stamp=stamp, frame_id="hexapole_camera")
            data = np.ascontiguousarray(frame, dtype="<u2").view(np.uint8).ravel()
            message = t[IMAGE](header=header, height=frame.shape[0], width=frame.shape[1], encoding="mono16", is_bigendian=0,
                               step=frame.shape[1] * 2, data=data)
            writer.write(images, ns, types.serialize(message, IMAGE))
            if stage is not None:
                point = t["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=float(offsets_m[i]))
                writer.write(stage, ns, types.serialize(t[POINT](header=header, point=point), POINT))


def test_calibrate_and_track_a_bag(tmp_path, sensor, calibration_pages):
    """A graph-calibration-like bag: per stage step 2 frames of settling (skipped by --settle-s 0.008 at 5 ms frames)
    then PAGES_PER_STEP frames, the stage offset of each frame on /hexapole/stage/state with the frame's stamp."""
    rng = np.random.default_rng(43)
    frames, offsets = [], []
    pages = iter(calibration_pages)
    for z in stack_z():
        settling = sensor.sample_frame(sensor.expected_image_e([*BEAD_XY_M, z - 100e-9]), rng)  # the stage still moving
        for k in range(PAGES_PER_STEP + 2):
            frames.append(next(pages) if k >= 2 else settling)
            offsets.append(z)
    bag_of(tmp_path / "calibration", frames, offsets)
    model = tmp_path / "model.npz"
    assert calibrate_main(["--from-stack", str(tmp_path / "calibration"), "--settle-s", "0.008", "-o", str(model)]) == 0
    np.testing.assert_allclose(ZModel.load(model).z_m, stack_z(), atol=1e-15)
    truth, test = test_frames(sensor, rng, 20)
    bag_of(tmp_path / "run", test)
    out = tmp_path / "positions.csv"
    assert track_stack_main([str(model), str(tmp_path / "run"), "-o", str(out), "--no-progress"]) == 0
    check_against_truth(read_csv(out), truth)


@pytest.fixture(scope="module")
def small_stack(tmp_path_factory, sensor):
    rng = np.random.default_rng(47)
    path = tmp_path_factory.mktemp("bad") / "stack.tif"
    write_tiff(path, [sensor.sample_frame(sensor.expected_image_e([*BEAD_XY_M, z]), rng) for z in np.linspace(-1e-6, 1e-6, 6)])
    return path


def refused(capsys, argv, *words):
    out = argv[argv.index("-o") + 1]
    assert calibrate_main(argv) == 2
    message = capsys.readouterr().err
    for word in words:
        assert word in message, message
    assert "no model written" in message
    from pathlib import Path
    assert not Path(out).exists()


def test_bad_stacks_are_refused_with_the_file_and_the_problem(tmp_path, small_stack, capsys):
    out = str(tmp_path / "never.npz")
    lines = tmp_path / "z5.txt"
    lines.write_text("\n".join(str(v) for v in np.linspace(-1e-6, 1e-6, 5)))
    refused(capsys, ["--from-stack", str(small_stack), "--z-positions", str(lines), "-o", out], str(small_stack), "6 pages do not match 5 z")
    wavy = tmp_path / "z6.txt"
    wavy.write_text("\n".join(str(v) for v in (-1e-6, -0.6e-6, -0.2e-6, -0.4e-6, 0.2e-6, 0.6e-6)))
    refused(capsys, ["--from-stack", str(small_stack), "--z-positions", str(wavy), "-o", out], "not strictly monotonic")
    refused(capsys, ["--from-stack", str(small_stack), "-o", out], "needs its stage positions")
    empty = tmp_path / "empty.tif"
    empty.write_bytes(b"")
    refused(capsys, ["--from-stack", str(empty), "--z-start-m", "0", "--z-step-m", "1e-7", "-o", out], str(empty), "empty")
    corrupt = tmp_path / "corrupt.tif"
    corrupt.write_bytes(b"II*\x00" + bytes(range(256)) * 8)
    refused(capsys, ["--from-stack", str(corrupt), "--z-start-m", "0", "--z-step-m", "1e-7", "-o", out], str(corrupt), "not a readable TIFF")
    # a stack whose resolution tags say 130 nm pixels, given as 100 nm
    tagged = tmp_path / "tagged.tif"
    pages = [Image.fromarray(f) for f in cv2.imreadmulti(str(small_stack), flags=cv2.IMREAD_UNCHANGED)[1]]
    pages[0].save(tagged, save_all=True, append_images=pages[1:], resolution_unit=3, x_resolution=1e-2 / 130e-9,
                  y_resolution=1e-2 / 130e-9)
    refused(capsys, ["--from-stack", str(tagged), "--z-start-m=-1e-6", "--z-step-m=4e-7", "-o", out], "130.0 nm", "100.0 nm")
    bag_of(tmp_path / "no_stage", [cv2.imreadmulti(str(small_stack), flags=cv2.IMREAD_UNCHANGED)[1][0]])
    refused(capsys, ["--from-stack", str(tmp_path / "no_stage"), "-o", out], "no_stage", "/hexapole/stage/state")
    refused(capsys, ["--from-stack", str(tmp_path / "no_stage"), "--image-topic", "/other/image_raw", "-o", out], "no_stage",
            "/other/image_raw")  # a bag without the image topic
    refused(capsys, ["--from-stack", str(small_stack), "--z-start-m=-1e-6", "--z-step-m=4e-7", "--saturation-adu", "90", "-o", out],
            "--saturation-adu 90 must be above --offset-adu 100")  # a camera that cannot be


def test_track_stack_refuses_missing_and_old_files(tmp_path, small_stack, capsys):
    csv_path = tmp_path / "p.csv"
    assert track_stack_main([str(tmp_path / "missing.npz"), str(small_stack), "-o", str(csv_path)]) == 2
    assert "missing.npz" in capsys.readouterr().err
    old = tmp_path / "old.npz"
    np.savez(old, format_version=1, z_m=np.arange(5.0), profiles_e=np.ones((5, 40)), valid=np.ones(40, bool),
             bin_width_px=0.25, pixel_size_m=100e-9, roi_px=np.array([128, 128]))
    assert track_stack_main([str(old), str(small_stack), "-o", str(csv_path)]) == 2
    assert "format version 1" in capsys.readouterr().err
    assert track_stack_main([str(old), str(tmp_path / "missing.tif"), "-o", str(csv_path)]) == 2
    assert not csv_path.exists()
