"""Measurements of the transport (used by ``searchtrack bench comms``): the comms layer
(encode + sign + Zenoh + verify + decode) against raw zenoh-python bytes, two processes.

``echo_main`` runs in the peer process: it echoes every message back, through the comms
layer (``mode="comms"``) or as raw bytes (``mode="raw"``).
"""

from __future__ import annotations

import queue
import statistics
import subprocess
import sys
import time

import numpy as np
import zenoh

from comms.messages import Plan, SensorSpec, Shutdown
from comms.zenoh_transport import ZenohEndpoint, make_config

__all__ = ["bench_transport", "echo_main"]

_PREFIX = "searchtrack"


def _plan(horizon: int = 3) -> Plan:
    t = horizon + 1
    return Plan(step=1, agent=0, round=0, controls=np.zeros(t), poses=np.zeros((t, 3)),
                corners=np.zeros((t, 4, 2)), individual_cost=20.0,
                sensor=SensorSpec("bearing", 0.1, 0.05, 100.0, 0.785))


def echo_main(mode: str, connect: str, run: str, key_hex: str) -> None:
    """Peer process: echo until a Shutdown (comms) or an empty payload (raw) arrives."""
    conf = make_config("client", connect=[connect])
    if mode == "comms":
        ep = ZenohEndpoint(1, run, bytes.fromhex(key_hex), conf)
        try:
            while True:
                env = ep.recv(30.0)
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
            data = inbox.get(timeout=30.0)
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
    return subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.DEVNULL)


def bench_transport(port: int, run: str, key: bytes, messages: int = 2000,
                    pings: int = 300) -> dict:
    """Echo throughput [msgs/s] and round-trip time [ms] of a Plan-sized message through the
    comms layer and through raw Zenoh, between this process and a peer process."""
    endpoint = f"tcp/127.0.0.1:{port}"
    out: dict = {}
    # --- the comms layer -------------------------------------------------------------------
    ep = ZenohEndpoint(0, run, key, make_config("router", listen=[endpoint]))
    peer = _peer("comms", endpoint, run, key)
    try:
        msg = _plan()
        size = 0
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:       # wait until the peer echoes
            size = ep.send(1, msg, 0.0)
            if ep.recv(0.2) is not None:
                break
        while ep.recv(0.2) is not None:
            pass
        rtts = []
        for i in range(pings):
            t0 = time.perf_counter()
            ep.send(1, msg, float(i))
            if ep.recv(5.0) is None:
                raise RuntimeError("comms echo lost a ping")
            rtts.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        for i in range(messages):
            ep.send(1, msg, float(i))
        got = 0
        while got < messages and ep.recv(5.0) is not None:
            got += 1
        elapsed = time.perf_counter() - t0
        out["comms"] = {"msgs_per_s": got / elapsed, "rtt_ms": statistics.median(rtts) * 1e3,
                        "bytes": size, "received": got}
        ep.send(1, Shutdown("bench done"), 0.0)
        peer.wait(timeout=30)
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
    try:
        data = b"x" * out["comms"]["bytes"]
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:
            pub.put(data)
            try:
                inbox.get(timeout=0.2)
                break
            except queue.Empty:
                continue
        while True:
            try:
                inbox.get(timeout=0.2)
            except queue.Empty:
                break
        rtts = []
        for _ in range(pings):
            t0 = time.perf_counter()
            pub.put(data)
            inbox.get(timeout=5.0)
            rtts.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        for _ in range(messages):
            pub.put(data)
        for _ in range(messages):
            inbox.get(timeout=5.0)
        elapsed = time.perf_counter() - t0
        out["raw"] = {"msgs_per_s": messages / elapsed, "rtt_ms": statistics.median(rtts) * 1e3,
                      "bytes": len(data), "received": messages}
        pub.put(b"")
        peer.wait(timeout=30)
    finally:
        if peer.poll() is None:
            peer.kill()
        sub.undeclare()
        pub.undeclare()
        session.close()
    out["throughput_ratio"] = out["comms"]["msgs_per_s"] / out["raw"]["msgs_per_s"]
    out["rtt_ratio"] = out["comms"]["rtt_ms"] / out["raw"]["rtt_ms"]
    return out
