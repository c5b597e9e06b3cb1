"""The Zenoh transport: one session per process, keys under ``searchtrack/<run_id>/``.

The world process opens a session in router mode listening on an explicit TCP endpoint;
agents open client sessions connecting to it (a star through the world's router, so agents
never connect to each other, zenoh issue #2806), or to any endpoint given with ``--connect``
or a Zenoh JSON5 config file. Multicast scouting and shared memory are off (zenoh issue
#2628). Each node subscribes to ``<prefix>/to/<node>`` and, for agents, ``<prefix>/to/team``;
the subscriber's callback only appends the payload to an unbounded queue (it neither blocks
nor calls Zenoh), which the process's own loop drains.

Publishers and subscribers are Zenoh's *advanced* ones: every publisher numbers its samples
and keeps the last ``RECOVERY_CACHE`` of them, and sends its last number every ``HEARTBEAT``
seconds; a subscriber that sees a gap (or, by the heartbeat, a lost last sample) fetches the
missing samples from that cache. So a link cut for longer than the session lease, which
closes the session and loses whatever was in flight, costs nothing once the client has
reconnected: every message is delivered, in order, once (tests/integration/test_two_hosts.py).
A restarted process subscribes without recovery (it would fetch its predecessor's traffic).

Every node also holds a liveliness token ``<prefix>/alive/<node>/<host>/<pid>`` and watches
everyone's: when a process dies its session's TCP connection closes and the router drops its
token at once, so every other member hears of it within milliseconds (:meth:`presence`);
a cut link drops it after the session lease (10 s by default).
"""

from __future__ import annotations

import os
import queue
import threading
import time
from pathlib import Path

import zenoh
import zenoh.ext

from comms.base import Endpoint, Presence, host_id
from comms.codec import MessageError, decode, encode

__all__ = ["TelemetryListener", "ZenohEndpoint", "ZenohError", "make_config", "read_json5",
           "run_ids"]

ZenohError = zenoh.ZError   # what Zenoh raises (no session to the router, ...), for callers
#                             outside comms, which do not import zenoh

RECOVERY_CACHE = 4096   # messages each publisher keeps for a subscriber that missed them
HEARTBEAT = 0.5         # [s] how often a publisher tells its last sequence number
TELEMETRY_QUEUE = 1 << 16   # telemetry messages a viewer's subscription holds unread
TELEMETRY_PRIORITY_NAME = "data_low"   # the priority of telemetry (zenoh.Priority.DATA_LOW)
TELEMETRY_BATCHES = 16      # its transmit queue, in batches of up to 64 kB (Zenoh's most)


def make_config(mode: str, listen: list[str] | None = None, connect: list[str] | None = None,
                config_file: str | None = None,
                tls: tuple[str | Path, int | str] | None = None,
                access: dict | None = None) -> zenoh.Config:
    """A Zenoh config: ``mode`` with explicit endpoints, multicast scouting off and shared
    memory off; ``tls`` (certificate folder, node): mutual TLS with the run's certificates
    (comms/certs.py); ``access``: an access-control list (:func:`comms.certs.access_control`);
    a JSON5 ``config_file`` then overrides only the settings it names (a lease, a different
    endpoint), leaf by leaf."""
    import json

    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("transport/shared_memory/enabled", "false")
    # telemetry (viewers) travels at its own priority, with the most room Zenoh allows, so a
    # burst of beliefs neither waits behind the team's messages nor delays them
    conf.insert_json5(f"transport/link/tx/queue/size/{TELEMETRY_PRIORITY_NAME}",
                      str(TELEMETRY_BATCHES))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    if tls is not None:
        from comms.certs import tls_settings

        for path, value in tls_settings(tls[0], tls[1], listen=bool(listen)).items():
            conf.insert_json5(path, json.dumps(value))
    if access is not None:
        conf.insert_json5("access_control", json.dumps(access))
    if config_file:
        zenoh.Config.from_file(config_file)      # Zenoh's own check of the file, its errors
        for path, value in _leaves(read_json5(Path(config_file).read_text())):
            conf.insert_json5(path, json.dumps(value))
    return conf


