"""What a run's child process needs, on this host or a Dask worker's: to die with the
process that started it, and its memory as the kernel counts it."""

from __future__ import annotations

import signal

__all__ = ["PARENT_ENV", "die_with_parent", "status_mb"]

# the pid of the process a child must not outlive (analysis.launch.orchestrator.child_alive)
PARENT_ENV = "SEARCHTRACK_PARENT_PID"


def _prctl():
    try:
        import ctypes

        return ctypes.CDLL("libc.so.6", use_errno=True).prctl
    except OSError:
        return None


# looked up once, here: between fork and exec (where die_with_parent runs) a process with
# threads must not import or dlopen anything
_PRCTL = _prctl()


def die_with_parent() -> None:  # runs in the child between fork and exec
    """PR_SET_PDEATHSIG: SIGTERM when the parent (the thread that started us) dies."""
    if _PRCTL is not None:
        _PRCTL(1, signal.SIGTERM)


def status_mb(pid: int | str) -> tuple[float, float] | None:
    """(VmHWM, RssAnon) of process ``pid`` in MB (2^20 bytes), from ``/proc/<pid>/status``:
    the kernel's peak resident set and the resident memory of its own (anonymous) pages now;
    None if the process is gone or there is no /proc."""
    try:
        with open(f"/proc/{pid}/status") as fh:
            text = fh.read()
    except OSError:
        return None
    got = {}
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key in ("VmHWM", "RssAnon"):
            got[key] = int(value.split()[0]) / 1024.0
    if len(got) < 2:
        return None     # a zombie: its memory is gone
    return got["VmHWM"], got["RssAnon"]
