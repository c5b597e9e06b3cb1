"""Tests of the Zenoh transport (comms/zenoh_transport.py) on loopback only: a router this test
opens on a free tcp/127.0.0.1 port (multicast scouting off), client endpoints connecting to it,
and a fresh run id per test. Routing, ordering, run isolation, and rejection of bad bytes."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest
import zenoh

from analysis.launch.orchestrator import free_port
from comms.codec import encode, new_run
from comms.messages import Control, Hello, Likelihood, Plan, SensorSpec
from comms.zenoh_transport import ZenohEndpoint, make_config

pytestmark = pytest.mark.processes   # real processes and Zenoh sessions on loopback

SPEC = SensorSpec("bearing", 0.1, 0.05, 100.0, math.pi / 4)


@pytest.fixture
def router():
    """A Zenoh router listening on a free loopback port; yields its endpoint string."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = zenoh.open(make_config("router", listen=[endpoint]))
    try:
        yield endpoint
    finally:
        session.close()


@pytest.fixture
def run():
    """A fresh run id and key."""
    return new_run()


def _client(node, run, endpoint) -> ZenohEndpoint:
    return ZenohEndpoint(node, run[0], run[1], make_config("client", connect=[endpoint]))


def _link_up(sender: ZenohEndpoint, dest, receiver: ZenohEndpoint, limit: float = 15.0) -> None:
    """Ping ``dest`` until ``receiver`` hears it (subscriptions have propagated), then drain."""
    deadline = time.monotonic() + limit
    while time.monotonic() < deadline:
        sender.send(dest, Hello(agent=0, pid=1), 0.0)
        if receiver.recv(0.2) is not None:
            while receiver.recv(0.2) is not None:
                pass
            receiver.received = 0
            return
    raise AssertionError(f"no route from {sender.node} to {receiver.node} within {limit} s")


def _recv_until(ep: ZenohEndpoint, n: int, limit: float = 10.0) -> list:
    out = []
    deadline = time.monotonic() + limit
    while len(out) < n and time.monotonic() < deadline:
        env = ep.recv(0.1)
        if env is not None:
            out.append(env)
    return out


def test_make_config_sets_mode_endpoints_and_no_multicast():
    """make_config writes the mode, the explicit endpoints, and turns multicast scouting off."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    conf = make_config("client", connect=[ep])
    assert '"client"' in conf.get_json("mode")
    assert ep in conf.get_json("connect/endpoints")
    assert conf.get_json("scouting/multicast/enabled") == "false"
    conf = make_config("router", listen=[ep])
    assert ep in conf.get_json("listen/endpoints")


def test_point_to_point_in_order(router, run):
    """Messages to one node arrive there in the order sent, with their envelope facts."""
    w, a0 = _client("world", run, router), _client(0, run, router)
    try:
        _link_up(w, 0, a0)
        for k in range(20):
            w.send(0, Control(step=k, agent=0, u=0.001 * k), k + 0.5)
        got = _recv_until(a0, 20)
        assert [e.msg.step for e in got] == list(range(20))
        assert all(e.src == "world" for e in got)
        assert [e.time for e in got] == [k + 0.5 for k in range(20)]
        assert a0.rejected == 0
    finally:
        a0.close()
        w.close()


def test_team_broadcast_skips_the_sender_and_the_world(router, run):
    """A 'team' message reaches every other agent once; the sender's echo is skipped and the
    world does not get it."""
    w, a0, a1, a2 = (_client(n, run, router) for n in ("world", 0, 1, 2))
    try:
        for a in (a0, a2):
            _link_up(a1, "team", a)
        _link_up(a1, "world", w)
        for e in (a0, a1, a2, w):             # every ping of the link-ups, everywhere
            while e.recv(0.2) is not None:
                pass
        lik = Likelihood(step=4, agent=1, pose=np.array([5.0, 6.0, 0.1]), roll=0.05, z=0.3,
                         sensor=SPEC)
        a1.send("team", lik, 4.5, (5.0, 6.0))
        for a in (a0, a2):
            got = _recv_until(a, 1)
            assert len(got) == 1 and got[0].src == 1 and got[0].msg.z == 0.3
            assert got[0].pos == (5.0, 6.0)
        assert a1.recv(0.5) is None
        assert w.recv(0.5) is None
    finally:
        for e in (a0, a1, a2, w):
            e.close()


def test_runs_are_isolated_by_key_prefix(router, run):
    """An endpoint of another run on the same router never sees this run's messages."""
    other = new_run()
    w, a0 = _client("world", run, router), _client(0, run, router)
    stranger = _client(0, other, router)
    try:
        _link_up(w, 0, a0)
        w.send(0, Control(step=1, agent=0, u=0.0), 1.5)
        assert len(_recv_until(a0, 1)) == 1
        assert stranger.recv(0.5) is None
        assert stranger.rejected == 0
    finally:
        for e in (a0, w, stranger):
            e.close()


