"""Fixtures of the integration tests: the OS processes of a run, and waiting for them."""

from __future__ import annotations

import os
import select
import time
from pathlib import Path

import pytest


class Processes:
    """The processes on this machine, as a test of a run sees them."""

    @staticmethod
    def mentioning(text: str) -> dict[int, str]:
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

    @staticmethod
    def alive(pid: int) -> bool:
        """Is process ``pid`` alive (or a zombie not yet reaped)?"""
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        return True

    @classmethod
    def wait_gone(cls, pids, limit: float = 15.0) -> list[int]:
        """The pids still alive after waiting up to ``limit`` seconds for them to end: woken
        by each one's exit (a pidfd becomes readable when its process ends), not by polling."""
        fds = {}
        for pid in pids:
            try:
                fds[os.pidfd_open(pid)] = pid
            except ProcessLookupError:
                continue
        poller = select.poll()
        for fd in fds:
            poller.register(fd, select.POLLIN)
        deadline = time.monotonic() + limit
        try:
            while fds and (left := deadline - time.monotonic()) > 0:
                for fd, _ in poller.poll(left * 1000.0):
                    poller.unregister(fd)
                    os.close(fd)
                    fds.pop(fd)
            return sorted(pid for pid in fds.values() if cls.alive(pid))
        finally:
            for fd in fds:
                os.close(fd)


@pytest.fixture
def processes() -> Processes:
    """The machine's processes: ``mentioning(text)``, ``alive(pid)``, ``wait_gone(pids)``."""
    return Processes()