def _leaves(tree: dict, prefix: str = ""):
    """(slash path, value) of every leaf of a config tree (lists are leaves)."""
    for key, value in tree.items():
        path = f"{prefix}{key}"
        if isinstance(value, dict) and value:
            yield from _leaves(value, path + "/")
        else:
            yield path, value


def read_json5(text: str):
    """The value of a JSON5 document (what Zenoh config files use: comments, bare keys,
    single-quoted strings, trailing commas); ValueError with the position otherwise."""
    import json

    i, n = 0, len(text)

    def skip() -> None:
        nonlocal i
        while i < n:
            if text[i].isspace():
                i += 1
            elif text.startswith("//", i):
                j = text.find("\n", i)
                i = n if j < 0 else j + 1
            elif text.startswith("/*", i):
                j = text.find("*/", i + 2)
                if j < 0:
                    raise ValueError(f"JSON5: unclosed comment at {i}")
                i = j + 2
            else:
                return

    def string() -> str:
        nonlocal i
        quote, j, out = text[i], i + 1, []
        while j < n and text[j] != quote:
            if text[j] == "\\" and j + 1 < n:
                out.append(json.loads(f'"{text[j:j + 2]}"') if text[j + 1] in '"\\/bfnrt'
                           else text[j + 1])
                j += 2
            else:
                out.append(text[j])
                j += 1
        if j >= n:
            raise ValueError(f"JSON5: unclosed string at {i}")
        i = j + 1
        return "".join(out)

    def value():
        nonlocal i
        skip()
        if i >= n:
            raise ValueError("JSON5: unexpected end")
        c = text[i]
        if c == "{":
            i += 1
            obj = {}
            while True:
                skip()
                if i < n and text[i] == "}":
                    i += 1
                    return obj
                if text[i] in "\"'":
                    key = string()
                else:
                    j = i
                    while i < n and (text[i].isalnum() or text[i] in "_$-"):
                        i += 1
                    key = text[j:i]
                    if not key:
                        raise ValueError(f"JSON5: a key expected at {i}")
                skip()
                if i >= n or text[i] != ":":
                    raise ValueError(f"JSON5: ':' expected at {i}")
                i += 1
                obj[key] = value()
                skip()
                if i < n and text[i] == ",":
                    i += 1
        if c == "[":
            i += 1
            arr = []
            while True:
                skip()
                if i < n and text[i] == "]":
                    i += 1
                    return arr
                arr.append(value())
                skip()
                if i < n and text[i] == ",":
                    i += 1
        if c in "\"'":
            return string()
        j = i
        while i < n and (text[i].isalnum() or text[i] in "+-._"):
            i += 1
        word = text[j:i]
        if word in ("true", "false", "null"):
            return {"true": True, "false": False, "null": None}[word]
        try:
            return int(word, 0) if word.lower().startswith(("0x", "-0x")) else json.loads(word)
        except ValueError:
            raise ValueError(f"JSON5: cannot read {word!r} at {j}") from None

    result = value()
    skip()
    if i != n:
        raise ValueError(f"JSON5: trailing text at {i}")
    return result


def _appender(put):
    """The subscribers' callback: append the payload's bytes to the inbox (Zenoh's thread;
    it neither blocks nor calls Zenoh)."""
    def on_sample(sample) -> None:
        put(sample.payload.to_bytes())
    return on_sample


