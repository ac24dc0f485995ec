"""A recorded run as arrays: read from its rosbag2 bag (graph_session's run folder, or any bag scripts/record wrote).

No rclpy: messages are decoded with rosbags (hexapole_bag.bag_reader). Times
are the messages' header stamps in seconds (simulated time in lock-step),
positions in metres, currents in amperes, forces in newtons. An analysis
that needs a topic the bag lacks gets MissingTopics naming them.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hexapole_bag.bag_reader import decode_messages, open_info
from hexapole_common.parameters_file import node_parameters
from hexapole_common.ros_conventions import (
    TOPIC_APPLIED, TOPIC_BEAD_POSITION, TOPIC_CONTROLLER_STATUS, TOPIC_TRUE_POSITION,
)


class MissingTopics(ValueError):
    def __init__(self, path: Path, missing: list[str], present: list[str]) -> None:
        super().__init__(f"{path}: the analysis needs {', '.join(missing)}, which the bag does not have "
                         f"(it has: {', '.join(present) or 'no topics'})")
        self.missing = missing


@dataclass
class Series:
    """One topic's samples: time_s (N,) and named arrays (N, ...)."""

    time_s: np.ndarray
    values: dict[str, np.ndarray] = field(default_factory=dict)

    def __getitem__(self, key: str) -> np.ndarray:
        return self.values[key]

    def __len__(self) -> int:
        return len(self.time_s)


@dataclass
class RunData:
    path: Path
    series: dict[str, Series]
    run: dict  # run.json of a graph_session run ({} for another bag)
    params_file: Path | None

    @property
    def positions(self) -> Series:
        return self.series[TOPIC_BEAD_POSITION]

    @property
    def status(self) -> Series:
        return self.series[TOPIC_CONTROLLER_STATUS]

    @property
    def truth(self) -> Series:
        return self.series[TOPIC_TRUE_POSITION]

    @property
    def applied(self) -> Series:
        return self.series[TOPIC_APPLIED]

    def parameters(self, node: str, defaults: dict) -> dict:
        """The parameters a node started with (the run's graph.yaml, else the defaults)."""
        return node_parameters(self.params_file, node, defaults) if self.params_file else dict(defaults)


def _xyz(p) -> list[float]:
    return [p.x, p.y, p.z]


def _stamp(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


EXTRACT = {
    TOPIC_BEAD_POSITION: lambda m: {"position_m": _xyz(m.position), "status": m.status},
    TOPIC_TRUE_POSITION: lambda m: {"position_m": _xyz(m.point)},
    TOPIC_CONTROLLER_STATUS: lambda m: {
        "mode": m.mode, "gain_n_per_m": m.gain_n_per_m, "reference_m": _xyz(m.setpoint_m), "error_m": _xyz(m.error_m),
        "desired_force_n": _xyz(m.desired_force_n), "applied_force_n": _xyz(m.applied_force_n),
        "force_scale": m.force_scale, "saturated": m.saturated,
    },
    TOPIC_APPLIED: lambda m: {"currents_a": list(m.currents_a), "safe_state": m.safe_state},
}


def bag_folder(path: str | Path) -> Path:
    """The bag inside a run folder, or the path itself when it is a bag."""
    path = Path(path)
    return path / "bag" if (path / "bag" / "metadata.yaml").exists() or (path / "run.json").exists() else path


def load_run(path: str | Path, needed: tuple[str, ...] = (TOPIC_BEAD_POSITION, TOPIC_CONTROLLER_STATUS)) -> RunData:
    """Read a run folder or a bag; MissingTopics when a topic in `needed` is absent or empty."""
    path = Path(path)
    bag = bag_folder(path)
    info = open_info(bag)
    present = sorted(t for t, topic in info.topics.items() if topic.count)
    missing = [t for t in needed if t not in present]
    if missing:
        raise MissingTopics(bag, missing, present)
    wanted = [t for t in EXTRACT if t in present]
    rows: dict[str, list] = {t: [] for t in wanted}
    times: dict[str, list] = {t: [] for t in wanted}
    messages, _ = decode_messages(bag, wanted)
    for topic, _, _, msg in messages:
        times[topic].append(_stamp(msg))
        rows[topic].append(EXTRACT[topic](msg))
    series = {}
    for topic in wanted:
        order = np.argsort(np.asarray(times[topic]), kind="stable")
        keys = rows[topic][0].keys() if rows[topic] else ()
        series[topic] = Series(np.asarray(times[topic])[order], {k: np.asarray([r[k] for r in rows[topic]])[order] for k in keys})
    run_json = path / "run.json"
    run = json.loads(run_json.read_text()) if run_json.exists() else {}
    params = path / "graph.yaml"
    return RunData(bag, series, run, params if params.exists() else None)


def segments(values: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) index ranges of runs of equal consecutive values (rows compared whole)."""
    values = np.asarray(values)
    if len(values) == 0:
        return []
    flat = values.reshape(len(values), -1)
    change = np.flatnonzero(np.any(flat[1:] != flat[:-1], axis=1)) + 1
    bounds = np.concatenate([[0], change, [len(values)]])
    return list(zip(bounds[:-1].tolist(), bounds[1:].tolist()))


def measured_by_tick(run: RunData) -> np.ndarray:
    """For each controller tick (ControllerStatus row): the measured position it answered, metres (reference - error)."""
    return run.status["reference_m"] - run.status["error_m"]
