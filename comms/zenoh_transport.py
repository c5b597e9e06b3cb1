"""The Zenoh transport: one session per process, keys under ``searchtrack/<run_id>/``.

The world process opens a session in router mode listening on an explicit TCP endpoint;
agents open client sessions connecting to it (a star through the world's router, so agents
never connect to each other, zenoh issue #2806), or to any endpoint given with ``--connect``
or a Zenoh JSON5 config file. Multicast scouting and shared memory are off (zenoh issue
#2628). Each node subscribes to ``<prefix>/to/<node>`` and, for agents, ``<prefix>/to/team``;
the subscriber's callback only appends the payload to an unbounded queue (it neither blocks
nor calls Zenoh), which the process's own loop drains.

Every node also holds a liveliness token ``<prefix>/alive/<node>/<host>/<pid>`` and watches
everyone's: when a process dies its session's TCP connection closes and the router drops its
token at once, so every other member hears of it within milliseconds (:meth:`presence`);
a cut link drops it after the session lease (10 s by default).
"""

from __future__ import annotations

import os
import queue

import zenoh

from comms.base import Endpoint, Presence, host_id

__all__ = ["ZenohEndpoint", "make_config"]


def make_config(mode: str, listen: list[str] | None = None, connect: list[str] | None = None,
                config_file: str | None = None) -> zenoh.Config:
    """A Zenoh config: from a JSON5 file if given, else ``mode`` with explicit endpoints,
    multicast scouting off and shared memory off."""
    import json

    conf = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    if not config_file:
        conf.insert_json5("mode", json.dumps(mode))
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("transport/shared_memory/enabled", "false")
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    return conf


def _appender(put):
    """The subscribers' callback: append the payload's bytes to the inbox (Zenoh's thread;
    it neither blocks nor calls Zenoh)."""
    def on_sample(sample) -> None:
        put(sample.payload.to_bytes())
    return on_sample


class ZenohEndpoint(Endpoint):
    """A node's endpoint on the run's Zenoh network (open it inside the process that uses
    it: a session does not survive fork)."""

    def __init__(self, node: int | str, run: str, key: bytes, conf: zenoh.Config) -> None:
        super().__init__(node, run, key)
        self.prefix = f"searchtrack/{run}"
        self.session = zenoh.open(conf)
        self._inbox: queue.SimpleQueue = queue.SimpleQueue()
        self._on = _appender(self._inbox.put)
        me = "world" if node == "world" else f"a{node}"
        self._subs = [self.session.declare_subscriber(f"{self.prefix}/to/{me}", self._on)]
        if node != "world":
            self._subs.append(self.session.declare_subscriber(f"{self.prefix}/to/team",
                                                              self._on))
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._puts: dict = {}   # dest -> its publisher's put (ints and names only)
        self._presence: queue.SimpleQueue = queue.SimpleQueue()
        live = self.session.liveliness()
        self._token = live.declare_token(f"{self.prefix}/alive/{me}/{host_id()}/{os.getpid()}")
        put = self._presence.put

        def on_token(sample) -> None:   # Zenoh's thread: parse and queue, nothing more
            put((str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))
        self._live_sub = live.declare_subscriber(f"{self.prefix}/alive/**", on_token,
                                                 history=True)

    def presence(self) -> list[Presence]:
        out = []
        n = len(self.prefix) + len("/alive/")
        while True:
            try:
                key, alive = self._presence.get_nowait()
            except queue.Empty:
                return out
            parts = key[n:].split("/")
            if len(parts) != 3 or not parts[2].isdigit():
                continue
            name, host, pid = parts
            node: int | str = name
            if name.startswith("a") and name[1:].isdigit():
                node = int(name[1:])
            elif name != "world":
                continue
            if node != self.node:
                out.append(Presence(node, host, int(pid), alive))

    def _put(self, dest: int | str, data: bytes) -> None:
        put = self._puts.get(dest) if type(dest) is int or type(dest) is str else None
        if put is None:
            put = self._publisher(dest).put
        put(data)

    def _publisher(self, dest: int | str) -> zenoh.Publisher:
        """The publisher of ``dest``'s key (declared on first use)."""
        name = dest if dest in ("world", "team") else f"a{dest}"
        pub = self._pubs.get(name)
        if pub is None:
            pub = self._pubs[name] = self.session.declare_publisher(
                f"{self.prefix}/to/{name}", reliability=zenoh.Reliability.RELIABLE,
                congestion_control=zenoh.CongestionControl.BLOCK)
        if type(dest) is int or type(dest) is str:
            self._puts[dest] = pub.put
        return pub

    def _get(self, timeout: float) -> bytes | None:
        try:
            return self._inbox.get(timeout=timeout)
        except queue.Empty:
            return None

    def raw_put(self, key_suffix: str, data: bytes) -> None:
        """Publish raw bytes under the run's prefix (tests of rejection)."""
        self.session.put(f"{self.prefix}/{key_suffix}", data)

    def close(self) -> None:
        self._live_sub.undeclare()
        self._token.undeclare()
        for s in self._subs:
            s.undeclare()
        for p in self._pubs.values():
            p.undeclare()
        self.session.close()
