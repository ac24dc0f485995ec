"""Command-line tools end quietly: Ctrl-C, SIGTERM and a closed pipe (`... | head`) stop them without a traceback."""

from __future__ import annotations

import signal


def quiet_exit_on_signals() -> None:
    """The operating system's default actions: SIGINT, SIGTERM and SIGPIPE end the process at once, silently.

    For tools that hold nothing that must be closed (info, watch-like output);
    a recorder or player installs its own handlers instead (ros_interop.stop_on_signals).
    """
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGPIPE):
        signal.signal(sig, signal.SIG_DFL)
