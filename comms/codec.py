"""Wire format: msgpack envelopes, authenticated with HMAC-SHA256, validated on decode.

A message on the wire is ``msgpack([envelope_bytes, tag])`` with
``tag = HMAC-SHA256(run key, envelope_bytes)`` and the envelope a msgpack map::

    {"v": SCHEMA_VERSION, "k": kind, "run": run id, "src": sender, "seq": n,
     "t": simulated send time [s], "pos": sender (x, y) [m] or None, "body": {...}}

Arrays travel as ``{"d": dtype, "s": shape, "b": raw bytes}`` (little-endian float64); the
observation ∅ travels as nil. :func:`decode` checks the tag, the version, the run, the kind,
and every field's type, shape, range and finiteness, and raises :class:`MessageError` with the
reason; a receiver counts and logs it and goes on. Nothing here raises anything else on bad
bytes.
"""

from __future__ import annotations

import hashlib
import hmac
import math
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np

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

__all__ = ["Envelope", "MessageError", "decode", "encode", "new_run"]

_MAX_BYTES = 1 << 22   # 4 MiB: no message of a run is anywhere near
_MAX_HORIZON = 64


class MessageError(ValueError):
    """A message failed authentication or validation (the reason is the text)."""


@dataclass(frozen=True)
class Envelope:
    """A decoded message with its routing facts."""

    msg: Any
    src: int | str
    seq: int
    time: float            # simulated send time [s]
    pos: tuple | None      # sender's (x, y) at sending [m]
    size: int              # bytes on the wire


def new_run() -> tuple[str, bytes]:
    """A fresh run id (12 hex digits: every run's envelopes have the same size) and HMAC key."""
    import secrets

    return secrets.token_hex(6), secrets.token_bytes(32)


# --- encoding ----------------------------------------------------------------------------------

def _arr(a) -> dict:
    a = np.ascontiguousarray(a, dtype="<f8")
    return {"d": "<f8", "s": list(a.shape), "b": a.tobytes()}


def _spec(s: SensorSpec) -> dict:
    return {"kind": s.kind, "p_miss": s.p_miss, "sigma": s.sigma, "altitude": s.altitude,
            "fov": s.fov}


def _z(z: float):
    return None if math.isnan(z) else float(z)


def _body(msg) -> dict:
    if isinstance(msg, Observation):
        return {"step": msg.step, "agent": msg.agent, "pose": _arr(msg.pose), "roll": msg.roll,
                "z": _z(msg.z), "next_pose": _arr(msg.next_pose)}
    if isinstance(msg, Control):
        return {"step": msg.step, "agent": msg.agent, "u": msg.u}
    if isinstance(msg, Likelihood):
        body = {"step": msg.step, "agent": msg.agent, "pose": _arr(msg.pose), "roll": msg.roll,
                "z": _z(msg.z), "sensor": _spec(msg.sensor)}
        if msg.coordinate is not None:
            body["coord"] = [int(a) for a in msg.coordinate]
        return body
    if isinstance(msg, Plan):
        return {"step": msg.step, "agent": msg.agent, "round": msg.round,
                "controls": _arr(msg.controls), "poses": _arr(msg.poses),
                "corners": _arr(msg.corners), "J": msg.individual_cost,
                "sensor": _spec(msg.sensor), "moved": msg.moved}
    if isinstance(msg, Start):
        return {"poses": _arr(msg.poses)}
    if isinstance(msg, StepRecord):
        return {"step": msg.step, "agent": msg.agent, "record": msg.record,
                "timing": msg.timing}
    if isinstance(msg, Hello):
        return {"agent": msg.agent, "pid": msg.pid}
    if isinstance(msg, Shutdown):
        return {"reason": msg.reason}
    raise TypeError(f"cannot encode {type(msg).__name__}")


