"""Tests of the wire format (comms/codec.py): round trips of every message type, the envelope's
routing facts, keys and runs of any kind, threads, the caches, and the schema (comms/schema.py)
as the one source of every path."""

from __future__ import annotations

import dataclasses
import hashlib
import hmac

import numpy as np
import pytest
from codec_cases import KEY, MESSAGES, REJOIN_MESSAGES, RUN, _packed, _same
from codec_reference import _assert_same_decoding, _assert_same_encoding

from comms.codec import Envelope, MessageError, decode, encode
from comms.messages import SensorSpec


@pytest.mark.parametrize("name", list(MESSAGES), ids=list(MESSAGES))
def test_round_trip_preserves_every_field(name):
    """decode(encode(msg)) gives back a message of the same type with equal fields."""
    msg = MESSAGES[name]
    env = decode(encode(msg, KEY, RUN, 1, 0, 0.0), KEY, RUN)
    _same(msg, env.msg)


@pytest.mark.parametrize(("src", "seq", "time", "pos"),
                         [(0, 0, 0.0, None), (3, 17, 12.5, (150.0, -20.25)),
                          ("world", 2**40, 1e6, (0.0, 0.0))],
                         ids=["agent0-no-pos", "agent3-pos", "world-big-seq"])
def test_envelope_carries_routing_facts(src, seq, time, pos):
    """The envelope returns src, seq, time, pos as sent, and size == len(wire bytes)."""
    data = encode(MESSAGES["likelihood_value"], KEY, RUN, src, seq, time, pos)
    env = decode(data, KEY, RUN)
    assert isinstance(env, Envelope)
    assert env.src == src and env.seq == seq and env.time == time
    assert env.pos == pos
    assert env.size == len(data)


def test_decode_accepts_bytearray_and_memoryview():
    """decode takes any bytes-like payload (Zenoh hands out various buffer types)."""
    data = encode(MESSAGES["control"], KEY, RUN, 2, 0, 0.5)
    for buf in (bytearray(data), memoryview(data)):
        _same(decode(buf, KEY, RUN).msg, MESSAGES["control"])


def test_encode_rejects_an_unknown_message_type():
    """encode refuses objects that are not messages of the schema."""
    class Bogus:
        KIND = "bogus"

    with pytest.raises(TypeError):
        encode(Bogus(), KEY, RUN, 0, 0, 0.0)


@pytest.mark.parametrize("key", [b"", b"k", bytes(64), bytes(range(65)), b"x" * 100,
                                 bytearray(b"mutable key"), "text"],
                         ids=["empty", "short", "block", "over-block", "long", "bytearray", "str"])
def test_keys_of_any_length_sign_as_hmac_does(key):
    """The cached HMAC states give hmac's tags for keys of any length; a bytearray key works and
    a str key raises TypeError, as with hmac."""
    for msg in (MESSAGES["plan"], MESSAGES["control"]):
        data = _assert_same_encoding(msg, 1, 0, 1.0, None, key=key)
        if data is not None:
            _assert_same_decoding(data, key)
    if isinstance(key, bytes | bytearray):
        data = encode(MESSAGES["hello"], key, RUN, 1, 0, 0.0)
        assert data[-32:] == hmac.new(key, _packed(data), hashlib.sha256).digest()


def test_many_keys_and_runs_stay_correct():
    """More runs and keys than the caches hold: every message still encodes and decodes as the
    reference does (the caches only ever hold what they were filled with)."""
    for i in range(80):
        run, key = f"{i:012x}", bytes([i]) * 32
        data = _assert_same_encoding(MESSAGES["likelihood_coord"], 2, i, 1.5, None, key, run)
        assert decode(data, key, run).seq == i
        _assert_same_decoding(data, key, run)
        with pytest.raises(MessageError, match="authentic"):
            decode(data, bytes([i + 1]) * 32, run)


def test_decode_of_odd_runs_matches_the_reference():
    """A run that is not a string (never a match) is handled as the reference does."""
    data = encode(MESSAGES["plan"], KEY, RUN, 1, 0, 1.0)
    for run in (None, RUN.encode(), 5, [RUN]):
        _assert_same_decoding(data, KEY, run)


def test_sensor_specs_are_never_confused():
    """Specs of equal values but other bits (-0.0, ints for floats), and new specs at reused
    ids, encode as the reference does; a decoded spec of floats re-encodes to its bytes."""
    for _ in range(3):
        for spec in (SensorSpec("range", 0.0, 5.0, 80.0, 0.7),
                     SensorSpec("range", -0.0, 5.0, 80.0, 0.7),
                     SensorSpec("range", 0, 5, 80, 0.7),
                     SensorSpec("bearing", 0.0, 5.0, 80.0, 0.7)):
            msg = dataclasses.replace(MESSAGES["plan"], sensor=spec)
            data = _assert_same_encoding(msg, 1, 0, 1.0, None)
            _assert_same_decoding(data)
            back = decode(data, KEY, RUN).msg
            again = _assert_same_encoding(back, 1, 0, 1.0, None)
            if all(type(getattr(spec, f)) is float for f in ("p_miss", "sigma", "altitude")):
                assert again == data
            del msg, back, spec                 # ids may be reused on the next round


def test_decoded_arrays_are_plain_writeable_float64_copies():
    """Decoded arrays are C-contiguous float64 numpy arrays of the message's shapes, writeable,
    and independent of each other and of any other decoding of the same bytes."""
    data = encode(MESSAGES["plan"], KEY, RUN, 1, 0, 1.0)
    a, b = decode(data, KEY, RUN).msg, decode(data, KEY, RUN).msg
    names = (("controls", (4,)), ("poses", (4, 3)), ("corners", (4, 4, 2)))
    for i, (name, shape) in enumerate(names):
        x = getattr(a, name)
        assert type(x) is np.ndarray and x.dtype == np.float64 and x.shape == shape
        assert x.flags.c_contiguous and x.flags.writeable
        x[...] = -1.0
        for other, _ in names[i + 1:]:           # not yet written: untouched
            np.testing.assert_array_equal(getattr(a, other), getattr(MESSAGES["plan"], other))
        np.testing.assert_array_equal(getattr(b, name), getattr(MESSAGES["plan"], name))
    obs = decode(encode(MESSAGES["observation_value"], KEY, RUN, 1, 0, 1.0), KEY, RUN).msg
    obs.pose[0] = 99.0
    assert obs.next_pose[0] == 2.0 and obs.pose.flags.writeable


@pytest.mark.parametrize("name", list(REJOIN_MESSAGES), ids=list(REJOIN_MESSAGES))
def test_rejoin_kinds_round_trip(name):
    """The rare kinds of a restart ([faults]) decode to equal messages."""
    msg = REJOIN_MESSAGES[name]
    _same(msg, decode(encode(msg, KEY, RUN, 0, 3, 9.0), KEY, RUN).msg)
