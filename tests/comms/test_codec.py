"""Tests of the wire format (comms/codec.py): round trips of every message type, the envelope's
routing facts, and rejection (MessageError, never anything else) of bad, forged, foreign or
malformed bytes."""

from __future__ import annotations

import dataclasses
import hashlib
import hmac
import math

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from comms.codec import Envelope, MessageError, decode, encode, new_run
from comms.messages import (
    SCHEMA_VERSION,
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

RUN, KEY = new_run()
SPEC = SensorSpec(kind="bearing", p_miss=0.1, sigma=0.05, altitude=100.0, fov=math.pi / 4)


def _plan(t: int = 4, seed: int = 0) -> Plan:
    rng = np.random.default_rng(seed)
    poses = np.column_stack([rng.uniform(0, 300, t), rng.uniform(0, 300, t),
                             rng.uniform(-math.pi, math.pi, t)])
    return Plan(step=7, agent=1, round=2, controls=rng.uniform(-0.2, 0.2, t), poses=poses,
                corners=rng.uniform(0, 300, (t, 4, 2)), individual_cost=3.25, sensor=SPEC,
                moved=False)


MESSAGES = {
    "observation_nan": Observation(step=3, agent=1, pose=np.array([10.0, 20.0, 0.5]),
                                   roll=0.1, z=math.nan, next_pose=np.array([11.0, 21.0, 0.6])),
    "observation_value": Observation(step=0, agent=0, pose=np.array([1.5, -2.0, -3.1]),
                                     roll=-0.3, z=1.234, next_pose=np.array([2.0, 3.0, 3.1])),
    "control": Control(step=12, agent=2, u=-0.125),
    "likelihood_nan": Likelihood(step=5, agent=0, pose=np.array([0.0, 1.0, 2.0]), roll=0.0,
                                 z=math.nan, sensor=SPEC),
    "likelihood_value": Likelihood(step=5, agent=3, pose=np.array([100.0, 1.0, -2.0]),
                                   roll=0.2, z=-0.75,
                                   sensor=SensorSpec("range", 0.0, 5.0, 80.0, 0.7)),
    "likelihood_coord": Likelihood(step=7, agent=1, pose=np.array([3.0, 4.0, 0.5]), roll=0.1,
                                   z=0.25, sensor=SPEC, coordinate=(2, 3)),
    "likelihood_no_recipients": Likelihood(step=7, agent=1, pose=np.array([3.0, 4.0, 0.5]),
                                           roll=0.1, z=math.nan, sensor=SPEC, coordinate=()),
    "plan": _plan(),
    "plan_horizon0": _plan(t=1, seed=1),
    "start": Start(poses=np.array([[60.0, 60.0, math.pi / 2], [140.0, 60.0, math.pi / 2]])),
    "hello": Hello(agent=1, pid=4242),
    "step_record": StepRecord(step=2, agent=1,
                              record={"entropy": 1.5, "fused": [0, 1], "plan": [0.1, -0.2],
                                      "mean": [1.0, 2.0], "collapsed": False, "map": None},
                              timing={"plan_s": 0.01, "agent": 1}),
    "shutdown": Shutdown(reason="done"),
}


def _same(a, b) -> None:
    """Assert two messages of the same type hold equal fields (arrays elementwise, NaN = NaN)."""
    assert type(a) is type(b)
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert isinstance(y, np.ndarray) and y.dtype == np.float64
            assert x.shape == y.shape, f.name
            np.testing.assert_array_equal(x, y, err_msg=f.name)
        elif isinstance(x, float) and math.isnan(x):
            assert isinstance(y, float) and math.isnan(y), f.name
        else:
            assert x == y, f.name
            assert type(x) is type(y), f.name


def _sign(env: dict, key: bytes = KEY) -> bytes:
    """Pack and sign an arbitrary envelope map the way the codec does."""
    packed = msgpack.packb(env, use_bin_type=True)
    return msgpack.packb([packed, hmac.new(key, packed, hashlib.sha256).digest()],
                         use_bin_type=True)


def _open(data: bytes) -> dict:
    """The envelope map inside wire bytes (no checks)."""
    packed, _ = msgpack.unpackb(data, raw=False)
    return msgpack.unpackb(packed, raw=False)


def _resigned(msg, change) -> bytes:
    """Encode ``msg``, apply ``change(env)`` to its envelope map, and sign it again."""
    env = _open(encode(msg, KEY, RUN, 1, 0, 1.0, (1.0, 2.0)))
    change(env)
    return _sign(env)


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


def _bad_cases() -> dict:
    good = encode(MESSAGES["plan"], KEY, RUN, 1, 0, 1.0)
    other_run, other_key = new_run()

    def set_body(**kv):
        return lambda env: env["body"].update(kv)

    def pose_shape(env):
        env["body"]["pose"] = {"d": "<f8", "s": [4], "b": np.zeros(4).tobytes()}

    def pose_nan(env):
        env["body"]["pose"]["b"] = np.array([1.0, math.nan, 0.0]).tobytes()

    def pose_inf(env):
        env["body"]["pose"]["b"] = np.array([1.0, 2.0, math.inf]).tobytes()

    def bytes_short(env):
        env["body"]["pose"]["b"] = env["body"]["pose"]["b"][:-8]

    def wrong_dtype(env):
        env["body"]["pose"]["d"] = "<f4"

    lik = MESSAGES["likelihood_value"]
    obs = MESSAGES["observation_value"]
    return {
        "garbage": b"\x00\xffnot a message at all\xc1\xc1",
        "empty": b"",
        "truncated": good[: len(good) // 2],
        "truncated-by-one": good[:-1],
        "extra-byte": good + b"\x00",
        "plain-msgpack-map": msgpack.packb({"v": 1, "k": "control"}),
        "wrong-key": encode(MESSAGES["plan"], b"\x01" * 32, RUN, 1, 0, 1.0),
        "other-run-other-key": encode(MESSAGES["plan"], other_key, other_run, 1, 0, 1.0),
        "other-run-same-key": encode(MESSAGES["plan"], KEY, other_run, 1, 0, 1.0),
        "tag-flipped": good[:-1] + bytes([good[-1] ^ 1]),
        "schema-version": _resigned(lik, lambda e: e.update(v=SCHEMA_VERSION + 1)),
        "schema-version-missing": _resigned(lik, lambda e: e.pop("v")),
        "unknown-kind": _resigned(lik, lambda e: e.update(k="teleport")),
        "kind-missing": _resigned(lik, lambda e: e.pop("k")),
        "src-negative": _resigned(lik, lambda e: e.update(src=-1)),
        "src-unknown-name": _resigned(lik, lambda e: e.update(src="team")),
        "time-negative": _resigned(lik, lambda e: e.update(t=-1.0)),
        "time-nan": _resigned(lik, lambda e: e.update(t=math.nan)),
        "pos-short": _resigned(lik, lambda e: e.update(pos=[1.0])),
        "pos-inf": _resigned(lik, lambda e: e.update(pos=[1.0, math.inf])),
        "body-not-map": _resigned(lik, lambda e: e.update(body=[1, 2])),
        "array-shape": _resigned(lik, pose_shape),
        "array-nan": _resigned(lik, pose_nan),
        "array-inf": _resigned(lik, pose_inf),
        "array-bytes-short": _resigned(lik, bytes_short),
        "array-dtype": _resigned(lik, wrong_dtype),
        "plan-corners-shape": encode(dataclasses.replace(
            MESSAGES["plan"], corners=np.zeros((4, 3, 2))), KEY, RUN, 1, 0, 1.0),
        "plan-poses-rows": encode(dataclasses.replace(
            MESSAGES["plan"], poses=np.zeros((3, 3))), KEY, RUN, 1, 0, 1.0),
        "plan-no-controls": encode(Plan(
            step=0, agent=0, round=0, controls=np.zeros(0), poses=np.zeros((0, 3)),
            corners=np.zeros((0, 4, 2)), individual_cost=0.0, sensor=SPEC),
            KEY, RUN, 1, 0, 1.0),
        "plan-too-long": encode(_plan(t=65), KEY, RUN, 1, 0, 1.0),
        "plan-moved-int": _resigned(MESSAGES["plan"], set_body(moved=1)),
        "plan-cost-inf": encode(dataclasses.replace(
            MESSAGES["plan"], individual_cost=math.inf), KEY, RUN, 1, 0, 1.0),
        "p-miss-1.5": encode(dataclasses.replace(
            lik, sensor=dataclasses.replace(SPEC, p_miss=1.5)), KEY, RUN, 1, 0, 1.0),
        "p-miss-negative": encode(dataclasses.replace(
            lik, sensor=dataclasses.replace(SPEC, p_miss=-0.1)), KEY, RUN, 1, 0, 1.0),
        "sigma-zero": encode(dataclasses.replace(
            lik, sensor=dataclasses.replace(SPEC, sigma=0.0)), KEY, RUN, 1, 0, 1.0),
        "fov-pi": encode(dataclasses.replace(
            lik, sensor=dataclasses.replace(SPEC, fov=math.pi)), KEY, RUN, 1, 0, 1.0),
        "sensor-kind": encode(dataclasses.replace(
            lik, sensor=dataclasses.replace(SPEC, kind="lidar")), KEY, RUN, 1, 0, 1.0),
        "heading-10rad": encode(dataclasses.replace(
            lik, pose=np.array([0.0, 0.0, 10.0])), KEY, RUN, 1, 0, 1.0),
        "next-heading-10rad": encode(dataclasses.replace(
            obs, next_pose=np.array([0.0, 0.0, -10.0])), KEY, RUN, 1, 0, 1.0),
        "roll-2rad": encode(dataclasses.replace(lik, roll=2.0), KEY, RUN, 1, 0, 1.0),
        "z-inf": encode(dataclasses.replace(obs, z=math.inf), KEY, RUN, 1, 0, 1.0),
        "control-u-huge": encode(Control(step=0, agent=0, u=1e3), KEY, RUN, 1, 0, 1.0),
        "step-negative": encode(Control(step=-1, agent=0, u=0.0), KEY, RUN, 1, 0, 1.0),
        "agent-4096": encode(Control(step=0, agent=4096, u=0.0), KEY, RUN, 1, 0, 1.0),
        "step-float": encode(Control(step=1.0, agent=0, u=0.0), KEY, RUN, 1, 0, 1.0),
        "bool-step": encode(Control(step=True, agent=0, u=0.0), KEY, RUN, 1, 0, 1.0),
        "bool-agent": encode(Hello(agent=False, pid=1), KEY, RUN, 1, 0, 1.0),
        "bool-u": encode(Control(step=0, agent=0, u=True), KEY, RUN, 1, 0, 1.0),
        "bool-src": _resigned(lik, lambda e: e.update(src=True)),
        "bool-seq": _resigned(lik, lambda e: e.update(seq=True)),
        "hello-pid-negative": encode(Hello(agent=0, pid=-5), KEY, RUN, 1, 0, 1.0),
        "record-not-map": _resigned(MESSAGES["step_record"], set_body(record=[1])),
        "shutdown-reason-int": encode(Shutdown(reason=3), KEY, RUN, 1, 0, 1.0),
        "start-poses-shape": encode(Start(poses=np.zeros((2, 2))), KEY, RUN, 1, 0, 1.0),
    }


BAD = _bad_cases()


@pytest.mark.parametrize("name", list(BAD), ids=list(BAD))
def test_bad_bytes_raise_message_error(name):
    """Garbage, truncated, forged, foreign-run, wrong-version and malformed messages all raise
    MessageError with a reason."""
    with pytest.raises(MessageError) as info:
        decode(BAD[name], KEY, RUN)
    assert str(info.value)


def test_decode_rejects_non_bytes_and_oversized_payloads():
    """A payload that is not bytes, or over the size limit, raises MessageError."""
    for payload in (None, "text", 12, [b"x"]):
        with pytest.raises(MessageError):
            decode(payload, KEY, RUN)
    with pytest.raises(MessageError):
        decode(b"\x00" * ((1 << 22) + 1), KEY, RUN)


def test_authentication_reason_is_reported():
    """A message signed with another key is rejected as unauthenticated (the reason says so)."""
    with pytest.raises(MessageError, match="authentic"):
        decode(BAD["wrong-key"], KEY, RUN)


def test_run_mismatch_reason_is_reported():
    """A correctly signed message of another run is rejected naming the run."""
    with pytest.raises(MessageError, match="run"):
        decode(BAD["other-run-same-key"], KEY, RUN)


SHAPE_BOOL = {
    "plan-controls-shape-bool": _resigned(
        _plan(t=1), lambda e: e["body"]["controls"].update(s=[True])),
    "start-poses-shape-bool": _resigned(
        Start(poses=np.zeros((1, 3))), lambda e: e["body"]["poses"].update(s=[True, 3])),
}


@pytest.mark.parametrize("name", list(SHAPE_BOOL), ids=list(SHAPE_BOOL))
def test_bool_in_an_array_shape_raises_message_error(name):
    """A bool where an integer array dimension belongs raises MessageError (not TypeError)."""
    with pytest.raises(MessageError):
        decode(SHAPE_BOOL[name], KEY, RUN)


# --- property tests ------------------------------------------------------------------------------

@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=512))
def test_arbitrary_bytes_only_raise_message_error(data):
    """decode of arbitrary bytes raises MessageError and nothing else."""
    with pytest.raises(MessageError):
        decode(data, KEY, RUN)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(name=st.sampled_from(sorted(MESSAGES)), where=st.floats(0.0, 1.0, exclude_max=True),
       flip=st.integers(1, 255))
