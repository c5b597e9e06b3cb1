"""The schema (comms/schema.py) is the one source of every path of the codec: a field added to
a kind's declaration is written by encode and read by each decode path (byte, map, checked),
and a kind's paths agree with its declaration field by field."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from codec_cases import KEY, RUN, _open, _same, _sign

import comms.codec as codec
from comms import derive
from comms.codec import MessageError, decode, encode
from comms.schema import HORIZON, KINDS, SENSOR, Array, Float, Int, Kind, Nested


@dataclass(frozen=True, eq=False)
class _Probe:
    """A toy message kind."""

    step: int
    agent: int
    u: float

    KIND = "probe"


@dataclass(frozen=True, eq=False)
class _ProbeMore:
    """The toy kind with two fields more."""

    step: int
    agent: int
    u: float
    gain: float
    track: np.ndarray     # (T, 2)

    KIND = "probe"


_FIELDS = (Int("step"), Int("agent", 0, 4095), Float("u", -1.0, 1.0))
_MORE = (Float("gain", 0.0, 10.0), Array("track", (HORIZON, 2)))


@pytest.fixture
def install():
    """``install(kind)``: the codec with this kind's paths too, until the test ends."""
    def add(kind: Kind) -> None:
        codec._install((*KINDS, kind))

    yield add
    codec._install(KINDS)


class _Declined(Exception):
    """The fast path passed a message on to the checked path."""


def _declined(*args):
    raise _Declined


@pytest.mark.parametrize("fast", ["bytes", "map", None])
def test_a_field_added_to_the_schema_is_carried_by_encode_and_every_decode_path(
        install, monkeypatch, fast):
    """Declaring two more fields of a toy kind (a float, an array over the horizon) is all it
    takes: encode writes them; the kind's fast path reads them back (the checked path, which
    would otherwise decide, stands aside) and passes a fault in either on to the checked path,
    which names it."""
    install(Kind(_Probe, _FIELDS, fast=fast))
    data = encode(_Probe(3, 1, 0.5), KEY, RUN, 1, 0, 1.0)
    assert _open(data)["body"] == {"step": 3, "agent": 1, "u": 0.5}
    _same(decode(data, KEY, RUN).msg, _Probe(3, 1, 0.5))

    install(Kind(_ProbeMore, _FIELDS + _MORE, fast=fast))
    track = np.arange(6.0).reshape(3, 2)
    msg = _ProbeMore(3, 1, 0.5, 2.5, track)
    data = encode(msg, KEY, RUN, 1, 0, 1.0)
    body = _open(data)["body"]
    assert list(body) == ["step", "agent", "u", "gain", "track"]
    assert body["gain"] == 2.5 and body["track"]["s"] == [3, 2]
    faults = []
    for name, value, reason in [
            ("gain", 11.0, r"gain = 11\.0: must be finite, in \[0\.0, 10\.0\]"),
            ("track", Array("track", (3, 2)).wire(np.full((3, 2), np.inf)), "track: holds non"),
            ("track", Array("track", (2, 3)).wire(np.zeros((2, 3))), r"track: shape \[2, 3\]")]:
        env = _open(data)
        env["body"][name] = value
        faults.append((_sign(env), reason))
    with monkeypatch.context() as m:
        m.setattr(codec, "_decode_checked", _declined)
        if fast is None:
            with pytest.raises(_Declined):
                decode(data, KEY, RUN)
        else:
            _same(decode(data, KEY, RUN).msg, msg)
        for bad, _ in faults:
            with pytest.raises(_Declined):
                decode(bad, KEY, RUN)
    _same(decode(data, KEY, RUN).msg, msg)
    for bad, reason in faults:
        with pytest.raises(MessageError, match=reason):
            decode(bad, KEY, RUN)


def test_the_writer_writes_the_body_map_msgpack_packs():
    """Each kind's writer writes the bytes of its declared body map, key by key in order."""
    pk = derive._packb
    samples = {"observation": dict(step=1, agent=2, pose=np.array([1.0, 2.0, 0.5]), roll=0.1,
                                   z=math.nan, next_pose=np.array([2.0, 3.0, 0.6])),
               "hello": dict(agent=3, pid=77)}
    for kind in KINDS:
        if kind.name not in samples:
            continue
        m = kind.cls(**samples[kind.name])
        out = codec._WRITERS[kind.cls](m, pk, b"", ("h", "body"))
        assert out == pk(("h", "body"))[1:] + pk(kind.body(m))
        assert list(kind.body(m)) == [f.name for f in kind.fields]


def test_every_fast_path_accepts_what_the_checked_path_accepts():
    """The map reader of every kind, and of the sensor record, returns the message the checked
    path returns from the same body; both refuse a value out of a declared bound."""
    bodies = {"start": {"poses": Array("poses", (None, 3)).wire(np.zeros((2, 3)))},
              "hello": {"agent": 4095, "pid": 2**31},
              "shutdown": {"reason": "done"},
              "step_record": {"step": 0, "agent": 0, "record": {}, "timing": {"a": 1}},
              "down": {"step": 2, "agent": 1}}
    kinds = {k.name: k for k in KINDS}
    for name, body in bodies.items():
        kind = kinds[name]
        _same(derive.map_reader(kind)(body), kind.check(body))
    sensor = {"kind": "range", "p_miss": 0.0, "sigma": 5, "altitude": 80.0, "fov": 0.7}
    _same(derive.map_reader(SENSOR)(sensor), SENSOR.check(sensor))
    sensor["fov"] = math.pi
    assert derive.map_reader(SENSOR)(sensor) is None
    with pytest.raises(MessageError, match="fov"):
        SENSOR.check(sensor)
    assert any(isinstance(f, Nested) and f.kind is SENSOR for f in kinds["plan"].fields)