def encode(msg, key: bytes, run: str, src: int | str, seq: int, time: float,
           pos=None) -> bytes:
    """Serialise and sign ``msg`` (see the module docstring)."""
    env = {"v": SCHEMA_VERSION, "k": msg.KIND, "run": run, "src": src, "seq": int(seq),
           "t": float(time), "pos": None if pos is None else [float(pos[0]), float(pos[1])],
           "body": _body(msg)}
    packed = msgpack.packb(env, use_bin_type=True)
    tag = hmac.new(key, packed, hashlib.sha256).digest()
    return msgpack.packb([packed, tag], use_bin_type=True)


# --- decoding ----------------------------------------------------------------------------------

def _need(cond: bool, reason: str) -> None:
    if not cond:
        raise MessageError(reason)


def _int(body: dict, name: str, lo: int = 0, hi: int = 2**62) -> int:
    v = body.get(name)
    _need(isinstance(v, int) and not isinstance(v, bool) and lo <= v <= hi,
          f"{name} = {v!r}: must be an integer in [{lo}, {hi}]")
    return v


def _float(body: dict, name: str, lo: float = -math.inf, hi: float = math.inf,
           none_ok: bool = False) -> float:
    v = body.get(name)
    if v is None and none_ok:
        return math.nan
    _need(isinstance(v, int | float) and not isinstance(v, bool), f"{name} = {v!r}: must be a "
          f"number")
    v = float(v)
    _need(math.isfinite(v) and lo <= v <= hi, f"{name} = {v!r}: must be finite, in [{lo}, {hi}]")
    return v


def _array(body: dict, name: str, shape: tuple) -> np.ndarray:
    """Decode an array whose shape matches ``shape`` (None = any length on that axis)."""
    v = body.get(name)
    _need(isinstance(v, dict) and v.get("d") == "<f8" and isinstance(v.get("s"), list)
          and isinstance(v.get("b"), bytes), f"{name}: must be a float64 array")
    s = v["s"]
    _need(len(s) == len(shape)
          and all(isinstance(d, int) and not isinstance(d, bool) and d >= 0 for d in s)
          and all(w is None or w == d for w, d in zip(shape, s, strict=True)),
          f"{name}: shape {s} is not {list(shape)}")
    n = int(np.prod(s)) if s else 1
    _need(len(v["b"]) == 8 * n, f"{name}: {len(v['b'])} bytes for shape {s}")
    a = np.frombuffer(v["b"], dtype="<f8").reshape(s).astype(float)
    _need(bool(np.all(np.isfinite(a))), f"{name}: holds non-finite values")
    return a


def _sensor(body: dict) -> SensorSpec:
    s = body.get("sensor")
    _need(isinstance(s, dict), "sensor: must be a map")
    _need(s.get("kind") in ("bearing", "range"), f"sensor.kind = {s.get('kind')!r}")
    return SensorSpec(kind=s["kind"], p_miss=_float(s, "p_miss", 0.0, 0.999999),
                      sigma=_float(s, "sigma", 1e-9, 1e6), altitude=_float(s, "altitude", 0.0),
                      fov=_float(s, "fov", 1e-6, math.pi - 1e-6))


def _pose(body: dict, name: str) -> np.ndarray:
    p = _array(body, name, (3,))
    _need(abs(p[2]) <= math.pi + 1e-9, f"{name}: heading {p[2]!r} outside [-pi, pi]")
    return p


