"""Measurements of the transport (used by ``searchtrack bench comms``): the comms layer
(encode + sign + Zenoh + verify + decode) against raw zenoh-python bytes, two processes, and
the in-process cost of encode and decode of each kind of message.

``echo_main`` runs in the peer process: it echoes every message back, through the comms
layer (``mode="comms"``) or as raw bytes (``mode="raw"``). Both paths are measured alike: a
link-up, a warm-up burst, ``pings`` round trips one at a time (median RTT), then ``messages``
sent back to back and their echoes awaited (throughput). Every wait has a generous timeout, so
a loaded machine gives slow figures rather than none; the comms layer is reliable (a lost echo
is an error), raw Zenoh publishes with its defaults (best effort, drop when the queue is full),
so its lost echoes are counted (``lost``) rather than awaited.
"""

from __future__ import annotations

import math
import queue
import statistics
import subprocess
import sys
import time

import numpy as np
import zenoh

from comms.codec import decode, encode
from comms.messages import (
    Control,
    Hello,
    Likelihood,
    Observation,
    Plan,
    SensorSpec,
    Shutdown,
    Start,
    StepRecord,
)
from comms.zenoh_transport import ZenohEndpoint, make_config

__all__ = ["bench_liveliness", "bench_transport", "codec_costs", "echo_main"]

_PREFIX = "searchtrack"
_WAIT = 30.0        # [s] the longest wait for one echo before the benchmark gives up
_WARMUP = 200       # messages echoed back to back before anything is timed
_IDLE = 2.0         # [s] of silence after which a lossy path's missing echoes count as lost

_SPEC = SensorSpec("bearing", 0.1, 0.05, 100.0, 0.785)


def _plan(horizon: int = 3) -> Plan:
    t = horizon + 1
    return Plan(step=1, agent=0, round=0, controls=np.zeros(t), poses=np.zeros((t, 3)),
                corners=np.zeros((t, 4, 2)), individual_cost=20.0, sensor=_SPEC)


def _samples() -> dict:
    """A typical message of each kind (the plan is the one the echo benchmark sends)."""
    pose = np.array([120.0, 80.0, 0.5])
    return {
        "observation": Observation(step=12, agent=1, pose=pose, roll=0.1, z=0.25,
                                   next_pose=np.array([121.0, 81.0, 0.55])),
        "control": Control(step=12, agent=1, u=0.05),
        "likelihood": Likelihood(step=12, agent=1, pose=pose, roll=0.1, z=math.nan,
                                 sensor=_SPEC, coordinate=(0, 2)),
        "plan": _plan(),
        "start": Start(poses=np.zeros((4, 3))),
        "step_record": StepRecord(step=12, agent=1, record={"entropy": 1.5, "fused": [0, 1, 2]},
                                  timing={"plan_s": 0.01}),
        "hello": Hello(agent=1, pid=4242),
        "shutdown": Shutdown(reason="done"),
    }


def codec_costs(run: str, key: bytes, number: int = 2000, repeat: int = 5) -> dict:
    """Encode and decode time [µs per call, best of ``repeat`` runs of ``number`` calls] and
    wire size [bytes] of a typical message of each kind, in this process."""
    out: dict = {"encode_us": {}, "decode_us": {}, "bytes": {}}
    for kind, msg in _samples().items():
        data = encode(msg, key, run, 1, 1000, 12.5, (120.0, 80.0))
        decode(data, key, run)
        best_enc = best_dec = math.inf
        for _ in range(repeat):
            t0 = time.perf_counter()
            for i in range(number):
                encode(msg, key, run, 1, i, 12.5, (120.0, 80.0))
            t1 = time.perf_counter()
            for _ in range(number):
                decode(data, key, run)
            t2 = time.perf_counter()
            best_enc, best_dec = min(best_enc, t1 - t0), min(best_dec, t2 - t1)
        out["encode_us"][kind] = best_enc / number * 1e6
        out["decode_us"][kind] = best_dec / number * 1e6
        out["bytes"][kind] = len(data)
    return out


