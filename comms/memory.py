"""The in-memory transport: per-recipient FIFO inboxes inside one process.

Delivery is immediate and in send order; it is the reference the networked transport must
reproduce (same seed and config -> identical per-step logs).
"""

from __future__ import annotations

from collections import deque

__all__ = ["MemoryTransport"]


class MemoryTransport:
    """Inboxes for agents ``0 .. M-1`` and ``"world"``; counts messages moved."""

    def __init__(self, n_agents: int) -> None:
        self.n_agents = n_agents
        self._inbox: dict[object, deque] = {j: deque() for j in range(n_agents)}
        self._inbox["world"] = deque()
        self.sent = 0

    def send(self, dest: object, msg: object) -> None:
        """Queue ``msg`` for one recipient."""
        if dest not in self._inbox:
            raise KeyError(f"no such recipient {dest!r}")
        self._inbox[dest].append(msg)
        self.sent += 1

    def broadcast(self, sender: int, msg: object) -> None:
        """Queue ``msg`` for every agent but its sender."""
        for j in range(self.n_agents):
            if j != sender:
                self.send(j, msg)

    def drain(self, dest: object) -> list:
        """Everything queued for ``dest``, oldest first; empties the inbox."""
        box = self._inbox[dest]
        out = list(box)
        box.clear()
        return out