def _decode_body(kind: str, b: dict):
    if kind == Observation.KIND:
        return Observation(step=_int(b, "step"), agent=_int(b, "agent", 0, 4095),
                           pose=_pose(b, "pose"), roll=_float(b, "roll", -1.57, 1.57),
                           z=_float(b, "z", -1e9, 1e9, none_ok=True),
                           next_pose=_pose(b, "next_pose"))
    if kind == Control.KIND:
        return Control(step=_int(b, "step"), agent=_int(b, "agent", 0, 4095),
                       u=_float(b, "u", -100.0, 100.0))
    if kind == Likelihood.KIND:
        coord = b.get("coord")
        if coord is not None:
            _need(isinstance(coord, list) and len(coord) <= 4096
                  and all(isinstance(a, int) and not isinstance(a, bool) and 0 <= a < 4096
                          for a in coord) and len(set(coord)) == len(coord),
                  f"coord = {coord!r}: must be a list of distinct agent ids")
            coord = tuple(coord)
        return Likelihood(step=_int(b, "step"), agent=_int(b, "agent", 0, 4095),
                          pose=_pose(b, "pose"), roll=_float(b, "roll", -1.57, 1.57),
                          z=_float(b, "z", -1e9, 1e9, none_ok=True), sensor=_sensor(b),
                          coordinate=coord)
    if kind == Plan.KIND:
        controls = _array(b, "controls", (None,))
        t = controls.shape[0]
        _need(1 <= t <= _MAX_HORIZON, f"controls: {t} steps, need 1 .. {_MAX_HORIZON}")
        moved = b.get("moved", True)
        _need(isinstance(moved, bool), f"moved = {moved!r}: must be true or false")
        return Plan(step=_int(b, "step"), agent=_int(b, "agent", 0, 4095),
                    round=_int(b, "round", 0, 4096), controls=controls,
                    poses=_array(b, "poses", (t, 3)), corners=_array(b, "corners", (t, 4, 2)),
                    individual_cost=_float(b, "J"), sensor=_sensor(b), moved=moved)
    if kind == Start.KIND:
        return Start(poses=_array(b, "poses", (None, 3)))
    if kind == StepRecord.KIND:
        _need(isinstance(b.get("record"), dict), "record: must be a map")
        _need(isinstance(b.get("timing"), dict), "timing: must be a map")
        return StepRecord(step=_int(b, "step"), agent=_int(b, "agent", 0, 4095),
                          record=b["record"], timing=b["timing"])
    if kind == Hello.KIND:
        return Hello(agent=_int(b, "agent", 0, 4095), pid=_int(b, "pid", 0, 2**31))
    if kind == Shutdown.KIND:
        _need(isinstance(b.get("reason"), str), "reason: must be a string")
        return Shutdown(reason=b["reason"])
    raise MessageError(f"unknown kind {kind!r}")


def decode(data: bytes, key: bytes, run: str) -> Envelope:
    """Check and decode wire bytes; raise :class:`MessageError` saying what is wrong."""
    if not isinstance(data, bytes | bytearray | memoryview):
        raise MessageError(f"payload of type {type(data).__name__}, not bytes")
    data = bytes(data)
    _need(len(data) <= _MAX_BYTES, f"{len(data)} bytes: over the {_MAX_BYTES} limit")
    try:
        outer = msgpack.unpackb(data, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several types on garbage
        raise MessageError(f"not msgpack: {type(exc).__name__}") from None
    _need(isinstance(outer, list) and len(outer) == 2 and isinstance(outer[0], bytes)
          and isinstance(outer[1], bytes), "not an authenticated envelope")
    packed, tag = outer
    good = hmac.new(key, packed, hashlib.sha256).digest()
    _need(hmac.compare_digest(good, tag), "authentication failed (bad HMAC tag)")
    try:
        env = msgpack.unpackb(packed, raw=False, strict_map_key=True)
    except Exception as exc:
        raise MessageError(f"envelope not msgpack: {type(exc).__name__}") from None
    _need(isinstance(env, dict), "envelope: must be a map")
    _need(env.get("v") == SCHEMA_VERSION, f"schema version {env.get('v')!r}, expected "
          f"{SCHEMA_VERSION}")
    _need(env.get("run") == run, f"run {env.get('run')!r} is not this run")
    src = env.get("src")
    _need(src == "world" or (isinstance(src, int) and not isinstance(src, bool)
                             and 0 <= src < 4096), f"src = {src!r}")
    seq = _int(env, "seq")
    t = _float(env, "t", 0.0)
    pos = env.get("pos")
    if pos is not None:
        _need(isinstance(pos, list) and len(pos) == 2
              and all(isinstance(v, int | float) and math.isfinite(v) for v in pos),
              f"pos = {pos!r}")
        pos = (float(pos[0]), float(pos[1]))
    body = env.get("body")
    _need(isinstance(body, dict), "body: must be a map")
    msg = _decode_body(env.get("k"), body)
    return Envelope(msg=msg, src=src, seq=seq, time=t, pos=pos, size=len(data))