def echo_main(mode: str, connect: str, run: str, key_hex: str) -> None:
    """Peer process: echo until a Shutdown (comms) or an empty payload (raw) arrives, or
    nothing arrives for a while."""
    conf = make_config("client", connect=[connect])
    if mode == "comms":
        ep = ZenohEndpoint(1, run, bytes.fromhex(key_hex), conf)
        try:
            while True:
                env = ep.recv(2 * _WAIT)
                if env is None or isinstance(env.msg, Shutdown):
                    break
                ep.send(0, env.msg, env.time)
        finally:
            ep.close()
        return
    session = zenoh.open(conf)
    inbox: queue.SimpleQueue = queue.SimpleQueue()
    sub = session.declare_subscriber(f"{_PREFIX}/{run}/raw/to1",
                                     lambda s: inbox.put(s.payload.to_bytes()))
    pub = session.declare_publisher(f"{_PREFIX}/{run}/raw/to0")
    try:
        while True:
            try:
                data = inbox.get(timeout=2 * _WAIT)
            except queue.Empty:
                break
            if not data:
                break
            pub.put(data)
    finally:
        sub.undeclare()
        pub.undeclare()
        session.close()


def _peer(mode: str, endpoint: str, run: str, key: bytes) -> subprocess.Popen:
    code = ("from comms.zenoh_bench import echo_main; "
            f"echo_main({mode!r}, {endpoint!r}, {run!r}, {key.hex()!r})")
    return subprocess.Popen([sys.executable, "-P", "-c", code], stdin=subprocess.DEVNULL)


def _measure(send, recv, messages: int, pings: int, what: str, lossy: bool = False) -> dict:
    """Link-up, warm-up, RTTs and throughput of an echo through ``send()`` and
    ``recv(timeout)`` (None if nothing came). ``lossy``: the path may drop messages (raw Zenoh
    publishes best effort and drops when its queue is full), so a missing echo is counted
    after ``_IDLE`` seconds of silence instead of failing the benchmark; the throughput is then
    that of the echoes received, up to the last one."""
    deadline = time.monotonic() + _WAIT
    while True:                                  # until the peer echoes (routes are up)
        send()
        if recv(0.2) is not None:
            break
        if time.monotonic() > deadline:
            raise RuntimeError(f"{what}: no echo within {_WAIT:.0f} s")
    while recv(0.2) is not None:
        pass
    wait = _IDLE if lossy else _WAIT

    def echoes(n: int) -> tuple[int, float]:
        """How many of ``n`` echoes came, and when the last one did."""
        got, last = 0, time.perf_counter()
        while got < n and recv(wait) is not None:
            got += 1
            last = time.perf_counter()
        if got < n and not lossy:
            raise RuntimeError(f"{what}: {n - got} of {n} echoes lost")
        return got, last

    for _ in range(_WARMUP):
        send()
    echoes(_WARMUP)
    rtts = []
    lost = 0
    for _ in range(pings):
        t0 = time.perf_counter()
        send()
        if recv(wait) is None:
            if not lossy:
                raise RuntimeError(f"{what}: a ping got no echo within {wait:.0f} s")
            lost += 1
            continue
        rtts.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    for _ in range(messages):
        send()
    got, last = echoes(messages)
    if not rtts or not got:
        raise RuntimeError(f"{what}: no echoes")
    out = {"msgs_per_s": got / (last - t0), "rtt_ms": statistics.median(rtts) * 1e3,
           "received": got}
    if lossy:
        out["lost"] = lost + messages - got
    return out