def test_single_byte_corruption_is_rejected(name, where, flip):
    """Any single-byte corruption of a valid message raises MessageError (never anything else,
    never a silently changed message)."""
    data = bytearray(encode(MESSAGES[name], KEY, RUN, 1, 5, 2.5, (3.0, 4.0)))
    i = int(where * len(data))
    data[i] ^= flip
    with pytest.raises(MessageError):
        decode(bytes(data), KEY, RUN)


_leaf = (st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1)
         | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=8)
         | st.binary(max_size=32))
_value = st.recursive(_leaf, lambda kids: st.lists(kids, max_size=4)
                      | st.dictionaries(st.text(max_size=6), kids, max_size=4), max_leaves=10)


def _paths(obj, prefix=()):
    """Every path (tuple of keys / indices) into nested maps and lists."""
    out = [prefix]
    if isinstance(obj, dict):
        for k, v in obj.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out += _paths(v, (*prefix, i))
    return out


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(name=st.sampled_from(sorted(MESSAGES)), pick=st.floats(0.0, 1.0, exclude_max=True),
       value=_value)
def test_authenticated_malformed_envelopes_only_raise_message_error(name, pick, value):
    """A correctly signed envelope with any one field replaced by an arbitrary msgpack value
    either decodes or raises MessageError: decode never raises anything else."""
    env = _open(encode(MESSAGES[name], KEY, RUN, 1, 0, 1.0, (1.0, 2.0)))
    paths = [p for p in _paths(env) if p]
    path = paths[int(pick * len(paths))]
    node = env
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    try:
        env_out = decode(_sign(env), KEY, RUN)
    except MessageError:
        return
    assert isinstance(env_out, Envelope)


@pytest.mark.parametrize("coord", [[1, 1], [-1], [True], ["a"], 7, {"a": 1}, [1.5]],
                         ids=["duplicate", "negative", "bool", "string", "not-a-list", "map",
                              "float"])
def test_likelihood_recipient_list_is_validated(coord):
    """The adaptive recipients of a likelihood must be distinct agent ids; anything else is
    a MessageError naming the field."""

    def change(env):
        env["body"]["coord"] = coord

    with pytest.raises(MessageError, match="coord"):
        decode(_resigned(MESSAGES["likelihood_coord"], change), KEY, RUN)


def test_likelihood_without_recipients_has_no_coord_field():
    """Strategies that do not choose recipients send the same bytes as before."""
    assert "coord" not in _open(encode(MESSAGES["likelihood_value"], KEY, RUN, 1, 0, 0.0))["body"]
