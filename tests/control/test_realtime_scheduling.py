"""Real-time options of a loop process: applied when permitted (read back), refused with a clear message when not.

Each case runs in a child process, so this test process keeps its own scheduling."""

import os
import subprocess
import sys

import pytest

from hexapole_common.realtime_scheduling import RealtimeOptions, fifo_permitted

CHILD = """
import gc, os, sys, threading
from hexapole_common.realtime_scheduling import RealtimeOptions, SchedulingRefused, apply
options = RealtimeOptions.from_env(sys.argv[1])
started, release = threading.Event(), threading.Event()
def earlier():  # a thread started before apply, as DDS starts its receive threads while a node is built
    started.set()
    release.wait()
thread = threading.Thread(target=earlier)
thread.start()
started.wait()
try:
    apply(options)
except SchedulingRefused as error:
    print("REFUSED", error)
    sys.exit(3)
finally:
    release.set()
print("POLICY", os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
print("THREAD_POLICY", os.sched_getscheduler(thread.native_id), os.sched_getparam(thread.native_id).sched_priority)
print("CPUS", sorted(os.sched_getaffinity(0)))
print("THREAD_CPUS", sorted(os.sched_getaffinity(thread.native_id)))
thread.join()
print("GC", int(gc.isenabled()), gc.get_freeze_count())
print("LOCKED", next((l.split()[1] for l in open("/proc/self/status") if l.startswith("VmLck")), "?"))
"""


def run_child(options: RealtimeOptions, *prefix: str) -> subprocess.CompletedProcess:
    return subprocess.run([*prefix, sys.executable, "-c", CHILD, options.to_env()], capture_output=True, text=True, timeout=60)



def test_options_round_trip_through_the_environment():
    options = RealtimeOptions(80, True, (1,), True)
    assert RealtimeOptions.from_env(options.to_env()) == options
    assert not RealtimeOptions.from_env("").any


@pytest.mark.skipif(not fifo_permitted(), reason="this process may not use SCHED_FIFO: the refusal test below covers it")
def test_applied_when_fifo_permitted():
    cpu = min(os.sched_getaffinity(0))
    result = run_child(RealtimeOptions(10, True, (cpu,), True))
    assert result.returncode == 0, result.stdout + result.stderr
    lines = dict(line.split(" ", 1) for line in result.stdout.splitlines())
    assert lines["POLICY"] == f"{os.SCHED_FIFO} 10"
    assert lines["THREAD_POLICY"] == f"{os.SCHED_FIFO} 10"  # every thread, not only the one that called apply
    assert lines["CPUS"] == f"[{cpu}]"
    assert lines["THREAD_CPUS"] == f"[{cpu}]"
    gc_enabled, frozen = lines["GC"].split()
    assert gc_enabled == "0" and int(frozen) > 0
    assert int(lines["LOCKED"]) > 0  # kB locked


def test_refused_with_a_clear_message():
    """When SCHED_FIFO is not permitted (or, where it is, with a priority out of range) the child says what and why."""
    if fifo_permitted():
        result = run_child(RealtimeOptions(100))  # out of 1..99 whatever the permissions
        assert result.returncode == 3
        assert "SCHED_FIFO priority 100" in result.stdout and "use a priority in 1 .. 99" in result.stdout
    else:
        result = run_child(RealtimeOptions(10))
        assert result.returncode == 3
        assert "SCHED_FIFO priority 10" in result.stdout and "CAP_SYS_NICE" in result.stdout


def test_refused_cpu_affinity_names_the_cpus_there_are():
    result = run_child(RealtimeOptions(cpus=(4096,)))
    assert result.returncode == 3 and "CPU affinity [4096]" in result.stdout and "use CPUs of" in result.stdout


RESTORE_CHILD = """
import os, threading
from hexapole_common.realtime_scheduling import RealtimeOptions, apply, restore_normal
cpu = min(os.sched_getaffinity(0))
apply(RealtimeOptions(10, cpus=(cpu,)))
release = threading.Event()
thread = threading.Thread(target=release.wait)  # started at SCHED_FIFO 10 on one CPU: inherits them
thread.start()
print("BEFORE", os.sched_getscheduler(thread.native_id), len(os.sched_getaffinity(thread.native_id)))
print("THREADS", restore_normal())
print("AFTER", os.sched_getscheduler(0), os.sched_getscheduler(thread.native_id), len(os.sched_getaffinity(0)), len(os.sched_getaffinity(thread.native_id)))
release.set()
thread.join()
"""


@pytest.mark.skipif(not fifo_permitted(), reason="this process may not use SCHED_FIFO")
def test_restore_normal_puts_every_thread_back():
    result = subprocess.run([sys.executable, "-c", RESTORE_CHILD], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stdout + result.stderr
    lines = dict(line.split(" ", 1) for line in result.stdout.splitlines())
    assert lines["BEFORE"] == f"{os.SCHED_FIFO} 1"
    assert int(lines["THREADS"]) >= 2
    policy, thread_policy, cpus, thread_cpus = (int(v) for v in lines["AFTER"].split())
    assert policy == thread_policy == os.SCHED_OTHER
    assert cpus == thread_cpus == len(os.sched_getaffinity(0))
