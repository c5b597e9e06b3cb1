"""The in-memory transport: thread-safe FIFO queues of encoded bytes inside one process.

It moves exactly the bytes the networked transport moves (encoded, signed, validated on
receipt), so a run over it is the reference the Zenoh run must reproduce byte for byte.
"""

from __future__ import annotations

import queue

from comms.base import Endpoint

__all__ = ["MemoryEndpoint", "MemoryNetwork"]


class MemoryNetwork:
    """The queues of one run: one unbounded FIFO per node (``"world"`` and agents
    ``0 .. M-1``)."""

    def __init__(self, n_agents: int, run: str, key) -> None:
        """``key``: the run's HMAC key (bytes), or node -> :class:`comms.keys.Keyring`."""
        self.n_agents = n_agents
        self.run = run
        self.key = key
        self.queues: dict[int | str, queue.SimpleQueue] = {j: queue.SimpleQueue()
                                                           for j in range(n_agents)}
        self.queues["world"] = queue.SimpleQueue()

    def endpoint(self, node: int | str) -> MemoryEndpoint:
        """The endpoint of ``node``."""
        if node not in self.queues:
            raise KeyError(f"no node {node!r} in this network")
        return MemoryEndpoint(self, node)


class MemoryEndpoint(Endpoint):
    """A node's endpoint on a :class:`MemoryNetwork`."""

    def __init__(self, net: MemoryNetwork, node: int | str) -> None:
        super().__init__(node, net.run, net.key[node] if isinstance(net.key, dict)
                         else net.key)
        self.net = net

    def _put(self, dest: int | str, data: bytes) -> None:
        if dest == "team":
            for j in range(self.net.n_agents):
                if j != self.node:
                    self.net.queues[j].put(data)
        else:
            self.net.queues[dest].put(data)

    def _get(self, timeout: float) -> bytes | None:
        try:
            return self.net.queues[self.node].get(timeout=timeout)
        except queue.Empty:
            return None

    def inject(self, dest: int | str, data: bytes) -> None:
        """Put raw bytes (possibly garbage) on the bus, for tests of rejection."""
        self._put(dest, data)
