"""Process checks shared by the integration tests: which processes of a run are alive."""

from __future__ import annotations

import os
from pathlib import Path


def procs_mentioning(text: str) -> dict[int, str]:
    """Live processes (other than this one) whose command line contains ``text``: pid ->
    command line."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if text in cmd:
            out[int(d.name)] = cmd
    return out


def exists(pid: int) -> bool:
    """Is process ``pid`` alive (or a zombie not yet reaped)?"""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
