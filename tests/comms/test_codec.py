"""Tests of the wire format (comms/codec.py): round trips of every message type, the envelope's
routing facts, and rejection (MessageError, never anything else) of bad, forged, foreign or
malformed bytes.

The wire bytes are a contract: encode is pinned to the bytes it wrote before its fast paths
(digests of MESSAGES and of a seeded corpus), and both directions are tested against a verbatim
copy of that codec (``_reference_encode``, ``_reference_decode``, at the end of this file) on
random messages, altered and corrupted signed envelopes, non-canonical encodings and every
bound decode checks: the same bytes out of encode; the same accept/reject decision, reason and
result out of decode."""

from __future__ import annotations

import dataclasses
import hashlib
import hmac
import math
import struct

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from comms.codec import Envelope, MessageError, decode, encode, new_run
from comms.messages import (
    SCHEMA_VERSION,
    BeliefRequest,
    BeliefState,
    Control,
    Down,
    Hello,
    Likelihood,
    Observation,
    Plan,
    Rejoin,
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


# --- the wire bytes are a contract: pinned to the bytes written before the fast paths ----------

GOLDEN_KEY, GOLDEN_RUN = bytes(range(32)), "0123456789ab"
GOLDEN_ARGS = [(1, 0, 0.0, None), ("world", 2**40, 12.5, (3.0, -4.5))]
# (size, first 32 hex digits of the SHA-256) of what encode wrote before its fast paths, for
# every message of MESSAGES and each (src, seq, time, pos) of GOLDEN_ARGS
GOLDEN = {
    "observation_nan": (227, "d2634858bf664fbb754503c1aef8d1ef",
                       258, "78ce741f8b24e5a38886379240e79c29"),
    "observation_value": (235, "1d491ce3c8bd57517375d41ebcfab12e",
                         266, "e0e66cbc8b0a7c1fa1256af0cff02860"),
    "control": (124, "0f45835f0a2545452912659b073623b1",
               155, "a94e37441cb7ecec822e14e573312d46"),
    "likelihood_nan": (260, "d2250c914ad2cccc65fd1dee4bb2382c",
                      291, "e343a05bacddddac15dafcc946c16d3c"),
    "likelihood_value": (266, "6320755e636380f3f8b70af99f4ffb04",
                        298, "65d9c6524e695ffb8beb3ff6d0b8f8ce"),
    "likelihood_coord": (277, "03f9ec61c37b4b198e3f985f01f921e8",
                        309, "68e9966d8cad9e4ca11ff154f6deeed3"),
    "likelihood_no_recipients": (267, "7ef341251e7a52edc2d15d226af65699",
                                299, "b063a985a540ac4e706ea84a3124f283"),
    "plan": (675, "b141eea3753f1bdc9103931c99b687eb",
            706, "b0135dc396123a6d1aea84ea117ff03f"),
    "plan_horizon0": (386, "fcbc3d33ce7006d15f18e1e58004cd4f",
                     417, "21f03e100578b9525dc9b0fa05774813"),
    "start": (168, "29cf17b51bb0d8d7394c3f74203706f4",
             199, "5e4aa8bf110b07e487bca3cc999f1a03"),
    "hello": (112, "76d1930bc555db2ec2e7d11101749881",
             143, "f1ec881c865ddf73ad3b2e50faf65c73"),
    "step_record": (246, "b311d608b34e07761c93501956aed25e",
                   277, "b234be09f2666376e075c346f74c64be"),
    "shutdown": (113, "819ff319b2df7a93f6f61b29a1b23c24",
                144, "12aa259e98a1a6f3586f2c671dac379a"),
}
# SHA-256 of the concatenated encodings of _corpus(), written before the fast paths
CORPUS_SHA256 = "a4c1ffe239a3ff9a22df97abccd72e30352eb385676a2787fc5a958c18ebf3c2"


def _corpus(n: int = 400, seed: int = 2024) -> list:
    """A fixed, seeded corpus of (message, src, seq, time, pos): every kind, valid and odd
    values (ints for floats, numpy scalars, strided and Fortran-ordered arrays, big seqs)."""
    rng = np.random.default_rng(seed)

    def num(lo, hi):
        r = rng.integers(4)
        v = float(rng.uniform(lo, hi))
        return (v, np.float64(v), round(v), -0.0 if lo <= 0 <= hi else v)[r]

    def arr(shape):
        a = rng.uniform(-300, 300, shape)
        if len(shape) and shape[-1] == 3:
            a[..., 2] = rng.uniform(-math.pi, math.pi, shape[:-1])
        r = rng.integers(4)
        if r == 1:
            return np.asfortranarray(a)
        if r == 2 and a.ndim >= 1:
            return np.repeat(a, 2, axis=0)[::2]          # strided, not contiguous
        if r == 3:
            return a.tolist()
        return a

    def spec():
        return SensorSpec(("bearing", "range")[rng.integers(2)], num(0, 0.9), num(0.01, 10),
                          num(10, 200), num(0.1, 3))

    out = []
    for i in range(n):
        t = int(rng.integers(1, 9))
        k = i % 8
        if k == 0:
            z = (math.nan, num(-50, 50))[rng.integers(2)]
            msg = Observation(int(rng.integers(0, 10**6)), int(rng.integers(0, 4096)), arr((3,)),
                              num(-1.5, 1.5), z, arr((3,)))
        elif k == 1:
            msg = Control(int(rng.integers(0, 300)), int(rng.integers(0, 300)), num(-1, 1))
        elif k == 2:
            coord = (None, tuple(int(a) for a in rng.choice(50, rng.integers(0, 6), False)),
                     [int(a) for a in rng.choice(50, 3, False)])[rng.integers(3)]
            msg = Likelihood(int(rng.integers(0, 500)), int(rng.integers(0, 20)), arr((3,)),
                             num(-1.5, 1.5), (math.nan, num(-9, 9))[rng.integers(2)], spec(), coord)
        elif k in (3, 4):
            msg = Plan(int(rng.integers(0, 500)), int(rng.integers(0, 20)), int(rng.integers(0, 9)),
                       arr((t,)), arr((t, 3)), arr((t, 4, 2)), num(-100, 100), spec(),
                       bool(rng.integers(2)))
        elif k == 5:
            msg = Start(arr((int(rng.integers(0, 9)), 3)))
        elif k == 6:
            msg = StepRecord(int(rng.integers(0, 99)), int(rng.integers(0, 9)),
                             {"entropy": num(0, 9), "fused": [int(a) for a in range(t)],
                              "map": None, "ok": bool(rng.integers(2)), "s": "x" * t},
                             {"plan_s": num(0, 1)})
        else:
            msg = (Hello(int(rng.integers(0, 4096)), int(rng.integers(0, 2**31))),
                   Shutdown("done" * t))[rng.integers(2)]
        src = ("world", int(rng.integers(0, 4096)))[rng.integers(2)]
        seq = int(rng.integers(0, 2**40)) if rng.integers(3) == 0 else i
        pos = None if rng.integers(3) == 0 else (num(-500, 500), num(-500, 500))
        out.append((msg, src, seq, num(0, 1e4), pos))
    return out


@pytest.mark.parametrize("name", list(MESSAGES), ids=list(MESSAGES))
def test_encode_writes_the_pinned_bytes(name):
    """encode writes, byte for byte, what it wrote before the fast paths (and what the
    reference writes)."""
    size0, digest0, size1, digest1 = GOLDEN[name]
    for args, size, digest in zip(GOLDEN_ARGS, (size0, size1), (digest0, digest1), strict=True):
        data = encode(MESSAGES[name], GOLDEN_KEY, GOLDEN_RUN, *args)
        assert (len(data), hashlib.sha256(data).hexdigest()[:32]) == (size, digest)
        assert data == _reference_encode(MESSAGES[name], GOLDEN_KEY, GOLDEN_RUN, *args)


def test_encode_of_a_seeded_corpus_is_pinned_and_decodes_as_the_reference_does():
    """A seeded corpus of every kind (numpy scalars and ints for floats, strided, Fortran-ordered
    and list arrays, large sequence numbers) encodes to the pinned bytes; each decodes to what
    the reference's decode gives."""
    digest = hashlib.sha256()
    for msg, src, seq, t, pos in _corpus():
        data = encode(msg, GOLDEN_KEY, GOLDEN_RUN, src, seq, t, pos)
        assert data == _reference_encode(msg, GOLDEN_KEY, GOLDEN_RUN, src, seq, t, pos)
        _assert_same_decoding(data, GOLDEN_KEY, GOLDEN_RUN)
        digest.update(data)
    assert digest.hexdigest() == CORPUS_SHA256


# --- differential tests against the reference ----------------------------------------------------

def _norm(x):
    """A type-exact, comparable form of a value: floats by their bits, arrays by dtype, shape and
    bytes, dataclasses field by field, containers element by element."""
    if isinstance(x, np.ndarray):
        return ("ndarray", x.dtype.str, x.shape, x.tobytes())
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return (type(x).__name__,
                tuple((f.name, _norm(getattr(x, f.name))) for f in dataclasses.fields(x)))
    if isinstance(x, float):
        return (type(x).__name__, struct.pack(">d", x))
    if isinstance(x, list | tuple):
        return (type(x).__name__, tuple(_norm(v) for v in x))
    if isinstance(x, dict):
        return ("dict", tuple((_norm(k), _norm(v)) for k, v in x.items()))
    return (type(x).__name__, x)


def _outcome(fn, *args):
    """('ok', the normalised result) | ('rejected', reason) | ('crashed', exception type)."""
    try:
        return ("ok", _norm(fn(*args)))
    except MessageError as exc:
        return ("rejected", str(exc))
    except Exception as exc:
        return ("crashed", type(exc).__name__)


def _assert_same_decoding(data, key: bytes = KEY, run=RUN):
    """decode accepts exactly what the reference accepts, returns an equal envelope, and rejects
    with the same reason; where the reference itself crashes, decode raises MessageError."""
    new = _outcome(decode, data, key, run)
    ref = _outcome(_reference_decode, data, key, run)
    assert new[0] != "crashed", new
    if ref[0] == "crashed":
        assert new[0] == "rejected", (new, ref)
    else:
        assert new == ref
    return new


def _assert_same_encoding(msg, src, seq, time, pos, key: bytes = KEY, run=RUN):
    """encode writes the reference's bytes, or raises the exception type it raises."""
    def attempt(fn):
        try:
            return fn(msg, key, run, src, seq, time, pos)
        except Exception as exc:
            return ("raised", type(exc).__name__)

    new, ref = attempt(encode), attempt(_reference_encode)
    assert new == ref
    return new if isinstance(new, bytes) else None


def _nudge(v: float) -> list:
    return [v, math.nextafter(v, math.inf), math.nextafter(v, -math.inf)]


# the bounds decode checks, and their neighbours
EDGE_FLOATS = [x for v in (0.0, 5e-324, 1e-9, 1e-6, 0.999999, 1.0, 1.57, math.pi - 1e-6,
                           math.pi, math.pi + 1e-9, 100.0, 1e6, 1e9, 1e300, 1.7976931348623157e308)
               for s in (1.0, -1.0) for x in _nudge(s * v)] + [math.inf, -math.inf, math.nan]
EDGE_INTS = [0, 1, 3, 127, 128, 255, 256, 4095, 4096, 4097, 65535, 65536, 2**31, 2**31 + 1,
             2**32, 2**62, 2**62 + 1, 2**63, 2**64 - 1, -1, -32, -33, -129, -(2**63)]
_floats = st.floats() | st.sampled_from(EDGE_FLOATS)
_numbers = (_floats | st.integers(-3, 3) | st.booleans() | st.sampled_from(EDGE_INTS)
            | _floats.map(np.float64))
_ints = (st.integers(0, 300) | st.sampled_from(EDGE_INTS) | st.booleans()
         | st.integers(-(2**63), 2**64 - 1) | st.sampled_from([2**64, -(2**63) - 1, 1.0]))
_odd = (_numbers | _ints | st.none() | st.text(max_size=4) | st.binary(max_size=8)
        | st.lists(st.integers(0, 5), max_size=3))


def _array(shape: tuple, heading: bool = False):
    """float64 arrays of ``shape`` (headings in the last column within about [-pi, pi] if
    ``heading``), now and then with edge values, as lists, strided or Fortran-ordered."""
    values = st.floats(-3.2, 3.2) if heading else st.floats(-1e4, 1e4)
    base = hnp.arrays(np.float64, shape, elements=values | st.sampled_from(EDGE_FLOATS))
    return st.one_of(base, base, base, base.map(np.asfortranarray),
                     base.map(lambda a: a.tolist()),
                     base.map(lambda a: np.repeat(a, 2, axis=0)[::2] if a.ndim else a))


def _odd_array():
    """Arrays of other shapes, dtypes and byte orders, and things that are not arrays."""
    return st.one_of(hnp.arrays(np.float64, hnp.array_shapes(min_dims=0, max_dims=3, max_side=4),
                                elements=st.floats(-9, 9)),
                     hnp.arrays(np.float32, (3,), elements=st.floats(-9, 9, width=32)),
                     hnp.arrays(np.int64, (3,), elements=st.integers(-9, 9)),
                     st.just(np.zeros(3, dtype=">f8")), st.just(np.float64(1.0)),
                     st.just(np.array(2.0)), st.just(np.zeros(3)[::-1]), _odd)


class _PlanChild(Plan):
    """A subclass (encoded as a Plan)."""


class _OddKind(Control):
    """A subclass whose KIND is not a string."""

    KIND = 7


@st.composite
def _sensor(draw):
    return SensorSpec(draw(st.sampled_from(["bearing", "range"])),
                      draw(st.floats(0.0, 0.999999)), draw(st.floats(1e-9, 1e6)),
                      draw(st.floats(0.0, 1e4)), draw(st.floats(1e-6, math.pi - 1e-6)))


@st.composite
def _message(draw):
    """A message of any kind with valid fields, and at times one field replaced by an odd
    value (another type, out of range, non-finite, another shape)."""
    cls = draw(st.sampled_from([Observation, Control, Likelihood, Plan, Start, StepRecord, Hello,
                                Shutdown, _PlanChild, _OddKind]))
    t = draw(st.integers(1, 5) | st.sampled_from([1, 64]))
    step, agent = draw(st.integers(0, 10**6)), draw(st.integers(0, 4095))
    z = draw(st.just(math.nan) | st.floats(-1e9, 1e9))
    if cls is Observation:
        f = {"step": step, "agent": agent, "pose": draw(_array((3,), True)),
             "roll": draw(st.floats(-1.57, 1.57)), "z": z, "next_pose": draw(_array((3,), True))}
    elif cls in (Control, _OddKind):
        f = {"step": step, "agent": agent, "u": draw(st.floats(-100.0, 100.0))}
    elif cls is Likelihood:
        coord = draw(st.none() | st.lists(st.integers(0, 4095), max_size=20, unique=True)
                     .map(tuple))
        f = {"step": step, "agent": agent, "pose": draw(_array((3,), True)),
             "roll": draw(st.floats(-1.57, 1.57)), "z": z, "sensor": draw(_sensor()),
             "coordinate": coord}
    elif cls in (Plan, _PlanChild):
        f = {"step": step, "agent": agent, "round": draw(st.integers(0, 4096)),
             "controls": draw(_array((t,))), "poses": draw(_array((t, 3), True)),
             "corners": draw(_array((t, 4, 2))), "individual_cost": draw(st.floats(-1e6, 1e6)),
             "sensor": draw(_sensor()), "moved": draw(st.booleans())}
    elif cls is Start:
        f = {"poses": draw(_array((draw(st.integers(0, 4)), 3), True))}
    elif cls is StepRecord:
        leaf = st.none() | st.booleans() | st.integers(-9, 9) | st.floats() | st.text(max_size=3)
        tree = st.recursive(leaf, lambda kids: st.lists(kids, max_size=3)
                            | st.dictionaries(st.text(max_size=3), kids, max_size=3),
                            max_leaves=6)
        f = {"step": step, "agent": agent,
             "record": draw(st.dictionaries(st.text(max_size=4), tree, max_size=4)),
             "timing": draw(st.dictionaries(st.text(max_size=4), st.floats(0, 9), max_size=2))}
    elif cls is Hello:
        f = {"agent": agent, "pid": draw(st.integers(0, 2**31))}
    else:
        f = {"reason": draw(st.text(max_size=12))}
    if draw(st.booleans()):                            # one field made odd
        name = draw(st.sampled_from(sorted(f)))
        value = f[name]
        if isinstance(value, SensorSpec):
            value = dataclasses.replace(value, **{draw(st.sampled_from(
                ["kind", "p_miss", "sigma", "altitude", "fov"])): draw(_odd)})
        elif isinstance(value, np.ndarray) or name in ("pose", "next_pose", "poses", "controls",
                                                       "corners"):
            value = draw(_odd_array())
        elif name == "coordinate":
            value = draw(st.lists(_odd, max_size=3) | _odd)
        else:
            value = draw(_odd)
        f[name] = value
    return cls(**f)


@st.composite
def _routing(draw):
    """src, seq, time, pos: mostly valid, at times odd."""
    src = draw(st.sampled_from(["world", 0, 1, 4095]) | st.integers(0, 4095)
               | st.sampled_from([4096, -1, True, "team", None, 1.5]))
    seq = draw(st.integers(0, 2**40) | st.sampled_from([*EDGE_INTS, True, 2.5, "7"]))
    time = draw(st.floats(0, 1e6) | st.sampled_from([*EDGE_FLOATS, 3, "1.5"]))
    pos = draw(st.none() | st.tuples(st.floats(-1e4, 1e4), st.floats(-1e4, 1e4))
               | st.tuples(_numbers, _numbers) | st.sampled_from([[1, 2], (np.float64(1), 2.0)]))
    return src, seq, time, pos


@pytest.mark.slow
@settings(max_examples=1500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(msg=_message(), routing=_routing())
def test_codec_matches_the_reference_on_random_messages(msg, routing):
    """On random messages of every kind (valid, or with one field of another type, out of range,
    non-finite or of another shape) and random routing facts, encode writes the reference's bytes
    (or raises what it raises), and decode of those bytes accepts, rejects (with the reason) and
    returns exactly what the reference's decode does."""
    data = _assert_same_encoding(msg, *routing)
    if data is not None:
        _assert_same_decoding(data)


def _packed(data: bytes) -> bytes:
    return msgpack.unpackb(data, raw=False)[0]


def _signed(packed: bytes, key: bytes = KEY) -> bytes:
    """Wire bytes of arbitrary envelope bytes, signed the way the codec signs."""
    return msgpack.packb([packed, hmac.new(key, packed, hashlib.sha256).digest()],
                         use_bin_type=True)


_VALID = [*MESSAGES.values(), _plan(t=64, seed=3), _plan(t=2, seed=4)]


@settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(msg=st.sampled_from(_VALID), routing=st.sampled_from(
           [(1, 0, 1.0, (1.0, 2.0)), ("world", 300, 0.0, None), (4095, 2**33, 9.5, (0.0, -0.0))]),
       pick=st.floats(0.0, 1.0, exclude_max=True),
       action=st.sampled_from(["set", "set", "set", "delete", "add", "move-last"]),
       value=_value | _odd | st.sampled_from(EDGE_FLOATS + EDGE_INTS))
def test_decode_matches_the_reference_on_altered_signed_envelopes(msg, routing, pick, action,
                                                                  value):
    """A correctly signed envelope with one entry anywhere set to an arbitrary value (edge values
    of every bound included), deleted, added, or moved to the end of its map decodes, or is
    rejected with its reason, exactly as the reference decodes it (never anything else)."""
    env = _open(encode(msg, KEY, RUN, *routing))
    paths = [p for p in _paths(env) if p]
    path = paths[int(pick * len(paths))]
    node = env
    for k in path[:-1]:
        node = node[k]
    last = path[-1]
    if action == "set":
        node[last] = value
    elif action == "delete":
        del node[last]
    elif action == "add" and isinstance(node, dict):
        node["extra"] = value
    elif action == "move-last" and isinstance(node, dict):
        node[last] = node.pop(last)
    try:
        data = _sign(env)
    except OverflowError:           # an integer msgpack cannot hold
        assume(False)
    _assert_same_decoding(data)


@settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(msg=st.sampled_from(_VALID),
       edits=st.lists(st.tuples(st.floats(0.0, 1.0, exclude_max=True), st.integers(0, 255),
                                st.sampled_from(["xor", "set", "insert", "delete"])),
                      min_size=1, max_size=3))
def test_decode_matches_the_reference_on_corrupted_signed_bytes(msg, edits):
    """Envelope bytes with bytes flipped, set, inserted or deleted, then signed again (so that
    only the layout checks stand between them and the caller), decode as the reference decodes
    them."""
    b = bytearray(_packed(encode(msg, KEY, RUN, 1, 5, 2.5, (3.0, 4.0))))
    for where, byte, op in edits:
        i = int(where * len(b))
        if op == "xor":
            b[i] ^= byte or 1
        elif op == "set":
            b[i] = byte
        elif op == "insert":
            b.insert(i, byte)
        elif len(b) > 1:
            del b[i]
    _assert_same_decoding(_signed(bytes(b)))


_ARRAY_FIELDS = [("plan", "controls"), ("plan", "poses"), ("plan", "corners"),
                 ("observation_value", "pose"), ("observation_value", "next_pose"),
                 ("likelihood_coord", "pose"), ("start", "poses")]


@settings(max_examples=600, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(field=st.sampled_from(_ARRAY_FIELDS), data=st.data())
def test_decode_matches_the_reference_on_array_contents(field, data):
    """Arrays holding any float64 values (NaN, infinities, the largest and the subnormal floats,
    every bit pattern) are accepted or rejected, with the reason, as the reference does."""
    name, key = field
    env = _open(encode(MESSAGES[name], KEY, RUN, 1, 0, 1.0))
    raw = env["body"][key]["b"]
    n = len(raw) // 8
    values = hnp.arrays(np.float64, n, elements=st.floats() | st.sampled_from(EDGE_FLOATS))
    env["body"][key]["b"] = data.draw(values.map(lambda a: a.astype("<f8").tobytes())
                                      | st.binary(min_size=len(raw), max_size=len(raw)))
    _assert_same_decoding(_sign(env))


def _swap(data: bytes, old: bytes, new: bytes) -> bytes:
    packed = _packed(data)
    assert old in packed
    return _signed(packed.replace(old, new, 1))


NON_CANONICAL = {   # msgpack encodings other than the shortest, of the same values
    "step-uint8": (MESSAGES["plan"], b"\xa4step\x07", b"\xa4step\xcc\x07"),
    "step-uint64": (MESSAGES["control"], b"\xa4step\x0c", b"\xa4step\xcf" + bytes(7) + b"\x0c"),
    "src-uint16": (MESSAGES["plan"], b"\xa3src\x01", b"\xa3src\xcd\x00\x01"),
    "src-str8": (MESSAGES["plan"], b"\xa3src\x01", b"\xa3src\xd9\x05world"),
    "seq-int8": (MESSAGES["plan"], b"\xa3seq\x00", b"\xa3seq\xd0\x00"),
    "kind-str8": (MESSAGES["plan"], b"\xa1k\xa4plan", b"\xa1k\xd9\x04plan"),
    "time-float32": (MESSAGES["plan"], b"\xa1t\xcb" + struct.pack(">d", 1.0),
                     b"\xa1t\xca" + struct.pack(">f", 1.0)),
    "map16": (MESSAGES["likelihood_value"], b"\x88\xa1v", b"\xde\x00\x08\xa1v"),
    "pose-bin16": (MESSAGES["observation_value"], b"\xa1b\xc4\x18", b"\xa1b\xc5\x00\x18"),
    "shape-array16": (MESSAGES["plan"], b"\xa1s\x91\x04", b"\xa1s\xdc\x00\x01\x04"),
    "agent-negative-fixint": (MESSAGES["control"], b"\xa5agent\x02", b"\xa5agent\xff"),
    "coord-array16": (MESSAGES["likelihood_coord"], b"\xa5coord\x92", b"\xa5coord\xdc\x00\x02"),
}


@pytest.mark.parametrize("name", list(NON_CANONICAL), ids=list(NON_CANONICAL))
def test_non_canonical_encodings_decode_as_the_reference_does(name):
    """Values written in a longer msgpack form than the codec writes (wider integers, str8,
    float32, map16, bin16, array16) are decoded, or rejected, as the reference does."""
    msg, old, new = NON_CANONICAL[name]
    _assert_same_decoding(_swap(encode(msg, KEY, RUN, 1, 0, 1.0, (1.0, 2.0)), old, new))


def test_a_wrapping_shape_product_is_a_message_error():
    """A shape whose product wraps around 2**64 to the byte count is rejected with MessageError
    (the reference crashed on it with ValueError)."""
    env = _open(encode(Start(poses=np.zeros((1, 3))), KEY, RUN, 1, 0, 1.0))
    env["body"]["poses"] = {"d": "<f8", "s": [pow(3, -1, 2**64), 3], "b": bytes(8)}
    assert _assert_same_decoding(_sign(env))[0] == "rejected"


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


def test_encode_from_many_threads_writes_the_reference_bytes():
    """Threads encoding at once (each has its own packer) write what the reference writes."""
    import threading

    items = [(m, src, seq, t, pos) for m, src, seq, t, pos in _corpus(200, seed=7)]
    want = [_reference_encode(m, KEY, RUN, src, seq, t, pos) for m, src, seq, t, pos in items]
    bad = []

    def work():
        for _ in range(5):
            for (m, src, seq, t, pos), w in zip(items, want, strict=True):
                if encode(m, KEY, RUN, src, seq, t, pos) != w:
                    bad.append(m)

    threads = [threading.Thread(target=work) for _ in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert not bad


_REF_MAX_BYTES = 1 << 22
_REF_MAX_HORIZON = 64


# --- the reference: comms/codec.py's encode and decode before the fast paths ---------------------
#
# Verbatim but for the names (and line breaks); the codec must write the same bytes and accept,
# reject (with the same reason) and return the same as this, on every input.

def _ref_arr(a) -> dict:
    a = np.ascontiguousarray(a, dtype="<f8")
    return {"d": "<f8", "s": list(a.shape), "b": a.tobytes()}


def _ref_spec(s: SensorSpec) -> dict:
    return {"kind": s.kind, "p_miss": s.p_miss, "sigma": s.sigma, "altitude": s.altitude,
            "fov": s.fov}


def _ref_z(z: float):
    return None if math.isnan(z) else float(z)


def _ref_body(msg) -> dict:
    if isinstance(msg, Observation):
        return {"step": msg.step, "agent": msg.agent, "pose": _ref_arr(msg.pose),
                "roll": msg.roll, "z": _ref_z(msg.z), "next_pose": _ref_arr(msg.next_pose)}
    if isinstance(msg, Control):
        return {"step": msg.step, "agent": msg.agent, "u": msg.u}
    if isinstance(msg, Likelihood):
        body = {"step": msg.step, "agent": msg.agent, "pose": _ref_arr(msg.pose),
                "roll": msg.roll, "z": _ref_z(msg.z), "sensor": _ref_spec(msg.sensor)}
        if msg.coordinate is not None:
            body["coord"] = [int(a) for a in msg.coordinate]
        return body
    if isinstance(msg, Plan):
        return {"step": msg.step, "agent": msg.agent, "round": msg.round,
                "controls": _ref_arr(msg.controls), "poses": _ref_arr(msg.poses),
                "corners": _ref_arr(msg.corners), "J": msg.individual_cost,
                "sensor": _ref_spec(msg.sensor), "moved": msg.moved}
    if isinstance(msg, Start):
        return {"poses": _ref_arr(msg.poses)}
    if isinstance(msg, StepRecord):
        return {"step": msg.step, "agent": msg.agent, "record": msg.record,
                "timing": msg.timing}
    if isinstance(msg, Hello):
        return {"agent": msg.agent, "pid": msg.pid}
    if isinstance(msg, Shutdown):
        return {"reason": msg.reason}
    raise TypeError(f"cannot encode {type(msg).__name__}")


def _reference_encode(msg, key: bytes, run: str, src: int | str, seq: int, time: float,
                      pos=None) -> bytes:
    """The encoder as it was (the reference: same bytes)."""
    env = {"v": SCHEMA_VERSION, "k": msg.KIND, "run": run, "src": src, "seq": int(seq),
           "t": float(time), "pos": None if pos is None else [float(pos[0]), float(pos[1])],
           "body": _ref_body(msg)}
    packed = msgpack.packb(env, use_bin_type=True)
    tag = hmac.new(key, packed, hashlib.sha256).digest()
    return msgpack.packb([packed, tag], use_bin_type=True)



def _ref_need(cond: bool, reason: str) -> None:
    if not cond:
        raise MessageError(reason)


def _ref_int(body: dict, name: str, lo: int = 0, hi: int = 2**62) -> int:
    v = body.get(name)
    _ref_need(isinstance(v, int) and not isinstance(v, bool) and lo <= v <= hi,
          f"{name} = {v!r}: must be an integer in [{lo}, {hi}]")
    return v


def _ref_float(body: dict, name: str, lo: float = -math.inf, hi: float = math.inf,
           none_ok: bool = False) -> float:
    v = body.get(name)
    if v is None and none_ok:
        return math.nan
    _ref_need(isinstance(v, int | float) and not isinstance(v, bool), f"{name} = {v!r}: must be a "
          f"number")
    v = float(v)
    _ref_need(math.isfinite(v) and lo <= v <= hi,
              f"{name} = {v!r}: must be finite, in [{lo}, {hi}]")
    return v


def _ref_array(body: dict, name: str, shape: tuple) -> np.ndarray:
    """Decode an array whose shape matches ``shape`` (None = any length on that axis)."""
    v = body.get(name)
    _ref_need(isinstance(v, dict) and v.get("d") == "<f8" and isinstance(v.get("s"), list)
          and isinstance(v.get("b"), bytes), f"{name}: must be a float64 array")
    s = v["s"]
    _ref_need(len(s) == len(shape)
          and all(isinstance(d, int) and not isinstance(d, bool) and d >= 0 for d in s)
          and all(w is None or w == d for w, d in zip(shape, s, strict=True)),
          f"{name}: shape {s} is not {list(shape)}")
    n = int(np.prod(s)) if s else 1
    _ref_need(len(v["b"]) == 8 * n, f"{name}: {len(v['b'])} bytes for shape {s}")
    a = np.frombuffer(v["b"], dtype="<f8").reshape(s).astype(float)
    _ref_need(bool(np.all(np.isfinite(a))), f"{name}: holds non-finite values")
    return a


def _ref_sensor(body: dict) -> SensorSpec:
    s = body.get("sensor")
    _ref_need(isinstance(s, dict), "sensor: must be a map")
    _ref_need(s.get("kind") in ("bearing", "range"), f"sensor.kind = {s.get('kind')!r}")
    return SensorSpec(kind=s["kind"], p_miss=_ref_float(s, "p_miss", 0.0, 0.999999),
                      sigma=_ref_float(s, "sigma", 1e-9, 1e6),
                      altitude=_ref_float(s, "altitude", 0.0),
                      fov=_ref_float(s, "fov", 1e-6, math.pi - 1e-6))


def _ref_pose(body: dict, name: str) -> np.ndarray:
    p = _ref_array(body, name, (3,))
    _ref_need(abs(p[2]) <= math.pi + 1e-9, f"{name}: heading {p[2]!r} outside [-pi, pi]")
    return p


def _ref_decode_body(kind: str, b: dict):
    if kind == Observation.KIND:
        return Observation(step=_ref_int(b, "step"), agent=_ref_int(b, "agent", 0, 4095),
                           pose=_ref_pose(b, "pose"), roll=_ref_float(b, "roll", -1.57, 1.57),
                           z=_ref_float(b, "z", -1e9, 1e9, none_ok=True),
                           next_pose=_ref_pose(b, "next_pose"))
    if kind == Control.KIND:
        return Control(step=_ref_int(b, "step"), agent=_ref_int(b, "agent", 0, 4095),
                       u=_ref_float(b, "u", -100.0, 100.0))
    if kind == Likelihood.KIND:
        coord = b.get("coord")
        if coord is not None:
            _ref_need(isinstance(coord, list) and len(coord) <= 4096
                  and all(isinstance(a, int) and not isinstance(a, bool) and 0 <= a < 4096
                          for a in coord) and len(set(coord)) == len(coord),
                  f"coord = {coord!r}: must be a list of distinct agent ids")
            coord = tuple(coord)
        return Likelihood(step=_ref_int(b, "step"), agent=_ref_int(b, "agent", 0, 4095),
                          pose=_ref_pose(b, "pose"), roll=_ref_float(b, "roll", -1.57, 1.57),
                          z=_ref_float(b, "z", -1e9, 1e9, none_ok=True), sensor=_ref_sensor(b),
                          coordinate=coord)
    if kind == Plan.KIND:
        controls = _ref_array(b, "controls", (None,))
        t = controls.shape[0]
        _ref_need(1 <= t <= _REF_MAX_HORIZON, f"controls: {t} steps, need 1 .. {_REF_MAX_HORIZON}")
        moved = b.get("moved", True)
        _ref_need(isinstance(moved, bool), f"moved = {moved!r}: must be true or false")
        return Plan(step=_ref_int(b, "step"), agent=_ref_int(b, "agent", 0, 4095),
                    round=_ref_int(b, "round", 0, 4096), controls=controls,
                    poses=_ref_array(b, "poses", (t, 3)),
                    corners=_ref_array(b, "corners", (t, 4, 2)),
                    individual_cost=_ref_float(b, "J"), sensor=_ref_sensor(b), moved=moved)
    if kind == Start.KIND:
        return Start(poses=_ref_array(b, "poses", (None, 3)))
    if kind == StepRecord.KIND:
        _ref_need(isinstance(b.get("record"), dict), "record: must be a map")
        _ref_need(isinstance(b.get("timing"), dict), "timing: must be a map")
        return StepRecord(step=_ref_int(b, "step"), agent=_ref_int(b, "agent", 0, 4095),
                          record=b["record"], timing=b["timing"])
    if kind == Hello.KIND:
        return Hello(agent=_ref_int(b, "agent", 0, 4095), pid=_ref_int(b, "pid", 0, 2**31))
    if kind == Shutdown.KIND:
        _ref_need(isinstance(b.get("reason"), str), "reason: must be a string")
        return Shutdown(reason=b["reason"])
    raise MessageError(f"unknown kind {kind!r}")


def _reference_decode(data: bytes, key: bytes, run: str) -> Envelope:
    """The decoder as it was (the reference: same accept/reject, same results)."""
    if not isinstance(data, bytes | bytearray | memoryview):
        raise MessageError(f"payload of type {type(data).__name__}, not bytes")
    data = bytes(data)
    _ref_need(len(data) <= _REF_MAX_BYTES, f"{len(data)} bytes: over the {_REF_MAX_BYTES} limit")
    try:
        outer = msgpack.unpackb(data, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several types on garbage
        raise MessageError(f"not msgpack: {type(exc).__name__}") from None
    _ref_need(isinstance(outer, list) and len(outer) == 2 and isinstance(outer[0], bytes)
          and isinstance(outer[1], bytes), "not an authenticated envelope")
    packed, tag = outer
    good = hmac.new(key, packed, hashlib.sha256).digest()
    _ref_need(hmac.compare_digest(good, tag), "authentication failed (bad HMAC tag)")
    try:
        env = msgpack.unpackb(packed, raw=False, strict_map_key=True)
    except Exception as exc:
        raise MessageError(f"envelope not msgpack: {type(exc).__name__}") from None
    _ref_need(isinstance(env, dict), "envelope: must be a map")
    _ref_need(env.get("v") == SCHEMA_VERSION, f"schema version {env.get('v')!r}, expected "
          f"{SCHEMA_VERSION}")
    _ref_need(env.get("run") == run, f"run {env.get('run')!r} is not this run")
    src = env.get("src")
    _ref_need(src == "world" or (isinstance(src, int) and not isinstance(src, bool)
                             and 0 <= src < 4096), f"src = {src!r}")
    seq = _ref_int(env, "seq")
    t = _ref_float(env, "t", 0.0)
    pos = env.get("pos")
    if pos is not None:
        _ref_need(isinstance(pos, list) and len(pos) == 2
              and all(isinstance(v, int | float) and math.isfinite(v) for v in pos),
              f"pos = {pos!r}")
        pos = (float(pos[0]), float(pos[1]))
    body = env.get("body")
    _ref_need(isinstance(body, dict), "body: must be a map")
    msg = _ref_decode_body(env.get("k"), body)
    return Envelope(msg=msg, src=src, seq=seq, time=t, pos=pos, size=len(data))


REJOIN_MESSAGES = {
    "rejoin": Rejoin(step=9, agent=1, pose=np.array([120.0, 80.0, 0.3])),
    "down": Down(step=7, agent=2),
    "belief_request": BeliefRequest(step=9, agent=1),
    "belief_state": BeliefState(step=9, agent=0, belief=np.full((3, 4), 1.0 / 12)),
}


@pytest.mark.parametrize("name", list(REJOIN_MESSAGES), ids=list(REJOIN_MESSAGES))
def test_rejoin_kinds_round_trip(name):
    """The rare kinds of a restart ([faults]) decode to equal messages."""
    msg = REJOIN_MESSAGES[name]
    _same(msg, decode(encode(msg, KEY, RUN, 0, 3, 9.0), KEY, RUN).msg)


@pytest.mark.parametrize(("change", "reason"), [
    (lambda b: b.update(belief={"d": "<f8", "s": [2], "b": b"\0" * 16}), "shape"),
    (lambda b: b.update(belief={"d": "<f8", "s": [1, 2],
                                "b": np.array([0.5, -0.5]).tobytes()}), "probabilities"),
    (lambda b: b.update(step=-1), "step"),
])
def test_a_bad_belief_state_is_a_message_error(change, reason):
    """A belief state of the wrong shape, with negative mass or a negative step is refused."""
    def edit(env):
        change(env["body"])
    with pytest.raises(MessageError, match=reason):
        decode(_resigned(REJOIN_MESSAGES["belief_state"], edit), KEY, RUN)