def bench_transport(port: int, run: str, key: bytes, messages: int = 2000,
                    pings: int = 300) -> dict:
    """Echo throughput [msgs/s] and round-trip time [ms] of a Plan-sized message through the
    comms layer and through raw Zenoh, between this process and a peer process; and the
    in-process encode and decode cost of each kind of message (see :func:`codec_costs`)."""
    endpoint = f"tcp/127.0.0.1:{port}"
    out: dict = codec_costs(run, key)
    # --- the comms layer -------------------------------------------------------------------
    ep = ZenohEndpoint(0, run, key, make_config("router", listen=[endpoint]))
    peer = _peer("comms", endpoint, run, key)
    try:
        msg = _plan()
        size = len(encode(msg, key, run, 0, 0, 0.0))
        ticks = iter(range(1 << 62))
        out["comms"] = _measure(lambda: ep.send(1, msg, float(next(ticks))), ep.recv,
                                messages, pings, "comms echo")
        out["comms"]["bytes"] = size
        ep.send(1, Shutdown("bench done"), 0.0)
        peer.wait(timeout=_WAIT)
    finally:
        if peer.poll() is None:
            peer.kill()
        ep.close()
    # --- raw zenoh-python, the same bytes -------------------------------------------------
    session = zenoh.open(make_config("router", listen=[endpoint]))
    inbox: queue.SimpleQueue = queue.SimpleQueue()
    sub = session.declare_subscriber(f"{_PREFIX}/{run}/raw/to0",
                                     lambda s: inbox.put(s.payload.to_bytes()))
    pub = session.declare_publisher(f"{_PREFIX}/{run}/raw/to1")
    peer = _peer("raw", endpoint, run, key)

    def take(timeout: float) -> bytes | None:
        try:
            return inbox.get(timeout=timeout)
        except queue.Empty:
            return None

    try:
        data = b"x" * size
        out["raw"] = _measure(lambda: pub.put(data), take, messages, pings, "raw echo",
                              lossy=True)
        out["raw"]["bytes"] = len(data)
        pub.put(b"")
        peer.wait(timeout=_WAIT)
    finally:
        if peer.poll() is None:
            peer.kill()
        sub.undeclare()
        pub.undeclare()
        session.close()
    out["throughput_ratio"] = out["comms"]["msgs_per_s"] / out["raw"]["msgs_per_s"]
    out["rtt_ratio"] = out["comms"]["rtt_ms"] / out["raw"]["rtt_ms"]
    return out


_TOKEN_CHILD = """
import sys, time
from comms.zenoh_transport import ZenohEndpoint, make_config
node, mode, endpoint = sys.argv[1], sys.argv[2], sys.argv[3]
conf = make_config(mode, listen=[endpoint] if mode == "router" else None,
                   connect=[endpoint] if mode == "client" else None)
ep = ZenohEndpoint(int(node) if node.isdigit() else node, sys.argv[4], b"k" * 32, conf)
print("up", flush=True)
time.sleep(120)
"""


def bench_liveliness(port_of, run: str, kills: int = 20) -> dict:
    """Crash detection by liveliness: ``kills`` times, a child process holding a token is
    killed with SIGKILL, and the time from the kill to this process's DELETE of its token is
    measured [ms]. Two directions: an agent (a Zenoh client of this process's router) as the
    world sees it, and the world (a router this process is a client of) as an agent sees it.
    ``port_of()`` gives a free loopback port."""
    import signal

    out = {}
    for name, child_node, child_mode, my_node, my_mode in (
            ("agent killed, seen by the world", "1", "client", "world", "router"),
            ("world killed, seen by an agent", "world", "router", 0, "client")):
        times = []
        for _ in range(kills):
            endpoint = f"tcp/127.0.0.1:{port_of()}"
            me = None
            if my_mode == "router":
                me = ZenohEndpoint(my_node, run, b"k" * 32,
                                   make_config("router", listen=[endpoint]))
            child = subprocess.Popen([sys.executable, "-P", "-c", _TOKEN_CHILD, child_node,
                                      child_mode, endpoint, run], stdout=subprocess.PIPE,
                                     text=True)
            try:
                child.stdout.readline()
                if me is None:
                    me = ZenohEndpoint(my_node, run, b"k" * 32,
                                       make_config("client", connect=[endpoint]))
                deadline = time.monotonic() + _WAIT
                while not any(p.alive and p.pid == child.pid for p in me.presence()):
                    if time.monotonic() > deadline:
                        raise RuntimeError("the child's token never appeared")
                    time.sleep(0.002)
                t0 = time.perf_counter()
                child.send_signal(signal.SIGKILL)
                while not any(not p.alive and p.pid == child.pid for p in me.presence()):
                    if time.perf_counter() - t0 > _WAIT:
                        raise RuntimeError("the child's token never went")
                    time.sleep(0.0005)
                times.append((time.perf_counter() - t0) * 1e3)
            finally:
                child.kill()
                child.wait()
                if me is not None:
                    me.close()
        times.sort()
        out[name] = {"kills": kills, "median_ms": statistics.median(times),
                     "p95_ms": times[min(len(times) - 1, math.ceil(0.95 * len(times)) - 1)],
                     "max_ms": times[-1]}
    return out
