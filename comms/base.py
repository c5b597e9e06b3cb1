"""The transport contract: an endpoint sends messages to a node and receives checked ones.

Nodes are ``"world"`` and the agents ``0 .. M-1``; ``"team"`` addresses every agent but the
sender. Every message is encoded and signed (:mod:`comms.codec`) whatever the transport, so
sizes are the real encoded sizes and every receiver validates what it gets: a malformed or
unauthenticated message is counted in ``rejected`` (with its reason in ``reasons``) and
never raised into the caller's loop.
"""

from __future__ import annotations

import logging
import os
import time as time_mod
from abc import ABC, abstractmethod
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from comms.codec import Envelope, MessageError, decode, encode

__all__ = ["Endpoint", "Presence", "host_id", "process_dead"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Presence:
    """A member of the run came (``alive``) or left: its node, host and process id, as its
    liveliness token names them (``<prefix>/alive/<node>/<host>/<pid>``)."""

    node: int | str
    host: str
    pid: int
    alive: bool


def host_id() -> str:
    """This machine's identity as processes on it share it: the kernel's boot id (network
    namespaces share it, so a process in another namespace here counts as here)."""
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip().replace("-", "")
    except OSError:
        import socket

        return "".join(c for c in socket.gethostname() if c.isalnum()) or "host"


def process_dead(pid: int) -> bool:
    """Is process ``pid`` of this host gone (or a zombie nobody has reaped yet)?"""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        return False
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[-1].split()[0] in ("Z", "X")


SIDE_SEQ = 1 << 32    # the first sequence number of a node's bookkeeping messages
_REMEMBER = 100_000   # sequence numbers remembered per sender (and range), at least


class Endpoint(ABC):
    """One node's connection to the run's message bus."""

    def __init__(self, node: int | str, run: str, key: bytes) -> None:
        self.node = node
        self.run = run
        self.key = key
        self.seq = 0
        # bookkeeping numbers start where no earlier life of this node's can have been
        self.side_seq = SIDE_SEQ + time_mod.time_ns() // 1000
        # (src, sequence number) of every message taken, per sender: a message delivered
        # twice (a transport's recovery, a replay of captured bytes) is taken once
        self._seen: dict = {}
        self._floor: dict = {}
        self.sent_msgs = 0
        self.sent_bytes = 0
        self.received = 0
        self.rejected = 0
        self.reasons: Counter = Counter()
        # telemetry (viewers; issue 24): numbered on its own, counted on its own, so that
        # publishing it changes no number, size or count the run logs
        self.telemetry_seq = self.side_seq
        self.telemetry_sent = 0
        self.telemetry_bytes = 0

    def telemetry_wanted(self) -> bool:
        """Is anyone listening to this node's telemetry (a viewer subscribed)? Nobody, by
        default: only a network transport has viewers (comms/zenoh_transport.py)."""
        return False

    def publish_telemetry(self, msg, time: float) -> bool:
        """Encode, sign and publish ``msg`` (a :class:`comms.messages.Telemetry`) on this
        node's telemetry channel if anyone listens; returns whether it went out. Outside the
        link limits and the run's own numbering and counts (it changes nothing the run
        logs), and never blocking: a viewer that cannot keep up loses telemetry, the run
        loses nothing."""
        if not self.telemetry_wanted():
            return False
        data = encode(msg, self.key, self.run, self.node, self.telemetry_seq, time, None)
        self.telemetry_seq += 1
        self._put_telemetry(data)
        self.telemetry_sent += 1
        self.telemetry_bytes += len(data)
        return True

    def _put_telemetry(self, data: bytes) -> None:
        raise NotImplementedError("this transport carries no telemetry")

    def send(self, dest: int | str, msg, time: float, pos=None, side: bool = False) -> int:
        """Encode, sign and send ``msg`` to ``dest``; returns its size in bytes. ``side``:
        bookkeeping whose number depends on the wall clock (hellos, step records, rejoins)
        numbered in a range of its own, so that the sequence numbers (and so the encoded
        sizes) of the run's own messages are a function of the run alone."""
        if side:
            data = encode(msg, self.key, self.run, self.node, self.side_seq, time, pos)
            self.side_seq += 1
        else:
            data = encode(msg, self.key, self.run, self.node, self.seq, time, pos)
            self.seq += 1
        self._put(dest, data)
        self.sent_msgs += 1
        self.sent_bytes += len(data)
        return len(data)

    def recv(self, timeout: float) -> Envelope | None:
        """The next valid message, or None if none came within ``timeout`` seconds."""
        while True:
            data = self._get(timeout)
            if data is None:
                return None
            try:
                env = decode(data, self.key, self.run)
            except MessageError as exc:
                self.rejected += 1
                self.reasons[str(exc)] += 1
                log.warning("node %s rejected a message: %s", self.node, exc)
                continue
            if env.src == self.node:
                continue  # own broadcast echoed back
            if not self._first(env.src, env.seq, hash(data)):
                self.rejected += 1
                self.reasons["a message already taken (duplicate or replay)"] += 1
                continue
            self.received += 1
            env.__dict__["raw"] = data if type(data) is bytes else bytes(data)   # (frozen)
            return env

    def _first(self, src, seq: int, digest: int) -> bool:
        """Is this the first time these bytes come from (src, seq)? Only an exact copy is
        refused: a different message under a number already seen (forged with the shared
        key) goes on to the receiver's own checks, so it cannot shadow the genuine one. A
        restarted sender numbers on from where no earlier life of it can have been
        (:meth:`renumber`, ``side_seq``)."""
        key = (src, seq >= SIDE_SEQ)
        seen = self._seen.get(key)
        if seen is None:
            seen = self._seen[key] = set()
        if (seq, digest) in seen or seq < self._floor.get(key, -1):
            return False
        seen.add((seq, digest))
        if len(seen) > 2 * _REMEMBER:      # forget the oldest half
            keep = sorted(seen)[-_REMEMBER:]
            self._floor[key] = keep[0][0]
            self._seen[key] = set(keep)
        return True

    def renumber(self, step: int) -> None:
        """A node restarted at ``step``: number its messages from ``step * 2**20``, above all
        its earlier lives' (fewer than 2**20 messages a step), the same way in every
        transport."""
        self.seq = max(self.seq, step << 20)

    def presence(self) -> list[Presence]:
        """The members that came or left since the last call (liveliness; none in one
        process, where a member cannot die alone)."""
        return []

    @abstractmethod
    def _put(self, dest: int | str, data: bytes) -> None:
        """Move raw bytes to ``dest``."""

    @abstractmethod
    def _get(self, timeout: float) -> bytes | None:
        """The next raw bytes for this node, or None after ``timeout`` seconds."""

    def close(self) -> None:  # noqa: B027 - optional hook, nothing to release by default
        """Release the connection."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