class ZenohEndpoint(Endpoint):
    """A node's endpoint on the run's Zenoh network (open it inside the process that uses
    it: a session does not survive fork)."""

    def __init__(self, node: int | str, run: str, key: bytes, conf: zenoh.Config,
                 recover: bool = True, cache: bool = True) -> None:
        super().__init__(node, run, key)
        self.prefix = f"searchtrack/{run}"
        self.session = zenoh.open(conf)
        self._inbox: queue.SimpleQueue = queue.SimpleQueue()
        self._on = _appender(self._inbox.put)
        me = "world" if node == "world" else f"a{node}"
        self.recover = recover      # subscribers fetch what they missed (after a cut link)
        self.cache = cache          # publishers keep what they sent, for those who missed it
        keys = [f"{self.prefix}/to/{me}"] + ([f"{self.prefix}/to/team"] if node != "world"
                                             else [])
        self._subs = [self._subscriber(k) for k in keys]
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
        self._tele_pub: zenoh.Publisher | None = None
        self._queryables: list = []

    # --- telemetry (viewers, issue 24): its own key, never blocking, sent only if heard ---

    def _telemetry_publisher(self) -> zenoh.Publisher:
        if self._tele_pub is None:
            me = "world" if self.node == "world" else f"a{self.node}"
            # a plain publisher (no cache, no recovery) that drops rather than blocks when a
            # viewer cannot keep up: the run never waits for a viewer
            self._tele_pub = self.session.declare_publisher(
                f"{self.prefix}/telemetry/{me}", reliability=zenoh.Reliability.RELIABLE,
                congestion_control=zenoh.CongestionControl.DROP,
                priority=zenoh.Priority.DATA_LOW)
        return self._tele_pub

    def telemetry_wanted(self) -> bool:
        """Does a subscriber match this node's telemetry key (Zenoh's matching status)?"""
        return bool(self._telemetry_publisher().matching_status.matching)

    def _put_telemetry(self, data: bytes) -> None:
        self._telemetry_publisher().put(data)

    def serve(self, key_suffix: str, msg, time: float = 0.0) -> None:
        """Answer every query of ``<prefix>/<key_suffix>`` with ``msg``, encoded and signed
        once (the world serves the run's config to viewers that join at any time)."""
        data = encode(msg, self.key, self.run, self.node, self.telemetry_seq, time, None)
        self.telemetry_seq += 1
        key = f"{self.prefix}/{key_suffix}"

        def on_query(query) -> None:
            query.reply(key, data)
        self._queryables.append(self.session.declare_queryable(key, on_query))

    def _subscriber(self, key: str):
        """A subscriber of ``key``: with ``recover``, one that notices a gap in a publisher's
        sequence (or, by its heartbeat, a lost last sample) and fetches what it missed from
        the publisher's cache; no history, so a process that starts late gets nothing old."""
        if not self.recover:
            return self.session.declare_subscriber(key, self._on)
        return zenoh.ext.declare_advanced_subscriber(
            self.session, key, self._on, recovery=zenoh.ext.RecoveryConfig(heartbeat=True))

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
            key = f"{self.prefix}/to/{name}"
            if self.cache:
                pub = zenoh.ext.declare_advanced_publisher(
                    self.session, key, reliability=zenoh.Reliability.RELIABLE,
                    congestion_control=zenoh.CongestionControl.BLOCK,
                    cache=zenoh.ext.CacheConfig(RECOVERY_CACHE),
                    sample_miss_detection=zenoh.ext.MissDetectionConfig(heartbeat=HEARTBEAT))
            else:
                pub = self.session.declare_publisher(
                    key, reliability=zenoh.Reliability.RELIABLE,
                    congestion_control=zenoh.CongestionControl.BLOCK)
            self._pubs[name] = pub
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
        for q in self._queryables:
            q.undeclare()
        if self._tele_pub is not None:
            self._tele_pub.undeclare()
        self._live_sub.undeclare()
        self._token.undeclare()
        for s in self._subs:
            s.undeclare()
        for p in self._pubs.values():
            p.undeclare()
        self.session.close()


def run_ids(session_conf: zenoh.Config, timeout: float = 5.0) -> list[str]:
    """The runs whose world is up on the network ``session_conf`` reaches (their liveliness
    tokens), sorted."""
    session = zenoh.open(session_conf)
    try:
        return _run_ids(session, timeout)
    finally:
        session.close()


