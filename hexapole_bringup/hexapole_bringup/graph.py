"""Start the simulated node graph as separate processes, one per node, and stop it cleanly.

Launch files are not available with the PyPI ROS stack, so this is the
launcher. Each node runs as `python -m <module> --ros-args --params-file F`;
in lock-step every node but the simulator and the tracker gets use_sim_time (and the
tracker image_reliability 'reliable': no frame lost to discovery). Children die
with the launcher (Linux parent-death signal), so Ctrl-C or a crash leaves
no orphans.
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import yaml
from ament_index_python.packages import get_package_share_directory
import argparse
from hexapole_common.node_runner import EXECUTORS
from hexapole_common.realtime_scheduling import RealtimeOptions
from hexapole_common.ros_conventions import COIL_OUTPUT_NODE_NAME, CONTROLLER_NODE_NAME, SIMULATOR_NODE_NAME
from hexapole_common.sensor_geometry import SensorGeometry, sensor_from_parameters
from hexapole_tracker.tracker_geometry import measurable_limits
from hexapole_sim.simulator_parameters import CAMERA_PREFIX, SENSOR_DEFAULTS

SIMULATOR = SIMULATOR_NODE_NAME
PARAMS_PACKAGE = "hexapole_bringup"  # installs config/graph.yaml as share/hexapole_bringup/config/graph.yaml


def graph_params_file() -> Path:
    """The graph's parameters file (only the overrides of the nodes' declared defaults), found through the ament index."""
    return Path(get_package_share_directory(PARAMS_PACKAGE)) / "config" / "graph.yaml"


CONTROLLER = CONTROLLER_NODE_NAME
COIL_OUTPUT = COIL_OUTPUT_NODE_NAME
NODE_MODULES = {
    SIMULATOR: "hexapole_sim.simulator_node",
    CONTROLLER: "hexapole_control.controller_node",
    COIL_OUTPUT: "hexapole_control.coil_output_node",
}
"""The default graph (the simulator's position backend)."""
TRACKER = "hexapole_tracker"
TRACKER_MODULE = "hexapole_tracker.tracker_node"
"""Added by Graph(with_tracker=True), which also switches the simulator to its camera backend."""
CAMERA = "hexapole_camera"
CAMERA_MODULE = "hexapole_camera.camera_node"
"""A real image source (camera or file) instead of the simulator: name it in `nodes`, e.g. (CAMERA, CONTROLLER, COIL_OUTPUT)
with with_tracker=True, its parameters (backend, path, ...) in the params file or overrides."""
OWN_TIME_NODES = (SIMULATOR, TRACKER)
"""No use_sim_time in lock-step: the simulator owns /clock; the tracker copies each image's stamp to its position and
runs its timers on the steady clock, so /clock would only cost it one more event per frame."""
NODE_ENV = {TRACKER: {"OPENBLAS_NUM_THREADS": "1"}}  # BLAS threads double the tracker core's CPU time
REALTIME_ENV, EXECUTOR_ENV = "HEXAPOLE_REALTIME", "HEXAPOLE_EXECUTOR"  # read by hexapole_common.node_runner


def _die_with_parent() -> None:
    """In the child before exec: receive SIGTERM when the launcher dies (prctl PR_SET_PDEATHSIG)."""
    ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)


@dataclass
class NodeProcess:
    name: str
    command: list[str]
    log_path: Path
    process: subprocess.Popen | None = None
    env: dict | None = None  # added to the launcher's environment


def _file_parameters(params_file: Path, node: str) -> dict:
    """A node's parameters in a --params-file YAML (empty when it has none)."""
    sections = yaml.safe_load(params_file.read_text()) or {}
    return dict((sections.get(node) or {}).get("ros__parameters") or {})


def _file_parameter(params_file: Path, node: str, name: str):
    """One parameter of a node in a --params-file YAML, or None."""
    return _file_parameters(params_file, node).get(name)


def measurable_setpoint_limits(z_model_file: str | None, sensor=None) -> dict[str, str]:
    """The controller's field_of_view_half_width_m and z_range_m for the camera's sensor (default SensorGeometry()) and
    this z model, as -p values (a z model that cannot be read sets no z limit here: the tracker node refuses it at
    start with the reason)."""

    sensor = sensor or SensorGeometry()
    try:
        lateral, z_range = measurable_limits(sensor, z_model_file)
    except (OSError, ValueError):
        lateral, z_range = measurable_limits(sensor, None)
    return {"field_of_view_half_width_m": f"[{lateral[0]!r}, {lateral[1]!r}]", "z_range_m": f"[{z_range[0]!r}, {z_range[1]!r}]"}


