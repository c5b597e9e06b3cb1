"""The reference the codec's tests compare it with: comms/codec.py's encode and decode before
its fast paths (verbatim but for the names), and the differential assertions: the same bytes
out of encode; the same accept/reject decision, reason and result out of decode."""

from __future__ import annotations

import dataclasses
import hashlib
import hmac
import math
import struct

import msgpack
import numpy as np
from codec_cases import KEY, RUN

from comms.codec import Envelope, MessageError, decode, encode
from comms.messages import (
    SCHEMA_VERSION,
    Control,
    Hello,
    Intent,
    Likelihood,
    Observation,
    Plan,
    SensorSpec,
    Shutdown,
    Start,
    StepRecord,
)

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
        if msg.plan_round is not None:
            body["rnd"] = msg.plan_round
        return body
    if isinstance(msg, Intent):      # a kind added after the fast paths: its map, by hand
        return {"step": msg.step, "agent": msg.agent, "round": msg.round,
                "controls": _ref_arr(msg.controls), "poses": _ref_arr(msg.poses),
                "corners": _ref_arr(msg.corners), "J": msg.individual_cost,
                "sensor": _ref_spec(msg.sensor), "moved": msg.moved,
                "alts": _ref_arr(msg.alternatives), "alt_poses": _ref_arr(msg.alt_poses),
                "alt_corners": _ref_arr(msg.alt_corners), "probs": _ref_arr(msg.probs)}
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
        fields = {"step": _ref_int(b, "step"), "agent": _ref_int(b, "agent", 0, 4095),
                  "pose": _ref_pose(b, "pose"), "roll": _ref_float(b, "roll", -1.57, 1.57),
                  "z": _ref_float(b, "z", -1e9, 1e9, none_ok=True), "sensor": _ref_sensor(b)}
        rnd = b.get("rnd")            # checked last, as it is the last field
        if rnd is not None:
            rnd = _ref_int(b, "rnd", 0, 4096)
        return Likelihood(**fields, coordinate=coord, plan_round=rnd)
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
