"""Fixtures of the integration tests: the OS processes of a run, and waiting for them; two
network namespaces joined by a veth pair, for runs across "hosts"."""

from __future__ import annotations

import functools
import os
import select
import shutil
import subprocess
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


@functools.cache
def netns_unavailable() -> str | None:
    """Why this machine cannot make network namespaces here, or None if it can."""
    if os.geteuid() != 0:
        return "needs root to make network namespaces"
    if shutil.which("ip") is None:
        return "needs iproute2 (ip)"
    probe = f"stprobe{os.getpid()}"
    if subprocess.run(["ip", "netns", "add", probe], capture_output=True).returncode != 0:
        return "this kernel or container does not allow network namespaces"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


@pytest.fixture
def hosts():
    """Two namespaces joined by a veth pair, made for the test and removed after it with
    every process still in them (addresses only inside them, so no traffic leaves them):
    (world's ns, agent's ns, world's address, the world side's interface). The test is
    skipped where namespaces are not allowed."""
    reason = netns_unavailable()
    if reason is not None:
        pytest.skip(reason)
    tag = f"{os.getpid() % 10000}"
    nw, na, vw, va = f"stw{tag}", f"sta{tag}", f"vw{tag}", f"va{tag}"
    net = 16 + os.getpid() % 200
    addr_w, addr_a = f"10.231.{net}.1", f"10.231.{net}.2"

    def ip(*args: str) -> None:
        subprocess.run(["ip", *args], check=True, capture_output=True)

    try:
        ip("netns", "add", nw)
        ip("netns", "add", na)
        ip("link", "add", vw, "type", "veth", "peer", "name", va)
        ip("link", "set", vw, "netns", nw)
        ip("link", "set", va, "netns", na)
        ip("-n", nw, "addr", "add", f"{addr_w}/30", "dev", vw)
        ip("-n", na, "addr", "add", f"{addr_a}/30", "dev", va)
        for ns, dev in ((nw, vw), (na, va)):
            ip("-n", ns, "link", "set", dev, "up")
            ip("-n", ns, "link", "set", "lo", "up")
        yield nw, na, addr_w, vw
    finally:
        for ns in (nw, na):
            for pid in subprocess.run(["ip", "netns", "pids", ns], capture_output=True,
                                      text=True).stdout.split():
                try:
                    os.kill(int(pid), 9)
                except (ProcessLookupError, ValueError):
                    pass
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
