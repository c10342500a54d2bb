"""Child processes that never outlive their parent (STYLE §13).

A worker of a process pool, of :func:`~torch_adaptive.sim._parallel.simulate_in_processes` or of a Dask
local cluster calls :func:`die_with_parent` when it starts. On Linux the kernel then sends it SIGTERM when
its parent ends, however it ends (kill -9 included): ``prctl(PR_SET_PDEATHSIG, SIGTERM)``. Elsewhere (or if
prctl is unavailable) a daemon thread polls ``os.getppid()`` and ends the process when the parent is gone.
This module imports neither torch nor anything of the package.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>: the signal a process receives when its parent thread ends
WATCH_INTERVAL_S = 0.5  # how often the fallback thread looks at os.getppid()


def _set_parent_death_signal() -> bool:
    """``prctl(PR_SET_PDEATHSIG, SIGTERM)`` through libc; whether it took effect."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _watch_parent(parent_pid: int, interval_s: float) -> None:
    """End this process (exit status 1) once its parent is no longer ``parent_pid``."""
    while os.getppid() == parent_pid:
        time.sleep(interval_s)
    os._exit(1)


def die_with_parent(parent_pid: int | None = None, *, interval_s: float = WATCH_INTERVAL_S) -> str:
    """Make the calling process end when its parent ends; call it first thing in a worker.

    SIGTERM is set back to its default action (a forked worker inherits the parent's handler, which
    would turn the signal into an exception instead of an exit).

    Args:
        parent_pid: the pid of the parent as the parent saw itself (``os.getpid()`` before starting the
            worker); if the worker's parent is already another process (the parent died before this call),
            the worker exits at once. None: the current parent.
        interval_s: the polling interval of the fallback watch.

    Returns:
        ``"prctl"`` or ``"watch"``: how the parent is watched.
    """
    if parent_pid is None:
        parent_pid = os.getppid()
    try:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
    except ValueError:  # not the main thread of the worker: its handler is left as it is
        pass
    if _set_parent_death_signal():
        if os.getppid() != parent_pid:  # the parent ended before the kernel watched it
            os._exit(1)
        return "prctl"
    threading.Thread(target=_watch_parent, args=(parent_pid, interval_s), name="watch-parent",
                     daemon=True).start()
    return "watch"
