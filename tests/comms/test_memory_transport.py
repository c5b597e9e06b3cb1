"""Tests of the endpoint contract (comms/base.py) over the in-memory transport
(comms/memory.py): routing, FIFO order, counters, timeouts, and rejection of bad bytes."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest

from comms.codec import decode, encode, new_run
from comms.memory import MemoryEndpoint, MemoryNetwork
from comms.messages import Control, Hello, Likelihood, SensorSpec, Shutdown

SPEC = SensorSpec("bearing", 0.1, 0.05, 100.0, math.pi / 4)


def _net(m: int = 3) -> MemoryNetwork:
    return MemoryNetwork(m, *new_run())


def _lik(agent: int, step: int = 0) -> Likelihood:
    return Likelihood(step=step, agent=agent, pose=np.array([1.0, 2.0, 0.5]), roll=0.0,
                      z=math.nan, sensor=SPEC)


def test_point_to_point_routing_and_fifo_order():
    """A message to a node reaches only that node, in the order sent, with its src and seq."""
    net = _net()
    w, a0, a1, a2 = (net.endpoint(n) for n in ("world", 0, 1, 2))
    for k in range(5):
        w.send(1, Control(step=k, agent=1, u=0.01 * k), time=k + 0.5)
    got = [a1.recv(1.0) for _ in range(5)]
    assert [e.msg.step for e in got] == list(range(5))
    assert [e.seq for e in got] == list(range(5))
    assert all(e.src == "world" for e in got)
    assert [e.time for e in got] == [k + 0.5 for k in range(5)]
    assert a0.recv(0.01) is None and a2.recv(0.01) is None and w.recv(0.01) is None


def test_team_broadcast_reaches_every_agent_but_the_sender():
    """'team' delivers to every agent except the sender, and never to the world."""
    net = _net(4)
    eps = {n: net.endpoint(n) for n in ("world", 0, 1, 2, 3)}
    eps[2].send("team", _lik(2), time=1.5, pos=(10.0, 20.0))
    for j in (0, 1, 3):
        env = eps[j].recv(1.0)
        assert env is not None and env.src == 2 and env.pos == (10.0, 20.0)
        assert env.msg.agent == 2
    assert eps[2].recv(0.01) is None
    assert eps["world"].recv(0.01) is None


def test_counters_track_sent_and_received():
    """sent_msgs, sent_bytes (the real encoded sizes), seq and received count every message."""
    net = _net(2)
    a0, a1 = net.endpoint(0), net.endpoint(1)
    sizes = [a0.send(1, Hello(agent=0, pid=123), 0.0), a0.send(1, _lik(0), 0.5),
             a0.send("team", Shutdown(reason="x" * 50), 1.0)]
    assert a0.sent_msgs == 3 and a0.seq == 3
    assert a0.sent_bytes == sum(sizes)
    envs = [a1.recv(1.0) for _ in range(3)]
    assert [e.size for e in envs] == sizes
    assert a1.received == 3 and a1.rejected == 0


def test_recv_times_out_with_none():
    """recv returns None when nothing arrives within the timeout."""
    assert _net().endpoint(0).recv(0.05) is None


def test_unknown_node_is_refused():
    """An endpoint for a node outside the network raises KeyError."""
    with pytest.raises(KeyError):
        _net(2).endpoint(5)


def test_sizes_equal_the_codec_bytes():
    """The size an endpoint reports is len(encode(...)) of the same message and envelope."""
    net = _net(2)
    a0 = net.endpoint(0)
    msg = _lik(0, 4)
    size = a0.send(1, msg, 2.5, (3.0, 4.0))
    assert size == len(encode(msg, net.key, net.run, 0, 0, 2.5, (3.0, 4.0)))


def test_recv_across_threads():
    """A receiver blocked in recv gets a message sent from another thread."""
    net = _net(2)
    a0, a1 = net.endpoint(0), net.endpoint(1)
    out = []
    t = threading.Thread(target=lambda: out.append(a1.recv(5.0)))
    t.start()
    a0.send(1, Control(step=3, agent=0, u=0.1), 3.5)
    t.join(10.0)
    assert out and out[0] is not None and out[0].msg.step == 3


def _bad(net: MemoryNetwork) -> dict:
    other_run, other_key = new_run()
    good = encode(_lik(0), net.key, net.run, 0, 0, 0.5)
    return {
        "garbage": b"\x93garbage\xff\x00",
        "empty": b"",
        "truncated": good[:-7],
        "wrong-key": encode(_lik(0), b"\x02" * 32, net.run, 0, 0, 0.5),
        "other-run": encode(_lik(0), other_key, other_run, 0, 0, 0.5),
        "other-run-same-key": encode(_lik(0), net.key, other_run, 0, 0, 0.5),
    }


@pytest.mark.parametrize("dest", [1, "team"], ids=["to-node", "to-team"])
def test_injected_bad_bytes_are_skipped_counted_and_valid_ones_still_received(dest):
    """recv skips garbage, forged and foreign messages, counts each in rejected with a reason,
    and still returns the valid message sent after them."""
    net = _net(3)
    a0, a1 = net.endpoint(0), net.endpoint(1)
    bad = _bad(net)
    for data in bad.values():
        a0.inject(dest, data)
    a0.send(dest, Control(step=9, agent=0, u=0.05), 9.5)
    env = a1.recv(1.0)
    assert env is not None and isinstance(env.msg, Control) and env.msg.step == 9
    assert a1.rejected == len(bad)
    assert sum(a1.reasons.values()) == len(bad)
    text = " ".join(a1.reasons)
    assert "authentication" in text
    assert "run" in text
    assert "msgpack" in text or "envelope" in text
    assert a1.received == 1
    assert a1.recv(0.01) is None


def test_own_echo_is_skipped():
    """A message whose src is the receiving node itself is not returned (broadcast echo)."""
    net = _net(2)
    a0 = net.endpoint(0)
    a0.inject(0, encode(_lik(0), net.key, net.run, 0, 0, 0.0))
    a0.inject(0, encode(_lik(1), net.key, net.run, 1, 0, 0.0))
    env = a0.recv(0.5)
    assert env is not None and env.src == 1
    assert a0.rejected == 0


def test_memory_endpoint_is_an_endpoint_and_closes():
    """A MemoryEndpoint works as a context manager (close is a no-op)."""
    net = _net(2)
    with net.endpoint(0) as a0:
        assert isinstance(a0, MemoryEndpoint)
        a0.send(1, Hello(agent=0, pid=1), 0.0)
    env = net.endpoint(1).recv(0.5)
    assert decode(encode(env.msg, net.key, net.run, 0, 0, 0.0), net.key, net.run).msg == env.msg




def test_a_message_taken_twice_is_dropped_and_counted():
    """The same bytes delivered twice (a transport's recovery overlapping a live delivery, or
    a captured message replayed) are taken once; the copy is counted with its reason. A
    node's bookkeeping is numbered apart from its own messages, and a restarted node numbers
    on above its earlier lives, so neither is mistaken for a copy."""
    net = _net()
    a0, a1 = net.endpoint(0), net.endpoint(1)
    data = encode(Control(step=3, agent=0, u=0.1), net.key, net.run, 0, 7, 3.5)
    a0.inject(1, data)
    a0.inject(1, data)
    assert a1.recv(0.1).seq == 7
    assert a1.recv(0.05) is None
    assert a1.rejected == 1 and a1.reasons["a message already taken (duplicate or replay)"] == 1
    a0.send(1, Control(step=3, agent=0, u=0.2), 3.5)                  # seq 0: not a copy
    a0.send(1, Hello(agent=0, pid=1), 0.0, side=True)                 # bookkeeping range
    a0.renumber(9)                                                    # restarted at step 9
    a0.send(1, Control(step=9, agent=0, u=0.3), 9.5)
    got = [a1.recv(0.1) for _ in range(3)]
    assert got[0].seq == 0 and got[1].seq >= 1 << 32 and got[2].seq == 9 << 20
    assert a1.rejected == 1