def _run_ids(session, timeout: float) -> list[str]:
    found = set()
    for reply in session.liveliness().get("searchtrack/*/alive/world/**", timeout=timeout):
        if reply.ok is not None:
            parts = str(reply.ok.key_expr).split("/")
            if len(parts) >= 3:
                found.add(parts[1])
    return sorted(found)


class TelemetryListener(Endpoint):
    """A viewer's endpoint: a Zenoh client that takes every member's telemetry of run
    ``run`` (``<prefix>/telemetry/**``), checked like any message (signature, run, kind,
    fields; a bad one is counted in ``rejected`` and dropped), and watches the world's
    liveliness. It publishes nothing and holds no token: the run does not know it is there,
    except that its members' telemetry publishers now match a subscriber. ``run`` None:
    the one run whose world is up (ValueError if none or several)."""

    def __init__(self, conf: zenoh.Config, key, run: str | None = None,
                 discover: float = 10.0, subscribe: bool = True) -> None:
        session = zenoh.open(conf)
        try:
            if run is None:
                runs = []
                deadline = time.monotonic() + discover
                while not runs and time.monotonic() < deadline:
                    runs = _run_ids(session, min(2.0, discover))
                if len(runs) != 1:
                    raise ValueError(
                        f"no run's world is up there (waited {discover:.0f} s)" if not runs
                        else f"several runs are up there ({', '.join(runs)}): choose one "
                             f"with --run ID")
                run = runs[0]
        except BaseException:
            session.close()
            raise
        super().__init__("viewer", run, key)
        self.session = session
        self.prefix = f"searchtrack/{run}"
        self._inbox: queue.SimpleQueue = queue.SimpleQueue()
        self._sub = None
        if subscribe:
            self.subscribe()
        self.world_up = False
        self.world_seen = False

        def on_token(sample) -> None:
            up = sample.kind == zenoh.SampleKind.PUT
            self.world_up = up
            self.world_seen = self.world_seen or up
        self._live_sub = session.liveliness().declare_subscriber(
            f"{self.prefix}/alive/world/**", on_token, history=True)

    def subscribe(self) -> None:
        """Take the members' telemetry from now on (they publish it only from then on: a
        viewer subscribes once it is ready to show it)."""
        if self._sub is None:
            # a channel Zenoh fills on its own thread without Python's lock: a viewer busy
            # drawing never stalls the link it reads from (the router would drop telemetry
            # for it after a millisecond's wait)
            self._sub = self.session.declare_subscriber(
                f"{self.prefix}/telemetry/**", zenoh.handlers.FifoChannel(TELEMETRY_QUEUE))
            threading.Thread(target=self._drain, args=(self._sub,), daemon=True,
                             name="telemetry").start()

    def query(self, key_suffix: str, timeout: float = 5.0):
        """The checked envelope a member serves at ``<prefix>/<key_suffix>``, or None."""
        for reply in self.session.get(f"{self.prefix}/{key_suffix}", timeout=timeout):
            if reply.ok is None:
                continue
            try:
                return decode(reply.ok.payload.to_bytes(), self.key, self.run)
            except MessageError as exc:
                self.rejected += 1
                self.reasons[str(exc)] += 1
        return None

    def _put(self, dest, data: bytes) -> None:
        raise RuntimeError("a viewer sends nothing to the run")

    def _get(self, timeout: float) -> bytes | None:
        try:
            return self._inbox.get(timeout=timeout)
        except queue.Empty:
            return None

    def _drain(self, sub) -> None:
        """The reader thread: blocks in Zenoh's channel (outside Python's lock) and moves
        each sample to the inbox; ends when the subscriber is undeclared."""
        put = self._inbox.put
        while True:
            try:
                sample = sub.recv()
            except Exception:          # the channel closed (undeclared, session closed)
                return
            put(sample.payload.to_bytes())

    def close(self) -> None:
        # the telemetry subscriber is not undeclared here: its reader thread is blocked in
        # it; closing the session closes its channel, which ends that thread
        self._live_sub.undeclare()
        self.session.close()
