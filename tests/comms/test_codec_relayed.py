"""The Relayed message (comms.relay): its wire bytes pinned like every other kind's, a round
trip that keeps each copy's bytes as they were, and the checks decode applies to its copies
(the copies' own signatures are the receiver's to check: agents/runtime.py)."""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest
from codec_cases import KEY, RUN, _open, _sign

from comms.codec import MessageError, decode, encode
from comms.messages import Likelihood, Relayed, SensorSpec
from comms.schema import MAX_COPY_BYTES

GOLDEN_KEY, GOLDEN_RUN = bytes(range(32)), "0123456789ab"
SPEC = SensorSpec(kind="bearing", p_miss=0.1, sigma=0.05, altitude=100.0, fov=math.pi / 4)
LIK = Likelihood(step=5, agent=2, pose=np.array([100.0, 1.0, -2.0]), roll=0.2, z=-0.75,
                 sensor=SPEC)


def _inner(key=GOLDEN_KEY, run=GOLDEN_RUN) -> bytes:
    """Agent 2's likelihood of step 5 as it sent it (sequence 17, at 5.5 s)."""
    return encode(LIK, key, run, 2, 17, 5.5, (100.0, 1.0))


def test_relayed_bytes_are_pinned():
    """(size, first 32 hex digits of the SHA-256) of a Relayed holding two copies and of an
    empty one (the mark a relay sends when it has nothing to forward), HMAC-signed."""
    inner = _inner()
    assert (len(inner), hashlib.sha256(inner).hexdigest()[:32]) == (
        286, "fa99e32976dd16c38e67be5132b35a14")
    full = Relayed(step=5, agent=1, copies=((5.5, inner), (5.75, inner[:40])))
    empty = Relayed(step=5, agent=1, copies=())
    for msg, pinned in ((full, (491, "0d89c0619528629a9bc764aa7f92c602")),
                        (empty, (139, "d41bb904d7882e4bb40297a721a6e200"))):
        data = encode(msg, GOLDEN_KEY, GOLDEN_RUN, 1, 9, 6.0, (3.0, -4.5))
        assert (len(data), hashlib.sha256(data).hexdigest()[:32]) == pinned
    body = _open(encode(full, GOLDEN_KEY, GOLDEN_RUN, 1, 9, 6.0, None))["body"]
    assert list(body) == ["step", "agent", "copies"]
    assert body["copies"] == [[5.5, inner], [5.75, inner[:40]]]


def test_relayed_round_trip_keeps_each_copy_as_it_was():
    inner = _inner(KEY, RUN)
    data = encode(Relayed(step=3, agent=1, copies=((3.5, inner), (3.0, b"x"))), KEY, RUN, 1,
                  4, 4.0, (1.0, 2.0))
    env = decode(data, KEY, RUN)
    assert env.msg.step == 3 and env.msg.agent == 1 and env.src == 1
    assert env.msg.copies == ((3.5, inner), (3.0, b"x"))
    assert decode(env.msg.copies[0][1], KEY, RUN).msg.agent == 2     # the author's, intact


@pytest.mark.parametrize("copies, reason", [
    ("nope", "copies: must be a list"),
    ([[1.0]], r"copies\[0\]: must be a \[time, bytes\] pair"),
    ([[1.0, "text"]], r"copies\[0\]: must be a \[time, bytes\] pair"),
    ([[True, b"x"]], r"copies\[0\]: must be a \[time, bytes\] pair"),
    ([[0.5, b"x"], [-1.0, b"x"]], r"copies\[1\]: time -1\.0 must be finite, >= 0"),
    ([[1.0, b""]], r"copies\[0\]: 0 bytes"),
    ([[1.0, b"x" * (MAX_COPY_BYTES + 1)]], rf"copies\[0\]: {MAX_COPY_BYTES + 1} bytes"),
])
def test_bad_copies_are_a_message_error(copies, reason):
    env = _open(encode(Relayed(step=3, agent=1, copies=((1.0, b"x"),)), KEY, RUN, 1, 0, 4.0))
    env["body"]["copies"] = copies
    with pytest.raises(MessageError, match=reason):
        decode(_sign(env), KEY, RUN)
