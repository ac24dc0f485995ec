"""What the benchmark commands (benchmark-loop, benchmark-recorder, benchmark-lost-frames) share: the Markdown header
(the command line, the machine, the load, the commit), the Markdown table, the working directory and the ROS domain they run in.

Nothing here measures anything; the benchmarks print, nothing is asserted.
"""

from __future__ import annotations

import contextlib
import datetime
import os
import random
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path

SOURCE = Path(__file__).resolve().parent  # in the source tree (colcon --symlink-install links the modules): git finds the commit


def table(header: list[str], rows: list[list]) -> str:
    """A Markdown table, one row per list, cells by str()."""
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def machine_lines() -> list[str]:
    """Markdown list items: date, CPUs and model, load average now, commit (dirty or not), Python, ROS domain and RMW."""
    model = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    nproc = subprocess.run(["nproc"], capture_output=True, text=True).stdout.strip() or str(os.cpu_count())
    load = " / ".join(f"{x:.2f}" for x in os.getloadavg())
    try:
        commit = subprocess.run(["git", "-C", str(SOURCE), "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(SOURCE), "status", "--porcelain"], capture_output=True, text=True).stdout.strip()
        commit = (commit or "unknown") + (" (with uncommitted changes)" if dirty else "")
    except OSError:
        commit = "unknown"
    return [
        f"- date: {datetime.datetime.now().astimezone().strftime('%Y-%m-%d %H:%M:%S %Z')}",
        f"- machine: {nproc} CPUs (nproc), {model}",
        f"- load average at start (1/5/15 min): {load}",
        f"- commit: {commit}; Python {sys.version.split()[0]}; ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID')}; "
        f"RMW {os.environ.get('RMW_IMPLEMENTATION', 'default (rmw_fastrtps_cpp)')}",
    ]


def print_header(command: str, argv: Sequence[str] | None) -> None:
    """The head of every benchmark's Markdown: the invocation as `scripts/COMMAND ARGS` (argv, or this process's arguments
    when None) and machine_lines(). Sets ROS_DOMAIN_ID first when unset: one in 1..101 at random (like scripts/test), in
    os.environ so that the node processes inherit it."""
    os.environ.setdefault("ROS_DOMAIN_ID", str(random.randint(1, 101)))
    args = list(sys.argv[1:] if argv is None else argv)
    print(f"`scripts/{command}{''.join(' ' + arg for arg in args)}`\n")
    print("\n".join(machine_lines()), flush=True)


@contextlib.contextmanager
def work_directory(kept: Path | None, prefix: str, command: str, what: str) -> Iterator[Path]:
    """The benchmark's working directory: `kept` (made if missing, left in place), else a temporary one that is removed
    when the benchmark succeeds; when it fails the directory stays and stderr names it ("COMMAND: failed; WHAT kept in DIR")."""
    work = Path(kept) if kept else Path(tempfile.mkdtemp(prefix=prefix))
    work.mkdir(parents=True, exist_ok=True)
    try:
        yield work
    except Exception:
        print(f"{command}: failed; {what} kept in {work}", file=sys.stderr)
        raise
    if not kept:
        shutil.rmtree(work, ignore_errors=True)