def _plan() -> Plan:
    return Plan(step=0, agent=1, round=0, controls=np.zeros(4), poses=np.zeros((4, 3)),
                corners=np.zeros((4, 4, 2)), individual_cost=1.0, sensor=SPEC)


@pytest.mark.parametrize("key_suffix", ["to/a0", "to/team"], ids=["to-node", "to-team"])
def test_bad_bytes_are_rejected_and_valid_ones_still_received(router, run, key_suffix):
    """Garbage, a message signed with a wrong key and one of another run published raw on a
    node's key are skipped by recv and counted with reasons; a valid message sent after them
    is still received."""
    w, a0 = _client("world", run, router), _client(0, run, router)
    try:
        _link_up(w, 0, a0)
        _link_up(w, "team", a0)
        other_run, other_key = new_run()
        bad = [b"\x00garbage\xff" * 3, b"",
               encode(_plan(), b"\x03" * 32, run[0], "world", 0, 0.0),
               encode(_plan(), other_key, other_run, "world", 0, 0.0),
               encode(_plan(), run[1], run[0], "world", 0, 0.0)[:-3]]
        for data in bad:
            w.raw_put(key_suffix, data)
        w.send(0, Control(step=5, agent=0, u=0.1), 5.5)
        got = _recv_until(a0, 1)
        assert len(got) == 1 and isinstance(got[0].msg, Control) and got[0].msg.step == 5
        deadline = time.monotonic() + 10.0
        while a0.rejected < len(bad) and time.monotonic() < deadline:
            assert a0.recv(0.1) is None
        assert a0.rejected == len(bad)
        assert sum(a0.reasons.values()) == len(bad)
        text = " ".join(a0.reasons)
        assert "authentication" in text and "msgpack" in text
        assert a0.received == 1
    finally:
        a0.close()
        w.close()


def test_a_burst_arrives_complete_and_in_order(router, run):
    """Plans sent back to back to a node and to the team (reliable, blocking) all arrive, each
    key's in the order sent, with their bytes intact."""
    w, a0, a1 = (_client(n, run, router) for n in ("world", 0, 1))
    try:
        _link_up(w, 0, a0)
        _link_up(a1, "team", a0)
        n = 1500
        for k in range(n):
            w.send(0, Control(step=k, agent=0, u=0.0), k + 0.5)
            a1.send("team", dataclasses.replace(_plan(), step=k), k + 0.25)
        got = _recv_until(a0, 2 * n, limit=60.0)
        controls = [e.msg.step for e in got if isinstance(e.msg, Control)]
        plans = [e.msg for e in got if isinstance(e.msg, Plan)]
        assert controls == list(range(n))
        assert [p.step for p in plans] == list(range(n))
        np.testing.assert_array_equal(plans[-1].corners, _plan().corners)
        assert a0.rejected == 0 and a0.received == 2 * n
    finally:
        for e in (a0, a1, w):
            e.close()


def test_endpoint_closes_cleanly(router, run):
    """An endpoint used as a context manager closes its session without error."""
    with _client(0, run, router) as a0:
        a0.send("world", Hello(agent=0, pid=1), 0.0)


def test_a_zenoh_config_file_overrides_only_what_it_names(tmp_path):
    """--zenoh-config: the file's settings (here a lease and gossip) apply; the mode, the
    endpoints, scouting off and shared memory off stay; JSON5 comments, bare keys, single
    quotes and trailing commas are read."""
    from comms.zenoh_transport import make_config, read_json5

    f = tmp_path / "z.json5"
    f.write_text("// override\n{ transport: { link: { tx: { lease: 3000, }, }, },\n"
                 "  'scouting': { \"gossip\": { enabled: false } }, /* done */ }\n")
    conf = make_config("client", connect=["tcp/127.0.0.1:7447"], config_file=str(f))
    assert conf.get_json("mode") == '"client"'
    assert conf.get_json("scouting/multicast/enabled") == "false"
    assert conf.get_json("transport/shared_memory/enabled") == "false"
    assert conf.get_json("connect/endpoints") == '["tcp/127.0.0.1:7447"]'
    assert conf.get_json("transport/link/tx/lease") == "3000"
    assert conf.get_json("scouting/gossip/enabled") == "false"
    assert read_json5("[1, 'a', {b: null,},]") == [1, "a", {"b": None}]
    with pytest.raises(ValueError, match="JSON5"):
        read_json5("{a: }")