class Graph:
    """The simulator, controller and coil-output nodes (and with_tracker: the tracker) as child processes.

    with_tracker: the simulator publishes camera images (measurement_backend
    'camera') and the tracker node turns them into bead positions; the z model
    comes from the tracker's z_model_file parameter (params file or overrides).
    realtime: hexapole_common.realtime_scheduling.RealtimeOptions for every node (a node the system refuses
    them exits with the reason, exit code 3); executor: 'events' or 'single' (node_runner.make_executor; None: its default, events).
    """

    def __init__(self, params_file: str | Path, log_dir: str | Path, time_mode: str = "lockstep",
                 overrides: dict[str, dict[str, str]] | None = None, nodes=tuple(NODE_MODULES), with_tracker: bool = False,
                 realtime=None, executor: str | None = None) -> None:
        self.params_file = Path(params_file).resolve()
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.time_mode = time_mode
        self.nodes: dict[str, NodeProcess] = {}
        modules = {**NODE_MODULES, CAMERA: CAMERA_MODULE, **({TRACKER: TRACKER_MODULE} if with_tracker else {})}
        nodes = tuple(nodes) + ((TRACKER,) if with_tracker and TRACKER not in nodes else ())
        for name in nodes:
            extra = {"use_sim_time": "true" if (time_mode == "lockstep" and name not in OWN_TIME_NODES) else "false"}
            if name == SIMULATOR:
                extra["time_mode"] = time_mode
                if with_tracker:
                    extra["measurement_backend"] = "camera"
            if name == TRACKER and time_mode == "lockstep":  # the loop waits for every frame's answer: none may be lost to discovery
                extra["image_reliability"] = "reliable"
            if name == CONTROLLER and with_tracker:  # refuse setpoints the camera or the z model cannot measure
                z_model_file = (overrides or {}).get(TRACKER, {}).get("z_model_file")
                z_model_file = z_model_file or _file_parameter(self.params_file, TRACKER, "z_model_file")
                extra.update(measurable_setpoint_limits(z_model_file, self._camera_sensor((overrides or {}).get(SIMULATOR, {}))))
            extra.update((overrides or {}).get(name, {}))
            command = [sys.executable, "-m", modules[name], "--ros-args", "--params-file", str(self.params_file)]
            for key, value in extra.items():
                command += ["-p", f"{key}:={value}"]
            env = dict(NODE_ENV.get(name, {}))
            if realtime is not None and realtime.any:
                env[REALTIME_ENV] = realtime.to_env()
            if executor:
                env[EXECUTOR_ENV] = executor
            self.nodes[name] = NodeProcess(name, command, self.log_dir / f"{name}.log", env=env)

    def _camera_sensor(self, simulator_overrides: dict):
        """The simulated camera's SensorGeometry: its camera_* defaults, the params file's simulator section, the overrides."""


        values = {**SENSOR_DEFAULTS, **_file_parameters(self.params_file, SIMULATOR), **simulator_overrides}
        values = {k: (yaml.safe_load(v) if isinstance(v, str) else v) for k, v in values.items() if k in SENSOR_DEFAULTS}
        return sensor_from_parameters(values, CAMERA_PREFIX)

    def start(self, name: str | None = None) -> None:
        """Start every node, or one (again, after it was killed)."""
        for node in ([self.nodes[name]] if name else self.nodes.values()):
            log = open(node.log_path, "ab")
            env = dict(os.environ, **node.env) if node.env else None
            node.process = subprocess.Popen(node.command, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env,
                                            preexec_fn=_die_with_parent, start_new_session=True)
            log.close()

    def kill(self, name: str, sig: int = signal.SIGKILL) -> None:
        """Send a signal to one node's process group (SIGKILL: a crash, as fault injection)."""
        process = self.nodes[name].process
        if process is not None and process.poll() is None:
            os.killpg(process.pid, sig)
            process.wait(timeout=10)

    def log_tails(self, lines: int = 8, width: int = 300) -> str:
        """The last `lines` lines of every node's log (each cut to `width` characters), for a failure message."""
        parts, running = [], self.running()
        for name, node in self.nodes.items():
            try:
                text = node.log_path.read_text(errors="replace").splitlines()[-lines:]
            except OSError as error:
                text = [f"(no log: {error})"]
            parts.append(f"--- {name} ({'running' if running[name] else 'not running'})\n" + "\n".join(t[:width] for t in text))
        return "\n".join(parts)

    def running(self) -> dict[str, bool]:
        return {n: (p.process is not None and p.process.poll() is None) for n, p in self.nodes.items()}

    def stop(self, timeout_s: float = 5.0, last: tuple[str, ...] = ()) -> dict[str, int | None]:
        """SIGINT to all, then SIGTERM, then SIGKILL for any still alive; returns exit codes.

        Nodes named in `last` (a recorder) are stopped only after all others have exited, so they hear everything
        the others publish on their way out (the coil output's final zero-current message)."""
        for group in ([n for n in self.nodes if n not in last], [n for n in self.nodes if n in last]):
            self._stop_group(group, timeout_s)
        return {n: (p.process.returncode if p.process else None) for n, p in self.nodes.items()}

    def _stop_group(self, names: list[str], timeout_s: float) -> None:
        for sig, wait in ((signal.SIGINT, timeout_s), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0)):
            alive = [self.nodes[n].process for n in names if self.nodes[n].process is not None and self.nodes[n].process.poll() is None]
            if not alive:
                break
            for process in alive:
                try:
                    os.killpg(process.pid, sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + wait
            for process in alive:
                try:
                    process.wait(timeout=max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass

    def __enter__(self) -> "Graph":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def add_realtime_arguments(parser, several_executors: bool = False) -> None:
    """The launcher's real-time options (scripts/run-graph, scripts/benchmark-loop); several_executors: --executor takes a
    comma-separated list (the benchmark runs each)."""
    parser.add_argument("--fifo-priority", type=int, default=0, help="run every node SCHED_FIFO at this priority, 1..99 (default 0: normal)")
    parser.add_argument("--lock-memory", action="store_true", help="mlockall in every node (no page faults in a tick)")
    parser.add_argument("--cpus", type=lambda text: tuple(int(c) for c in text.split(",")), default=(),
                        help="pin every node to these CPUs, e.g. 1 or 0,1 (default: any)")
    parser.add_argument("--freeze-gc", action="store_true", help="gc.freeze after start-up, collection only between ticks")
    if several_executors:
        parser.add_argument("--executor", type=executor_list, default=None, metavar="events|single[,...]",
                            help="rclpy executor(s) of the nodes, comma-separated, each its own run in this invocation "
                                 "(e.g. single,events: before and after; default: the nodes' default, events)")
    else:
        parser.add_argument("--executor", choices=tuple(EXECUTORS), default=None,
                            help="rclpy executor of the nodes: events (EventsExecutor, the default) or single (SingleThreadedExecutor)")


def executor_list(text: str) -> list[str]:
    """A comma-separated list of executor names (node_runner.EXECUTORS), for argparse."""
    names = [name.strip() for name in text.split(",") if name.strip()]
    unknown = [name for name in names if name not in EXECUTORS]
    if not names or unknown:
        raise argparse.ArgumentTypeError(f"{text!r}: use one or more of {', '.join(EXECUTORS)}, comma-separated")
    return names


def realtime_options(args):
    """The options parsed by add_realtime_arguments."""
    return RealtimeOptions(args.fifo_priority, args.lock_memory, tuple(args.cpus), args.freeze_gc)


def ctrl_c_interrupts() -> None:
    """Ctrl-C (SIGINT) raises KeyboardInterrupt in this process even if it was started with SIGINT ignored: a shell
    without job control starts background commands so (`cmd &` in a script), and Python then keeps it ignored."""
    signal.signal(signal.SIGINT, signal.default_int_handler)


def main(argv=None) -> int:
    """`scripts/run-graph`: start the graph, wait for Ctrl-C, stop it."""

    parser = argparse.ArgumentParser(description="Start the hexapole simulated graph (simulator, controller, coil output), one process per node.")
    parser.add_argument("--params", default=str(graph_params_file()), help="ROS 2 params YAML (default: hexapole_bringup's config/graph.yaml)")
    parser.add_argument("--time-mode", choices=("lockstep", "realtime"), default="realtime", help="realtime: 200 Hz wall clock (default); lockstep: /clock from the simulator")
    parser.add_argument("--log-dir", default="log/graph", help="one log file per node (default: log/graph)")
    parser.add_argument("--camera", metavar="Z_MODEL", help="camera backend and tracker node, with this z model (scripts/calibrate-z)")
    add_realtime_arguments(parser)
    args = parser.parse_args(argv)
    overrides = {TRACKER: {"z_model_file": str(Path(args.camera).resolve())}} if args.camera else None
    graph = Graph(args.params, args.log_dir, time_mode=args.time_mode, overrides=overrides, with_tracker=bool(args.camera),
                  realtime=realtime_options(args), executor=args.executor)
    stop = {"now": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.update(now=True))
    ctrl_c_interrupts()
    graph.start()
    print(f"graph running ({args.time_mode}); logs in {args.log_dir}; Ctrl-C stops it", flush=True)
    try:
        while not stop["now"]:
            dead = [name for name, alive in graph.running().items() if not alive]
            if dead:
                print(f"node(s) exited: {', '.join(dead)} (see {args.log_dir}); stopping the graph", flush=True)
                break
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    codes = graph.stop()
    print("stopped: " + ", ".join(f"{n} exit {c}" for n, c in codes.items()), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
