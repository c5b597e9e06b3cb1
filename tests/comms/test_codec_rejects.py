"""Tests of the wire format (comms/codec.py): rejection (MessageError with a reason, never
anything else) of bad, forged, foreign or malformed bytes."""

from __future__ import annotations

import dataclasses
import math

import msgpack
import numpy as np
import pytest
from codec_cases import (
    KEY,
    MESSAGES,
    REJOIN_MESSAGES,
    RUN,
    SPEC,
    _open,
    _paths,
    _plan,
    _resigned,
    _sign,
    _value,
)
from codec_reference import _assert_same_decoding
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from comms.codec import Envelope, MessageError, decode, encode, new_run
from comms.messages import SCHEMA_VERSION, Control, Hello, Plan, Shutdown, Start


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


@pytest.mark.slow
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


def test_a_wrapping_shape_product_is_a_message_error():
    """A shape whose product wraps around 2**64 to the byte count is rejected with MessageError
    (the reference crashed on it with ValueError)."""
    env = _open(encode(Start(poses=np.zeros((1, 3))), KEY, RUN, 1, 0, 1.0))
    env["body"]["poses"] = {"d": "<f8", "s": [pow(3, -1, 2**64), 3], "b": bytes(8)}
    assert _assert_same_decoding(_sign(env))[0] == "rejected"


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
