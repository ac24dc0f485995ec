"""Tracker benchmarks (issue 3); scripts/benchmark-tracker is the entry point.

Prints Markdown tables and asserts nothing:
  1. render time per frame (expected image of one exposure, noisy frame);
  2. Tracker.track latency per single frame (median, p99) for each ROI size;
  3. precision: std of a static bead's x, y, z over the Cramer-Rao bound, across z;
  4. accuracy: RMS error against the ground truth at random positions;
  5. with --peers, on the same frames in the same run: magtrack (stack_to_xyzp
     with a look-up table built from the same calibration frames as our z
     model) and trackpy (refine_com, lateral only);
  6. before / after: the tracker of git ref --baseline (default main),
     extracted with `git archive` and imported as a package of its own, with
     its own z model from the same calibration frames, interleaved frame by
     frame with the current one (--baseline '' leaves it out);
  7. per imperfection of hexapole_sim.microscope_imperfections (at its
     documented strength): status counts and RMS error against the truth of
     ours (default settings and weight_by_calibrated_spread), the baseline's
     and the peers' on the same frames (--no-imperfections leaves it out).

For every ROI the run draws its own calibration frames (stage z -9.4 .. +9.4 um
in 200 nm steps, 4 sub-pixel offsets per step like the tests), builds our z
model and magtrack's look-up table from them, then draws the test frames.
Latencies interleave the trackers frame by frame, so that load from other
processes hits them alike. Wall-clock times on a shared machine are noisy:
compare ratios within one run.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import importlib
import importlib.metadata
import os
import platform
import subprocess
import sys
import time
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from hexapole_sim.camera import BeadCamera, camera_config
from hexapole_tracker.calibration import build_z_model
from hexapole_tracker.cramer_rao import cramer_rao_std, fisher_information
from hexapole_tracker.tracker import Tracker, TrackerConfig
import importlib.util
import tarfile
import tempfile
import dataclasses as dc
from hexapole_sim.microscope_imperfections import DOCUMENTED, documented_scene
from hexapole_bringup.z_calibration_run import tracker_config_for

ROOT = Path(__file__).resolve().parents[2]  # the repository (colcon's --symlink-install links back to the sources)
CALIBRATION_Z_M = np.round(np.arange(-9.4, 9.4001, 0.2), 4) * 1e-6
CALIBRATION_OFFSETS_M = np.array([[13e-9, -27e-9], [-38e-9, 41e-9], [46e-9, 22e-9], [-9e-9, -49e-9]])
PRECISION_Z_M = np.linspace(-9e-6, 9e-6, 9)
STATIC_XY_M = (21e-9, -34e-9)
CRB_STEPS = (1e-9, 1e-9, 5e-9)
TRACKPY_MAX_RADIUS_PX = 45  # trackpy.refine_com's mask radius: the largest that fits, at most this (best of 6-51 px at 128 px)


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="scripts/benchmark-tracker", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rois", default="64,96,128", help="square ROI sizes in pixels, comma separated (default 64,96,128)")
    parser.add_argument("--frames", type=int, default=200, help="static-bead frames per z (precision and latency), default 200")
    parser.add_argument("--accuracy-frames", type=int, default=150, help="frames at random positions (accuracy), default 150")
    parser.add_argument("--calibration-frames", type=int, default=12, help="calibration frames per z step (multiple of 4), default 12")
    parser.add_argument("--render-frames", type=int, default=100, help="renders timed per ROI, default 100")
    parser.add_argument("--peers", action="store_true", help="also run magtrack and trackpy (installed from packages/benchmark.txt if missing)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--baseline", default="main", help="git ref of the tracker to compare with (before / after); '' for none")
    parser.add_argument("--no-imperfections", action="store_true", help="leave out the table per imperfection")
    parser.add_argument("--imperfection-frames", type=int, default=100, help="frames per imperfection at random positions, default 100")
    args = parser.parse_args(argv)
    args.rois = [int(v) for v in args.rois.split(",") if v.strip()]
    if args.calibration_frames % 4 or args.calibration_frames < 12:
        parser.error("--calibration-frames must be a multiple of 4, at least 12")
    return args


# ---------------------------------------------------------------- peers

def ensure_peers() -> tuple[object | None, object | None, list[str]]:
    """(magtrack, trackpy) modules, installing packages/benchmark.txt into this venv if one is missing; notes for the report."""
    notes = []
    modules = {}
    for name in ("magtrack", "trackpy"):
        modules[name] = _import_quietly(name)
    missing = [name for name, module in modules.items() if module is None]
    requirements = ROOT / "packages" / "benchmark.txt"
    if missing:
        if sys.prefix == sys.base_prefix:
            notes.append(f"{', '.join(missing)} not installed, and this Python is not a venv: not installing into it "
                         f"(run from the project's .venv, `source scripts/env.sh`)")
        elif not requirements.is_file():
            notes.append(f"{', '.join(missing)} not installed and {requirements} not found")
        else:
            print(f"[benchmark] installing {requirements.name} into {sys.prefix} for {', '.join(missing)}", file=sys.stderr)
            constraints = _runtime_constraints()
            command = [sys.executable, "-m", "pip", "install", "--quiet", "-r", str(requirements), "-c", str(constraints)]
            done = subprocess.run(command, capture_output=True, text=True)
            constraints.unlink(missing_ok=True)
            if done.returncode != 0:
                notes.append(f"pip install -r packages/benchmark.txt failed: {done.stderr.strip().splitlines()[-1:]}")
            importlib.invalidate_caches()
            for name in missing:
                modules[name] = _import_quietly(name)
    for name, module in modules.items():
        if module is None:
            notes.append(f"{name} is missing: its rows are left out")
    return modules["magtrack"], modules["trackpy"], notes


def _import_quietly(name: str):
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # magtrack warns that CuPy (the GPU) is not there
            return importlib.import_module(name)
    except ImportError:
        return None


def _version(distribution: str) -> str:
    try:
        return importlib.metadata.version(distribution)
    except importlib.metadata.PackageNotFoundError:
        return "?"


def _runtime_constraints() -> Path:
    """packages/runtime.txt as a pip constraints file (no extras), so the peers cannot move a runtime pin."""
    lines = []
    for line in (ROOT / "packages" / "runtime.txt").read_text().splitlines():
        line = line.split("#")[0].strip()
        if line and "==" in line:
            name, version = line.split("==", 1)
            lines.append(f"{name.split('[')[0]}=={version}")
    path = Path(os.environ.get("TMPDIR", "/tmp")) / f"hexapole-benchmark-constraints-{os.getpid()}.txt"
    path.write_text("\n".join(lines) + "\n")
    return path


class MagtrackPeer:
    """magtrack.stack_to_xyzp on one frame; its z look-up table from the same calibration frames as our z model.

    magtrack wants float stacks (rows, cols, frames) and returns x (columns), y
    (rows) in pixels from the first pixel's centre; the table's first row holds
    the z of each column, the rows below the mean radial profile of that z
    step's frames, from magtrack's own pipeline.
    """

    def __init__(self, magtrack, camera: BeadCamera, z_knots, stacks) -> None:
        self.name = f"magtrack {_version('magtrack')} stack_to_xyzp"
        self.magtrack = magtrack
        self.camera = camera
        columns = []
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for frames in stacks:
                _, _, _, profiles = magtrack.stack_to_xyzp(np.moveaxis(np.asarray(frames, dtype=float), 0, -1))
                columns.append(np.nanmean(profiles, axis=1))
        self.zlut = np.vstack([np.asarray(z_knots, dtype=float)[None, :], np.array(columns).T])

    def track(self, frame: np.ndarray) -> tuple[float, float, float]:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            x, y, z, _ = self.magtrack.stack_to_xyzp(frame[:, :, None].astype(float), self.zlut)
        return _pixels_to_m(self.camera, float(x[0]), float(y[0])) + (float(z[0]),)


class TrackpyPeer:
    """trackpy.refine_com, lateral only, on |I - median| (the bead's dark core and rings made a bright feature).

    Start: the centroid of |I - median| (refine_com rounds it and moves its
    mask by whole pixels from there). Mask radius: the largest that stays
    inside the ROI for a bead up to 10 px off centre, at most
    TRACKPY_MAX_RADIUS_PX (45, 35 and 19 px at ROI 128, 96, 64; a larger mask
    holds more of the rings: 72 nm RMS error at 15 px, 3.5 nm at 45 px).
    characterize=False (positions only). trackpy gives (y, x) in pixels.
    """

    def __init__(self, trackpy, camera: BeadCamera) -> None:
        self.name = f"trackpy {_version('trackpy')} refine_com"
        self.trackpy = trackpy
        self.camera = camera
        rows, cols = camera.config.roi_px
        self.radius = int(min(TRACKPY_MAX_RADIUS_PX, (min(rows, cols) - 1) // 2 - 12))
        self._grid = (np.arange(rows, dtype=float), np.arange(cols, dtype=float))

    def track(self, frame: np.ndarray) -> tuple[float, float, float]:
        image = frame.astype(float)
        deviation = np.abs(image - np.median(image))
        total = deviation.sum()
        start = [[deviation.sum(axis=1) @ self._grid[0] / total, deviation.sum(axis=0) @ self._grid[1] / total]]
        refined = self.trackpy.refine_com(image, deviation, self.radius, np.array(start), characterize=False)
        return _pixels_to_m(self.camera, float(refined["x"].iloc[0]), float(refined["y"].iloc[0])) + (float("nan"),)


def _pixels_to_m(camera: BeadCamera, col: float, row: float) -> tuple[float, float]:
    rows, cols = camera.config.roi_px
    p = camera.config.pixel_size_m
    return (col - (cols - 1) / 2) * p, (row - (rows - 1) / 2) * p


def load_baseline(ref: str):
    """The hexapole_tracker package of git ref `ref` as its own module (hexapole_tracker_baseline), or (None, note)."""

    if not ref:
        return None, ""
    target = Path(tempfile.mkdtemp(prefix="hexapole-baseline-"))
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", ref, "hexapole_tracker/hexapole_tracker"], capture_output=True)
    if archive.returncode != 0:
        return None, f"baseline {ref!r} not available: {archive.stderr.decode().strip()}"
    tar_path = target / "baseline.tar"
    tar_path.write_bytes(archive.stdout)
    with tarfile.open(tar_path) as tar:
        tar.extractall(target, filter="data")
    package = target / "hexapole_tracker" / "hexapole_tracker"
    spec = importlib.util.spec_from_file_location("hexapole_tracker_baseline", package / "__init__.py",
                                                  submodule_search_locations=[str(package)])
    module = importlib.util.module_from_spec(spec)
    sys.modules["hexapole_tracker_baseline"] = module
    spec.loader.exec_module(module)
    commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", ref], capture_output=True, text=True).stdout.strip()
    names = {}
    for name in ("tracker", "calibration"):
        names[name] = importlib.import_module(f"hexapole_tracker_baseline.{name}")
    return names, f"before: the tracker of {ref} ({commit}), its own z model from the same calibration frames"


class OursPeer:
    """hexapole_tracker.Tracker.track with our z model (NaN unless TRACKING)."""

    name = "hexapole Tracker.track"

    def __init__(self, tracker: Tracker, name: str | None = None) -> None:
        self.tracker = tracker
        if name:
            self.name = name
        self.statuses: dict[str, int] = {}

    def track(self, frame: np.ndarray) -> tuple[float, float, float]:
        result = self.tracker.track(frame)
        self.statuses[result.status.name] = self.statuses.get(result.status.name, 0) + 1
        if result.status.name != "TRACKING":
            return float("nan"), float("nan"), float("nan")
        return result.x_m, result.y_m, result.z_m


# ---------------------------------------------------------------- measurements

@dataclass
class RoiResult:
    roi: int
    calibration_s: float
    render_ms: dict = field(default_factory=dict)  # label -> per-call ms
    latency_ms: dict = field(default_factory=dict)  # tracker name -> per-frame ms (static frames)
    cpu_ms: dict = field(default_factory=dict)  # the same calls' CPU time of the thread, ms (without the waits for a core)
    static: dict = field(default_factory=dict)  # tracker name -> (Z, N, 3) estimates
    crb_m: np.ndarray | None = None  # (Z, 3)
    accuracy_error_m: dict = field(default_factory=dict)  # tracker name -> (M, 3)
    statuses: dict = field(default_factory=dict)


def calibration_stacks(camera: BeadCamera, frames_per_step: int, rng) -> list[np.ndarray]:
    per_offset = frames_per_step // 4
    stacks = []
    for z in CALIBRATION_Z_M:
        frames = [camera.sample_frames(camera.expected_image_e([x, y, z]), per_offset, rng) for x, y in CALIBRATION_OFFSETS_M]
        stacks.append(np.concatenate(frames))
    return stacks


def time_renders(camera: BeadCamera, count: int, rng) -> dict:
    """Per-call ms, before (the reference renderer and Poisson noise at every pixel, the model of issue 3) and after
    (the precomputed pixel-profile table and Gaussian shot noise at and above 1000 e-, issue 10) in the same run:
    expected image of an exposure with 1 and 2 substeps (the simulator's default), a noisy frame from mu, and the
    whole frame the simulator renders (2 substeps and noise); the ratio before / after of the whole frame last."""
    before = BeadCamera(camera.optics, replace(camera.config, poisson_below_e=np.inf))
    camera.table  # built once per process (about 1 s), outside the timing
    labels = ["after: expected image, 1 substep", "after: expected image, 2 substeps", "after: noisy frame from mu",
              "after: frame (2 substeps + noise)", "before: expected image, 2 substeps", "before: noisy frame from mu",
              "before: frame (2 substeps + noise)"]
    out = {label: [] for label in labels}

    def timed(label, call):
        t = time.perf_counter()
        value = call()
        out[label].append(time.perf_counter() - t)
        return value

    for _ in range(count):
        position = np.array([rng.uniform(-1e-6, 1e-6), rng.uniform(-1e-6, 1e-6), rng.uniform(-9e-6, 9e-6)])
        path = np.array([position, position + rng.normal(0.0, 20e-9, 3)])
        timed("after: expected image, 1 substep", lambda: camera.expected_image_e(position))
        mu = timed("after: expected image, 2 substeps", lambda: camera.expected_image_e(path))
        timed("after: noisy frame from mu", lambda: camera.sample_frame(mu, rng))
        timed("after: frame (2 substeps + noise)", lambda: camera.sample_frame(camera.expected_image_e(path), rng))
        mu = timed("before: expected image, 2 substeps", lambda: before.expected_image_supersampled_e(path))
        timed("before: noisy frame from mu", lambda: before.sample_frame(mu, rng))
        timed("before: frame (2 substeps + noise)", lambda: before.sample_frame(before.expected_image_supersampled_e(path), rng))
    result = {k: np.array(v) * 1e3 for k, v in out.items()}
    ratio = np.median(result["before: frame (2 substeps + noise)"]) / np.median(result["after: frame (2 substeps + noise)"])
    result[f"ratio of the frame medians, before / after: {ratio:.1f}"] = np.array([ratio])
    return result


def baseline_peer(baseline, config: TrackerConfig, stacks, ref: str):
    """The baseline tracker (its own config defaults for the same camera) with its own z model from `stacks`."""
    bt, bc = baseline["tracker"], baseline["calibration"]
    if "sensor" in {f.name for f in dataclasses.fields(bt.TrackerConfig)}:  # a baseline whose camera is a SensorGeometry
        fields = {"sensor": config.sensor, "roi_px": config.roi_px}
    else:  # older: the camera's values as fields of their own
        fields = {k: getattr(config, k) for k in ("roi_px", "pixel_size_m", "bit_depth", "gain_e_per_adu", "offset_adu",
                                                   "read_noise_e", "saturation_adu")}
    bconfig = bt.TrackerConfig(**fields)
    model = bc.build_z_model(bt.Tracker(bconfig), CALIBRATION_Z_M, stacks, min_frames=min(10, min(len(s) for s in stacks)))
    return OursPeer(bt.Tracker(bconfig, model), f"before ({ref}) Tracker.track")


def run_roi(roi: int, args, magtrack, trackpy, rng, baseline=None) -> RoiResult:
    camera = BeadCamera(config=camera_config(roi_px=(roi, roi)))
    config = TrackerConfig(roi_px=(roi, roi))
    t0 = time.perf_counter()
    stacks = calibration_stacks(camera, args.calibration_frames, rng)
    tracker = Tracker(config, build_z_model(Tracker(config), CALIBRATION_Z_M, stacks, min_frames=10))
    result = RoiResult(roi, time.perf_counter() - t0)
    peers = [OursPeer(tracker)]
    if baseline is not None:
        peers.append(baseline_peer(baseline, config, stacks, args.baseline))
    if magtrack is not None:
        peers.append(MagtrackPeer(magtrack, camera, CALIBRATION_Z_M, stacks))
    if trackpy is not None:
        peers.append(TrackpyPeer(trackpy, camera))
    del stacks
    result.render_ms = time_renders(camera, args.render_frames, rng)

    # Static bead at each z: precision and latency (frames in the same order for every tracker, interleaved).
    extra = config.extra_variance_e2
    crb, frames_by_z = [], []
    for z in PRECISION_Z_M:
        position = np.array([*STATIC_XY_M, z])
        crb.append(cramer_rao_std(fisher_information(camera.expected_image_e, position, CRB_STEPS, extra)))
        frames_by_z.append(camera.sample_frames(camera.expected_image_e(position), args.frames, rng))
    result.crb_m = np.array(crb)
    for peer in peers:  # warm-up (first calls allocate, import lazily)
        peer.track(frames_by_z[0][0])
    peers[0].statuses.clear()
    times = {peer.name: [] for peer in peers}
    cpu = {peer.name: [] for peer in peers}
    estimates = {peer.name: np.full((len(PRECISION_Z_M), args.frames, 3), np.nan) for peer in peers}
    for i, frames in enumerate(frames_by_z):
        for j, frame in enumerate(frames):
            for peer in peers:
                c, t = time.thread_time(), time.perf_counter()
                estimates[peer.name][i, j] = peer.track(frame)
                times[peer.name].append(time.perf_counter() - t)
                cpu[peer.name].append(time.thread_time() - c)
    result.latency_ms = {k: np.array(v) * 1e3 for k, v in times.items()}
    result.cpu_ms = {k: np.array(v) * 1e3 for k, v in cpu.items()}
    result.static = estimates
    result.statuses["static"] = dict(peers[0].statuses)

    # Random positions: accuracy against the ground truth.
    peers[0].statuses.clear()
    truth = np.column_stack([rng.uniform(-1e-6, 1e-6, args.accuracy_frames), rng.uniform(-1e-6, 1e-6, args.accuracy_frames),
                             rng.uniform(-9e-6, 9e-6, args.accuracy_frames)])
    errors = {peer.name: [] for peer in peers}
    for position in truth:
        frame = camera.sample_frame(camera.expected_image_e(position), rng)
        for peer in peers:
            errors[peer.name].append(np.array(peer.track(frame)) - position)
    result.accuracy_error_m = {k: np.array(v) for k, v in errors.items()}
    result.statuses["accuracy"] = dict(peers[0].statuses)
    return result


# ---------------------------------------------------------------- report

def _p(values, q) -> float:
    values = np.asarray(values)
    return float(np.percentile(values, q)) if values.size else float("nan")


def _rms_nm(errors: np.ndarray) -> np.ndarray:
    """RMS over the frames with a finite estimate, nm per axis."""
    return np.array([np.sqrt(np.nanmean(errors[:, a] ** 2)) * 1e9 if np.isfinite(errors[:, a]).any() else np.nan for a in range(3)])


def _fmt(value: float, digits: int = 2) -> str:
    return "-" if not np.isfinite(value) else f"{value:.{digits}f}"


def report(results: list[RoiResult], args, notes: list[str], started: str, load_before) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # statistics of a peer that gives no z: NaN, shown as "-"
        _report(results, args, notes, started, load_before)


def _report(results: list[RoiResult], args, notes: list[str], started: str, load_before) -> None:
    print("## Tracker benchmark (`scripts/benchmark-tracker" + (" --peers" if args.peers else "") + "`)\n")
    print(f"- date: {started}")
    print(f"- machine: {os.cpu_count()} CPUs, {platform.processor() or platform.machine()}; load average before (1/5/15 min): "
          + " / ".join(f"{v:.2f}" for v in load_before))
    print(f"- Python {platform.python_version()}, numpy {np.__version__}, OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}")
    print(f"- ROIs {', '.join(str(r.roi) for r in results)} px; calibration {CALIBRATION_Z_M.size} z steps x {args.calibration_frames} "
          f"frames; {args.frames} static frames per z at {len(PRECISION_Z_M)} z; {args.accuracy_frames} frames at random positions "
          "(x, y within +-1 um, z within +-9 um)")
    for note in notes:
        print(f"- note: {note}")

    print("\n### Render time per frame (hexapole_sim BeadCamera, ms)\n")
    print("| ROI (px) | what | median | p99 |")
    print("| --- | --- | --- | --- |")
    for r in results:
        for label, ms in r.render_ms.items():
            if label.startswith("ratio"):
                print(f"| {r.roi} | {label} | | |")
            else:
                print(f"| {r.roi} | {label} | {np.median(ms):.2f} | {_p(ms, 99):.2f} |")

    print("\n### Tracker latency per single frame (Tracker.track, ms; static-bead frames at every z)\n")
    print("| ROI (px) | frames | median | p99 | median CPU time | statuses |")
    print("| --- | --- | --- | --- | --- | --- |")
    for r in results:
        ms = r.latency_ms[OursPeer.name]
        print(f"| {r.roi} | {ms.size} | {np.median(ms):.3f} | {_p(ms, 99):.3f} | {np.median(r.cpu_ms[OursPeer.name]):.3f} | "
              f"{r.statuses['static']} |")

    print("\n### Precision of a static bead over the Cramer-Rao bound (Tracker.track)\n")
    print(f"Bead at ({STATIC_XY_M[0]*1e9:.0f}, {STATIC_XY_M[1]*1e9:.0f}) nm; sample std of {args.frames} frames per z "
          f"(relative standard error {100 / np.sqrt(2 * args.frames):.0f} %) against the bound for x, y, z unknown.\n")
    print("| ROI (px) | z (um) | std x, y, z (nm) | CRB x, y, z (nm) | std / CRB x, y, z |")
    print("| --- | --- | --- | --- | --- |")
    for r in results:
        est = r.static[OursPeer.name]
        for i, z in enumerate(PRECISION_Z_M):
            std = np.nanstd(est[i], axis=0, ddof=1)
            crb = r.crb_m[i]
            print(f"| {r.roi} | {z*1e6:+.2f} | " + ", ".join(_fmt(v * 1e9) for v in std) + " | "
                  + ", ".join(_fmt(v * 1e9) for v in crb) + " | " + ", ".join(_fmt(v) for v in std / crb) + " |")
        ratio = np.nanstd(est, axis=1, ddof=1) / r.crb_m
        print(f"| {r.roi} | median over z | | | " + ", ".join(_fmt(v) for v in np.nanmedian(ratio, axis=0)) + " |")

    names = list(results[0].latency_ms)
    title = "Side by side: the same frames, interleaved" if len(names) > 1 else "Accuracy against the ground truth (Tracker.track)"
    print(f"\n### {title}\n")
    print("Latency: the static-bead frames above. Error: frames at random positions against the true position "
          "(RMS over the frames with an estimate). No x, y / no z: frames without that estimate (ours: any status "
          "but TRACKING). std / CRB: median over z of the static-bead ratios.\n")
    print("| ROI (px) | tracker | median (ms) | p99 (ms) | RMS error x, y (nm) | RMS error z (nm) | no x, y / no z (of frames) "
          "| std / CRB lateral, axial |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in results:
        for name in names:
            ms = r.latency_ms[name]
            errors = r.accuracy_error_m[name]
            rms = _rms_nm(errors)
            no_xy = int(np.sum(~np.all(np.isfinite(errors[:, :2]), axis=1)))
            no_z = int(np.sum(~np.isfinite(errors[:, 2])))
            ratio = np.nanmedian(np.nanstd(r.static[name], axis=1, ddof=1) / r.crb_m, axis=0)
            print(f"| {r.roi} | {name} | {np.median(ms):.3f} | {_p(ms, 99):.3f} | {_fmt(rms[0])}, {_fmt(rms[1])} | {_fmt(rms[2])} "
                  f"| {no_xy} / {no_z} (of {len(errors)}) | {_fmt(np.mean(ratio[:2]))}, {_fmt(ratio[2])} |")
    print("\nOur statuses on the frames at random positions: "
          + "; ".join(f"{r.roi} px {r.statuses['accuracy']}" for r in results) + ".")
    print("\nCalibration (render + track, our z model" + (" and magtrack's table" if len(names) > 1 else "") + "): "
          + ", ".join(f"{r.roi} px {r.calibration_s:.1f} s" for r in results) + ".")


def main(argv=None) -> None:
    args = parse_args(argv)
    started = f"{datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC"
    load_before = os.getloadavg()
    magtrack = trackpy = None
    notes = []
    if args.peers:
        magtrack, trackpy, notes = ensure_peers()
    baseline, note = load_baseline(args.baseline)
    if note:
        notes.append(note)
    rng = np.random.default_rng(args.seed)
    results = []
    for roi in args.rois:
        print(f"[benchmark] ROI {roi} px ...", file=sys.stderr)
        results.append(run_roi(roi, args, magtrack, trackpy, rng, baseline))
    report(results, args, notes, started, load_before)
    if baseline is not None:
        before_after(results)
    if not args.no_imperfections:
        imperfection_tables(args, baseline, magtrack, trackpy, rng)


def before_after(results: list[RoiResult]) -> None:
    names = list(results[0].latency_ms)
    before = next(n for n in names if n.startswith("before"))
    print("\n### Before and after (Tracker.track, the same frames, interleaved)\n")
    print("| ROI (px) | before median (ms) | after median (ms) | after / before | CPU time before / after (ms) | "
          "std / CRB before (x, y, z) | after (x, y, z) | largest position difference x, y, z (nm) | frames with a position from one only |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in results:
        b, a = np.median(r.latency_ms[before]), np.median(r.latency_ms[OursPeer.name])
        cpu = f"{np.median(r.cpu_ms[before]):.3f} / {np.median(r.cpu_ms[OursPeer.name]):.3f}"
        ratio = {n: np.nanmedian(np.nanstd(r.static[n], axis=1, ddof=1) / r.crb_m, axis=0) for n in (before, OursPeer.name)}
        # the same frames (static and at random positions): how far the two trackers' positions are apart
        ours = np.concatenate([r.static[OursPeer.name].reshape(-1, 3), r.accuracy_error_m[OursPeer.name]])
        theirs = np.concatenate([r.static[before].reshape(-1, 3), r.accuracy_error_m[before]])
        both = np.isfinite(ours) & np.isfinite(theirs)
        largest = [f"{np.max(np.abs(ours - theirs)[both[:, i], i]) * 1e9:.1e}" if both[:, i].any() else "-" for i in range(3)]
        one_only = int(np.count_nonzero(np.any(np.isfinite(ours) != np.isfinite(theirs), axis=1)))
        print(f"| {r.roi} | {b:.3f} | {a:.3f} | {a / b:.2f} | {cpu} | " + ", ".join(_fmt(v) for v in ratio[before]) + " | "
              + ", ".join(_fmt(v) for v in ratio[OursPeer.name]) + f" | {', '.join(largest)} | {one_only} of {len(ours)} |")


def imperfection_tables(args, baseline, magtrack, trackpy, rng) -> None:
    """Per imperfection at its documented strength: calibrate, then frames at random positions (x, y +-1 um, z +-9 um)."""


    print("\n### Per imperfection (hexapole_sim.microscope_imperfections, documented strengths)\n")
    print(f"Calibration {CALIBRATION_Z_M.size} z steps x {args.calibration_frames} frames (4 positions within +-1 um: the flat "
          "field; the peers calibrate on the same frames); "
          f"{args.imperfection_frames} frames at random positions (x, y within +-1 um, z within +-9 um). RMS over the frames "
          "each tracker gives a value for; a failed calibration is reported as such.\n")
    print("| imperfection | tracker | statuses | RMS error x, y (nm) | RMS error z (nm) |")
    print("| --- | --- | --- | --- | --- |")
    for name in DOCUMENTED:
        print(f"[benchmark] imperfection {name} ...", file=sys.stderr)
        scene = documented_scene(name)
        config = tracker_config_for(scene.camera_config)
        # the bead stepped laterally within +-1 um, as in tests/tracker/test_foreign_images.py: the calibration measures the flat field
        stacks = [np.array(f) for f in scene.calibration_stacks(CALIBRATION_Z_M, 4, args.calibration_frames // 4, rng, wander_m=1e-6)]
        peers = []
        try:
            model = build_z_model(Tracker(config), CALIBRATION_Z_M, stacks, min_frames=min(10, args.calibration_frames - 2))
            peers += [OursPeer(Tracker(config, model)),
                      OursPeer(Tracker(dc.replace(config, weight_by_calibrated_spread=True), model), "hexapole, weight_by_calibrated_spread")]
        except ValueError as error:
            print(f"| {name} | hexapole Tracker.track | calibration failed: {error} | - | - |")
        if baseline is not None:
            try:
                peers.append(baseline_peer(baseline, config, stacks, args.baseline))
            except ValueError as error:
                print(f"| {name} | before ({args.baseline}) | calibration failed: {str(error)[:120]} | - | - |")
        camera = BeadCamera(config=camera_config(roi_px=tuple(scene.camera_config.roi_px), pixel_size_m=scene.camera_config.pixel_size_m))
        if magtrack is not None:
            peers.append(MagtrackPeer(magtrack, camera, CALIBRATION_Z_M, stacks))
        if trackpy is not None:
            peers.append(TrackpyPeer(trackpy, camera))
        del stacks
        errors = {p.name: [] for p in peers}
        for _ in range(args.imperfection_frames):
            truth = np.array([rng.uniform(-1e-6, 1e-6), rng.uniform(-1e-6, 1e-6), rng.uniform(-9e-6, 9e-6)])
            frame = scene.sample_frame(scene.expected_image_e(truth), rng)
            for peer in peers:
                errors[peer.name].append(np.array(peer.track(frame)) - truth)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            for peer in peers:
                rms = _rms_nm(np.array(errors[peer.name]))
                statuses = getattr(peer, "statuses", None) or "-"
                print(f"| {name} | {peer.name} | {statuses} | {_fmt(rms[0])}, {_fmt(rms[1])} | {_fmt(rms[2])} |")
