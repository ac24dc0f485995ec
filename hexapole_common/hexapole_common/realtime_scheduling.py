"""Real-time scheduling of a loop process: SCHED_FIFO, locked memory, CPU affinity, the garbage collector out of the tick.

Pure (no rclpy). The launcher (graph.py, `scripts/run-graph --fifo-priority 80 --lock-memory --freeze-gc`)
passes the options to each loop node through the environment variable HEXAPOLE_REALTIME (`RealtimeOptions.to_env`);
node_runner applies them in the node's own process after the node is built (memory locks do not survive exec):

- SCHED_FIFO at `fifo_priority` (1..99; os.sched_setscheduler on every thread): the process runs before every normal-priority
  process that is ready, so busy neighbours cannot delay a tick (needs root, CAP_SYS_NICE or an rtprio limit,
  `ulimit -r`, at least the priority);
- mlockall(MCL_CURRENT | MCL_FUTURE) through libc: no page fault in a tick (needs CAP_IPC_LOCK or a large
  enough `ulimit -l`);
- CPU affinity (os.sched_setaffinity, every thread) to `cpus`;
- the garbage collector: after start-up gc.collect() and gc.freeze() (every object so far is left out of
  collections), then gc.disable(); the node runner collects the youngest generation between ticks
  (`collect_between_ticks`), never inside a callback.

When the process may not use an option, `apply` raises `SchedulingRefused` with what was refused, why (the
errno text) and what would permit it: a node then exits with that message rather than run without the
guarantee it was asked for.
"""

from __future__ import annotations

import ctypes
import errno
import gc
import os
from dataclasses import dataclass

ENV_VARIABLE = "HEXAPOLE_REALTIME"
MCL_CURRENT, MCL_FUTURE = 1, 2


class SchedulingRefused(RuntimeError):
    """The operating system refused a real-time option (message: what, why and what would permit it)."""


@dataclass(frozen=True)
class RealtimeOptions:
    fifo_priority: int = 0  # 0: normal scheduling (SCHED_OTHER)
    lock_memory: bool = False
    cpus: tuple[int, ...] = ()  # empty: any CPU
    freeze_gc: bool = False

    @property
    def any(self) -> bool:
        return bool(self.fifo_priority or self.lock_memory or self.cpus or self.freeze_gc)

    def to_env(self) -> str:
        return ";".join([f"fifo={self.fifo_priority}", f"mlock={int(self.lock_memory)}",
                         f"cpus={','.join(str(c) for c in self.cpus)}", f"gc={int(self.freeze_gc)}"])

    @classmethod
    def from_env(cls, text: str | None) -> "RealtimeOptions":
        if not text:
            return cls()
        fields = dict(item.split("=", 1) for item in text.split(";") if item)
        cpus = tuple(int(c) for c in fields.get("cpus", "").split(",") if c)
        return cls(int(fields.get("fifo", 0)), fields.get("mlock", "0") == "1", cpus, fields.get("gc", "0") == "1")


def _refused(what: str, error_number: int, remedy: str) -> SchedulingRefused:
    return SchedulingRefused(f"real-time option refused: {what}: {os.strerror(error_number)} (errno {errno.errorcode.get(error_number, error_number)}); "
                             f"{remedy}")


def threads_of(pid: int = 0) -> list[int]:
    """The thread ids of process `pid` (0: this one), from /proc/PID/task; the process id itself first."""
    pid = pid or os.getpid()
    try:
        tids = sorted(int(t) for t in os.listdir(f"/proc/{pid}/task"))
    except OSError:  # no procfs: the process's main thread only
        return [pid]
    return [pid] + [t for t in tids if t != pid]


def _each_thread(pid: int, call) -> int:
    """call(tid) for every thread of `pid` now (a thread that ended meanwhile is skipped); the number of threads done.
    Linux's sched_setscheduler and sched_setaffinity act on one thread: the threads that DDS and rclpy started while
    the node was built (the receive threads that deliver every message) would otherwise keep the normal policy."""
    done = 0
    for tid in threads_of(pid):
        try:
            call(tid)
        except ProcessLookupError:
            continue
        done += 1
    return done


def apply(options: RealtimeOptions, pid: int = 0) -> list[str]:
    """Apply the options to every thread of process `pid` (0: this one; memory locking and the collector only to this
    one); threads started later inherit them from their creator. Returns what was applied, one line each; raises
    SchedulingRefused."""
    done = []
    pid = pid or os.getpid()
    if options.cpus:
        try:
            threads = _each_thread(pid, lambda tid: os.sched_setaffinity(tid, set(options.cpus)))
        except OSError as error:
            raise _refused(f"CPU affinity {sorted(options.cpus)}", error.errno, f"use CPUs of {sorted(os.sched_getaffinity(pid))}") from error
        done.append(f"CPU affinity {sorted(os.sched_getaffinity(pid))} ({threads} threads)")
    if options.fifo_priority:
        low, high = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
        if not low <= options.fifo_priority <= high:
            raise _refused(f"SCHED_FIFO priority {options.fifo_priority}", errno.EINVAL, f"use a priority in {low} .. {high}")
        try:
            threads = _each_thread(pid, lambda tid: os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(options.fifo_priority)))
        except OSError as error:
            raise _refused(f"SCHED_FIFO priority {options.fifo_priority}", error.errno,
                           "run as root, grant CAP_SYS_NICE (setcap cap_sys_nice+ep on the Python binary) or raise the rtprio "
                           "limit (ulimit -r, /etc/security/limits.conf)") from error
        done.append(f"SCHED_FIFO priority {os.sched_getparam(pid).sched_priority} ({threads} threads)")
    if options.lock_memory:
        if pid not in (0, os.getpid()):
            raise SchedulingRefused("real-time option refused: memory can only be locked by the process itself")
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
            raise _refused("mlockall(MCL_CURRENT | MCL_FUTURE)", ctypes.get_errno(),
                           "run as root, grant CAP_IPC_LOCK or raise the locked-memory limit (ulimit -l)")
        done.append("memory locked (mlockall current and future)")
    if options.freeze_gc:
        gc.collect()
        gc.freeze()
        gc.disable()
        done.append(f"garbage collector: {gc.get_freeze_count()} objects frozen, automatic collection off, collected between ticks")
    return done


def restore_normal(pid: int = 0) -> int:
    """Every thread of process `pid` (0: this one) back to normal scheduling (SCHED_OTHER) on every CPU the process may
    use; the number of threads."""
    pid = pid or os.getpid()
    cpus = os.sched_getaffinity(pid) | set(range(os.cpu_count() or 1))
    def normal(tid: int) -> None:
        os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
        try:
            os.sched_setaffinity(tid, cpus)
        except OSError:  # a CPU this process may not use (a cpuset): keep what it has
            pass
    return _each_thread(pid, normal)


YOUNG_OBJECTS_BEFORE_COLLECTION = 700  # Python's default threshold of generation 0


def fifo_permitted() -> bool:
    """Whether this process may use SCHED_FIFO: a forked child tries priority 1 and exits with the answer
    (so this process keeps its own scheduling)."""
    try:
        pid = os.fork()
    except OSError:
        return False
    if pid == 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
            os._exit(0)
        except OSError:
            os._exit(1)
    return os.waitpid(pid, 0)[1] == 0


def collect_between_ticks(options: RealtimeOptions) -> None:
    """With freeze_gc: collect the youngest generation once it holds as many objects as Python would let it
    (called by the node runner between callbacks, so never inside a tick)."""
    if options.freeze_gc and gc.get_count()[0] >= YOUNG_OBJECTS_BEFORE_COLLECTION:
        gc.collect(0)
