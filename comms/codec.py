"""Wire format: msgpack envelopes, signed (Ed25519, per sender) or authenticated (HMAC-SHA256,
one key for the run), validated on decode.

A message on the wire is ``msgpack([envelope_bytes, tag])`` with ``tag`` the sender's
Ed25519 signature of ``envelope_bytes`` when ``key`` is a :class:`comms.keys.Keyring`
(checked with the public key of the sender the envelope names), or
``HMAC-SHA256(run key, envelope_bytes)`` when ``key`` is bytes; the envelope a msgpack map::

    {"v": SCHEMA_VERSION, "k": kind, "run": run id, "src": sender, "seq": n,
     "t": simulated send time [s], "pos": sender (x, y) [m] or None, "body": {...}}

Arrays travel as ``{"d": dtype, "s": shape, "b": raw bytes}`` (little-endian float64); the
observation ∅ travels as nil. :func:`decode` checks the tag, the version, the run, the kind,
and every field's type, shape, range and finiteness, and raises :class:`MessageError` with the
reason; a receiver counts and logs it and goes on. Nothing here raises anything else on bad
bytes.

Both directions cost a few microseconds per message. The HMAC's inner and outer SHA-256 states
are computed once per key (RFC 2104) and copied per message. :func:`encode` writes the map's
bytes as msgpack does, from literal keys, a packer per thread and cached pieces (the leading
keys per run and kind, array headers per shape, a sensor spec's map per object). :func:`decode`
matches the envelope of the kinds sent every step against the byte layout encode writes and
checks the values it captures; any other envelope is unpacked and checked as a map. Whatever
fails those checks is checked once more, field by field in a fixed order, by the path that
names the first fault. The paths accept exactly the same messages and return equal ones:
tests/comms/test_codec.py pins them, and the bytes encode writes, to the reference
implementation (the codec before these paths).
"""

from __future__ import annotations

import hashlib
import hmac
import math
import re
import struct
import sys
import threading
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np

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

__all__ = ["Envelope", "MessageError", "decode", "encode", "new_run"]

_MAX_BYTES = 1 << 22   # 4 MiB: no message of a run is anywhere near
_MAX_HORIZON = 64
_MAX_INT = 2**62       # bound of steps, sequence numbers (the default of _int)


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


# --- authentication ----------------------------------------------------------------------------

_IPAD = bytes(b ^ 0x36 for b in range(256))   # translation tables: key XOR ipad / opad
_OPAD = bytes(b ^ 0x5C for b in range(256))
_PADS: dict[bytes, tuple] = {}                  # key -> SHA-256 states after key^ipad, key^opad
_compare_digest = hmac.compare_digest


def _pads(key: bytes) -> tuple:
    """The SHA-256 states that have absorbed the padded key XOR ipad and XOR opad (cached)."""
    k = hashlib.sha256(key).digest() if len(key) > 64 else key
    k = k.ljust(64, b"\0")
    pads = (hashlib.sha256(k.translate(_IPAD)), hashlib.sha256(k.translate(_OPAD)))
    if len(_PADS) >= 64:            # a process sees one key per run: keep the cache small
        _PADS.clear()
    _PADS[key] = pads
    return pads


def _tag(key: bytes, data: bytes) -> bytes:
    """HMAC-SHA256(key, data), equal to ``hmac.new(key, data, hashlib.sha256).digest()``."""
    pads = _PADS.get(key) if type(key) is bytes else None
    if pads is None:
        if type(key) is not bytes:  # bytearray keys (or a TypeError, as hmac raises it)
            return hmac.new(key, data, hashlib.sha256).digest()
        pads = _pads(key)
    inner = pads[0].copy()
    inner.update(data)
    outer = pads[1].copy()
    outer.update(inner.digest())
    return outer.digest()


# --- encoding ----------------------------------------------------------------------------------
#
# The envelope is written as msgpack writes the map (a map is its header and then each key's
# and value's encoding, in order): constant keys as literal bytes, scalar values through the
# packer, arrays of float64 as a header cached per shape and their raw bytes, a SensorSpec as
# the bytes cached per object (it is frozen). Every field is read and converted in the order
# the dict literal of the reference encoder reads it, and packed in document order, so even a
# message that cannot be encoded raises as it did. A writer gets the message, the packer, the
# envelope's leading bytes (map header, "v", "k", "run" and the "src" key) and the rest of its
# head: src, "seq", seq, "t", time, "pos", pos, "body" (packed as a tuple, less its header).

_F8 = np.dtype("<f8")
_ndarray = np.ndarray
_local = threading.local()      # one msgpack packer per thread (a packer is not thread-safe)
_ARR_HEADS: dict[tuple, bytes] = {}             # shape -> {"d": "<f8", "s": shape, "b": <bin hdr>
_SPEC_BYTES: dict[int, tuple] = {}              # id(spec) -> (spec, its packed map)
_PREFIXES: dict[tuple, bytes] = {}              # (kind, run) -> map header, "v", "k", "run", "src"
_SCALARS = (str, float, int, bool)


def _packer():
    pack = _local.pack = msgpack.Packer(use_bin_type=True).pack
    return pack


def _bin_head(n: int) -> bytes:
    """The msgpack header of a bin object of ``n`` bytes."""
    if n < 0x100:
        return bytes((0xC4, n))
    if n < 0x10000:
        return bytes((0xC5, n >> 8, n & 0xFF))
    return b"\xc6" + n.to_bytes(4, "big")


def _arr(a) -> dict:
    a = np.ascontiguousarray(a, dtype="<f8")
    return {"d": "<f8", "s": list(a.shape), "b": a.tobytes()}


def _arr_bytes(a, pk) -> bytes:
    """The packed array map of ``a`` (see _arr)."""
    if type(a) is _ndarray and a.dtype is _F8:
        shape = a.shape
        head = _ARR_HEADS.get(shape)
        if head is not None:
            return head + a.tobytes()   # C order, as ascontiguousarray would lay it out
        if shape:                       # (ascontiguousarray makes a 0-d array 1-d)
            head = b"\x83\xa1d\xa3<f8\xa1s" + pk(list(shape)) + b"\xa1b" + _bin_head(a.nbytes)
            if len(_ARR_HEADS) >= 256:
                _ARR_HEADS.clear()
            _ARR_HEADS[shape] = head
            return head + a.tobytes()
    return pk(_arr(a))


def _spec(s: SensorSpec) -> dict:
    return {"kind": s.kind, "p_miss": s.p_miss, "sigma": s.sigma, "altitude": s.altitude,
            "fov": s.fov}


def _spec_part(s, pk):
    """The packed sensor map of ``s`` (bytes), or the map itself if it does not pack (the
    caller packs it in its place, to raise there)."""
    hit = _SPEC_BYTES.get(id(s))
    if hit is not None and hit[0] is s:
        return hit[1]
    d = _spec(s)
    try:
        packed = pk(d)
    except Exception:
        return d
    if type(s) is SensorSpec and all(type(v) in _SCALARS for v in d.values()):
        # frozen, of immutable fields: its bytes never change
        if len(_SPEC_BYTES) >= 256:
            _SPEC_BYTES.clear()
        _SPEC_BYTES[id(s)] = (s, packed)
    return packed


def _z(z: float):
    return None if math.isnan(z) else float(z)


def _observation(m, pk, lead: bytes, head: tuple) -> bytes:
    step, agent = m.step, m.agent
    pose = _arr_bytes(m.pose, pk)
    roll = m.roll
    z = _z(m.z)
    next_pose = _arr_bytes(m.next_pose, pk)
    return b"".join((lead, pk(head)[1:], b"\x86", pk(("step", step, "agent", agent, "pose"))[1:],
                     pose, pk(("roll", roll, "z", z, "next_pose"))[1:], next_pose))


def _control(m, pk, lead: bytes, head: tuple) -> bytes:
    return b"".join((lead, pk(head)[1:], b"\x83",
                     pk(("step", m.step, "agent", m.agent, "u", m.u))[1:]))


def _likelihood(m, pk, lead: bytes, head: tuple) -> bytes:
    step, agent = m.step, m.agent
    pose = _arr_bytes(m.pose, pk)
    roll = m.roll
    z = _z(m.z)
    spec = _spec_part(m.sensor, pk)
    coord = m.coordinate
    if coord is not None:
        coord = [int(a) for a in coord]
    return b"".join((lead, pk(head)[1:], b"\x86" if coord is None else b"\x87",
                     pk(("step", step, "agent", agent, "pose"))[1:], pose,
                     pk(("roll", roll, "z", z, "sensor"))[1:],
                     spec if type(spec) is bytes else pk(spec),
                     b"" if coord is None else b"\xa5coord" + pk(coord)))


def _plan(m, pk, lead: bytes, head: tuple) -> bytes:
    step, agent, rnd = m.step, m.agent, m.round
    controls = _arr_bytes(m.controls, pk)
    poses = _arr_bytes(m.poses, pk)
    corners = _arr_bytes(m.corners, pk)
    cost = m.individual_cost
    spec = _spec_part(m.sensor, pk)
    moved = m.moved
    return b"".join((lead, pk(head)[1:], b"\x89",
                     pk(("step", step, "agent", agent, "round", rnd, "controls"))[1:], controls,
                     b"\xa5poses", poses, b"\xa7corners", corners, pk(("J", cost, "sensor"))[1:],
                     spec if type(spec) is bytes else pk(spec), b"\xa5moved", pk(moved)))


def _start(m, pk, lead: bytes, head: tuple) -> bytes:
    return b"".join((lead, pk(head)[1:], b"\x81\xa5poses", _arr_bytes(m.poses, pk)))


def _step_record(m, pk, lead: bytes, head: tuple) -> bytes:
    return b"".join((lead, pk(head)[1:], b"\x84", pk(("step", m.step, "agent", m.agent, "record",
                                                  m.record, "timing", m.timing))[1:]))


def _hello(m, pk, lead: bytes, head: tuple) -> bytes:
    return b"".join((lead, pk(head)[1:], b"\x82", pk(("agent", m.agent, "pid", m.pid))[1:]))


def _shutdown(m, pk, lead: bytes, head: tuple) -> bytes:
    return b"".join((lead, pk(head)[1:], b"\x81", pk(("reason", m.reason))[1:]))


def _by_body(m, pk, lead: bytes, head: tuple) -> bytes:
    """The rare kinds (a rejoin's): their body map as msgpack packs it."""
    return b"".join((lead, pk(head)[1:], pk(_body(m))))


_WRITERS = {Observation: _observation, Control: _control, Likelihood: _likelihood, Plan: _plan,
            Start: _start, StepRecord: _step_record, Hello: _hello, Shutdown: _shutdown,
            Rejoin: _by_body, BeliefRequest: _by_body, BeliefState: _by_body,
            Down: _by_body}


def _writer(msg):
    """The writer of ``msg``'s type (a subclass of a message type is encoded as that type)."""
    for cls, writer in _WRITERS.items():
        if isinstance(msg, cls):
            return writer
    raise TypeError(f"cannot encode {type(msg).__name__}")


def _body(msg) -> dict:
    """The body map of ``msg``: what the writers above write (used as such for an odd run)."""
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
    if isinstance(msg, Rejoin):
        return {"step": msg.step, "agent": msg.agent, "pose": _arr(msg.pose),
                "donor": int(msg.donor), "down": [int(a) for a in msg.down]}
    if isinstance(msg, BeliefRequest | Down):
        return {"step": msg.step, "agent": msg.agent}
    if isinstance(msg, BeliefState):
        return {"step": msg.step, "agent": msg.agent, "belief": _arr(msg.belief)}
    raise TypeError(f"cannot encode {type(msg).__name__}")


def _prefix(kind: str, run: str, pk) -> bytes:
    """The envelope map's header and its "v", "k", "run" and "src" key (cached per kind, run)."""
    prefix = b"\x88" + pk(("v", SCHEMA_VERSION, "k", kind, "run", run, "src"))[1:]
    if len(_PREFIXES) >= 64:
        _PREFIXES.clear()
    _PREFIXES[(kind, run)] = prefix
    return prefix


def encode(msg, key: bytes, run: str, src: int | str, seq: int, time: float,
           pos=None) -> bytes:
    """Serialise and sign ``msg`` (see the module docstring)."""
    kind = msg.KIND
    head = (src, "seq", int(seq), "t", float(time), "pos",
            None if pos is None else [float(pos[0]), float(pos[1])], "body")
    writer = _WRITERS.get(type(msg)) or _writer(msg)
    try:
        pack = _local.pack
    except AttributeError:
        pack = _packer()
    if type(kind) is str and type(run) is str:
        packed = writer(msg, pack, _PREFIXES.get((kind, run)) or _prefix(kind, run, pack), head)
    else:   # an odd kind or run (not a string): the map itself, packed
        packed = pack({"v": SCHEMA_VERSION, "k": kind, "run": run, "src": src, "seq": head[2],
                       "t": head[4], "pos": head[6], "body": _body(msg)})
    n = len(packed)
    # msgpack of [packed, tag]: a 2-array of two bin objects, the 32-byte tag's header c4 20
    if n < 0x100:
        outer = bytes((0x92, 0xC4, n))
    elif n < 0x10000:
        outer = bytes((0x92, 0xC5, n >> 8, n & 0xFF))
    else:
        outer = b"\x92\xc6" + n.to_bytes(4, "big")
    if type(key) is not bytes and hasattr(key, "sign"):    # Ed25519, comms/keys.py
        return b"".join((outer, packed, b"\xc4\x40", key.sign(packed)))
    pads = _PADS.get(key) if type(key) is bytes else None
    if pads is None:
        return b"".join((outer, packed, b"\xc4\x20", _tag(key, packed)))
    inner = pads[0].copy()
    inner.update(packed)
    mac = pads[1].copy()
    mac.update(inner.digest())
    return b"".join((outer, packed, b"\xc4\x20", mac.digest()))


# --- decoding: the checking path (names the first fault) -----------------------------------

def _need(cond: bool, reason: str) -> None:
    if not cond:
        raise MessageError(reason)


def _int(body: dict, name: str, lo: int = 0, hi: int = _MAX_INT) -> int:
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
    n = math.prod(s)    # exact (a product of dimensions must not wrap around)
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
    if kind == Rejoin.KIND:
        down = b.get("down", [])
        _need(isinstance(down, list) and len(down) <= 4096
              and all(type(a) is int and 0 <= a <= 4095 for a in down),
              f"down = {down!r}: must be a list of agent ids")
        return Rejoin(step=_int(b, "step"), agent=_int(b, "agent", 0, 4095),
                      pose=_array(b, "pose", (3,)), donor=_int(b, "donor", -1, 4095),
                      down=tuple(down))
    if kind == BeliefRequest.KIND:
        return BeliefRequest(step=_int(b, "step"), agent=_int(b, "agent", 0, 4095))
    if kind == Down.KIND:
        return Down(step=_int(b, "step"), agent=_int(b, "agent", 0, 4095))
    if kind == BeliefState.KIND:
        belief = _array(b, "belief", (None, None))
        _need(bool(np.all(belief >= 0.0)) and belief.size > 0, "belief: must be a non-empty "
              "array of probabilities")
        return BeliefState(step=_int(b, "step"), agent=_int(b, "agent", 0, 4095),
                           belief=belief)
    raise MessageError(f"unknown kind {kind!r}")


def _decode_checked(env, run: str, size: int) -> Envelope:
    """Check an authenticated envelope field by field; raise MessageError at the first fault."""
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
    try:
        msg = _decode_body(env.get("k"), body)
    except MessageError:
        raise
    except Exception as exc:  # a fault the checks above did not foresee: still a bad message
        raise MessageError(f"malformed body: {type(exc).__name__}") from None
    return Envelope(msg=msg, src=src, seq=seq, time=t, pos=pos, size=size)


# --- decoding: the map path -------------------------------------------------------------------
#
# For the kinds that are not sent every step (start, step record, hello, shutdown), and for the
# sensor map of the byte path below: one function per kind takes the unpacked map and returns
# the message if every check of the checking path above holds, else None (or it raises: a
# missing key, a wrong container type); either way decode() then runs the checking path, which
# gives the reason. The tests are written for the values msgpack produces (exact dict, list,
# str, bytes, int, float, bool, None, ExtType, Timestamp): ``type(v) is int`` is "an integer,
# not a bool", and only a dict can be indexed by a string. Floats are compared with chained
# bounds (NaN fails every comparison); ``x - x == 0.0`` holds for finite x only. A float64 is
# non-finite only if its exponent bits are all ones, so its most significant byte (every 8th
# of the little-endian bytes) is then 0x7f or 0xff: arrays with neither there are finite.

_FAST = sys.byteorder == "little"   # arrays are read as native float64 in place
_new = object.__new__
_frombuffer = np.frombuffer
_NAN = math.nan
_INF = math.inf
_PI_TOL = math.pi + 1e-9
_FOV_LO, _FOV_HI = 1e-6, math.pi - 1e-6
_unpack3 = struct.Struct("<3d").unpack


def _num(v) -> float:
    """float(v) for an integer (not a bool), else NaN (which fails any range test)."""
    return float(v) if type(v) is int else _NAN


def _finite(raw: bytes) -> bool:
    """Are all the little-endian float64 values in ``raw`` finite?"""
    hi = raw[7::8]
    if 0x7F not in hi and 0xFF not in hi:
        return True
    return bool(np.isfinite(_frombuffer(raw, _F8)).all())


def _fast_sensor(s):
    """The SensorSpec of a sensor map if its checks hold (kind; p_miss in [0, 0.999999]; sigma
    in [1e-9, 1e6]; altitude finite, >= 0; fov in [1e-6, pi - 1e-6]), else None."""
    kind = s["kind"]
    p_miss = s["p_miss"]
    sigma = s["sigma"]
    altitude = s["altitude"]
    fov = s["fov"]
    if type(p_miss) is not float:
        p_miss = _num(p_miss)
    if type(sigma) is not float:
        sigma = _num(sigma)
    if type(altitude) is not float:
        altitude = _num(altitude)
    if type(fov) is not float:
        fov = _num(fov)
    if ((kind == "bearing" or kind == "range") and 0.0 <= p_miss <= 0.999999
            and 1e-9 <= sigma <= 1e6 and 0.0 <= altitude < _INF and _FOV_LO <= fov <= _FOV_HI):
        spec = _new(SensorSpec)
        d = spec.__dict__
        d["kind"] = kind
        d["p_miss"] = p_miss
        d["sigma"] = sigma
        d["altitude"] = altitude
        d["fov"] = fov
        return spec
    return None


def _fast_start(b):
    p = b["poses"]
    s = p["s"]
    raw = p["b"]
    if not (p["d"] == "<f8" and type(s) is list and len(s) == 2 and type(raw) is bytes):
        return None
    n = s[0]
    if (type(n) is int and n >= 0 and s[1] == 3 and type(s[1]) is int and len(raw) == 24 * n
            and _finite(raw)):
        msg = _new(Start)
        msg.__dict__["poses"] = _ndarray((n, 3), _F8, bytearray(raw))
        return msg
    return None


def _fast_step_record(b):
    step = b["step"]
    agent = b["agent"]
    record = b["record"]
    timing = b["timing"]
    if (type(step) is int and 0 <= step <= _MAX_INT and type(agent) is int and 0 <= agent <= 4095
            and type(record) is dict and type(timing) is dict):
        msg = _new(StepRecord)
        d = msg.__dict__
        d["step"] = step
        d["agent"] = agent
        d["record"] = record
        d["timing"] = timing
        return msg
    return None


def _fast_hello(b):
    agent = b["agent"]
    pid = b["pid"]
    if type(agent) is int and 0 <= agent <= 4095 and type(pid) is int and 0 <= pid <= 2**31:
        msg = _new(Hello)
        d = msg.__dict__
        d["agent"] = agent
        d["pid"] = pid
        return msg
    return None


def _fast_shutdown(b):
    reason = b["reason"]
    if type(reason) is str:
        msg = _new(Shutdown)
        msg.__dict__["reason"] = reason
        return msg
    return None


_FAST_BODIES = {Start.KIND: _fast_start, StepRecord.KIND: _fast_step_record,
                Hello.KIND: _fast_hello, Shutdown.KIND: _fast_shutdown}


def _decode_fast(env, run: str, size: int) -> Envelope | None:
    """The envelope if every check holds, else None (see the comment above)."""
    src = env["src"]
    seq = env["seq"]
    t = env["t"]
    pos = env.get("pos")
    if not (env["v"] == SCHEMA_VERSION and env["run"] == run
            and (src == "world" or (type(src) is int and 0 <= src < 4096))
            and type(seq) is int and 0 <= seq <= _MAX_INT):
        return None
    if type(t) is not float:
        t = _num(t)
    if not 0.0 <= t < _INF:
        return None
    if pos is not None:
        if type(pos) is not list or len(pos) != 2:
            return None
        x, y = pos
        if type(x) is not float or type(y) is not float or x - x != 0.0 or y - y != 0.0:
            return None
        pos = (x, y)
    msg = _FAST_BODIES[env["k"]](env["body"])
    if msg is None:
        return None
    out = _new(Envelope)
    d = out.__dict__
    d["msg"] = msg
    d["src"] = src
    d["seq"] = seq
    d["time"] = t
    d["pos"] = pos
    d["size"] = size
    return out


# --- decoding: the byte path ------------------------------------------------------------------
#
# A message as encode() writes it has one layout per kind: literal keys and type bytes around
# the values. For the kinds sent every step (plan, likelihood, observation, control) a pattern
# compiled per run matches that layout: this run and schema version, unsigned integers, float64
# scalars, nil where nil is allowed, float64 arrays of the right shapes and byte counts, in this
# key order. A match is thus an envelope whose map holds exactly these keys with values of these
# types (as msgpack would unpack them), and the remaining checks (ranges, finiteness, headings,
# distinct recipients) are applied to the captured bytes. Any other layout (keys in another
# order or missing or extra, values of other types or written in longer forms) goes to the
# msgpack paths above, which decide.

_UINT = rb"([\x00-\x7f]|\xcc.|\xcd..|\xce....|\xcf........)"  # a msgpack unsigned integer
_U16 = rb"([\x00-\x7f]|\xcc.|\xcd..)"                         # one below 65536
_F64 = rb"\xcb(.{8})"
_POSE = rb"\x83\xa1d\xa3<f8\xa1s\x91\x03\xa1b\xc4\x18(.{24})"
_SENSOR = (rb"(\x85\xa4kind(?:\xa7bearing|\xa5range)\xa6p_miss\xcb.{8}\xa5sigma\xcb.{8}"
           rb"\xa8altitude\xcb.{8}\xa3fov\xcb.{8})")
_KIND_AT = len(b"\x88\xa1v" + msgpack.packb(SCHEMA_VERSION) + b"\xa1k")  # the kind's header
_UBIAS = (0, 0, 0xCC << 8, 0xCD << 16, 0, 0xCE << 32, 0, 0, 0, 0xCF << 64)  # by encoded length
_unpack_d = struct.Struct(">d").unpack
_unpack_dd = struct.Struct(">dd").unpack
_unpack_ddd = struct.Struct(">ddd").unpack
_from_bytes = int.from_bytes
_WORLD = b"\xa5world"                    # "world", packed
_TABLES: dict[str, dict] = {}           # run -> {kind's header byte: (decoder, matcher)}
_SENSORS: dict[bytes, SensorSpec] = {}  # packed sensor map -> its (checked) SensorSpec


def _uint(g: bytes) -> int:
    """The value of a captured msgpack unsigned integer."""
    return g[0] if len(g) == 1 else _from_bytes(g, "big") - _UBIAS[len(g)]


_CONTROLS = b"\xa8controls\x83\xa1d\xa3<f8\xa1s\x91"    # a plan's controls, up to their length


def _plan_matcher(head: bytes):
    """The matcher of a run's plans: the pattern of a plan of horizon T (read at its controls'
    shape, compiled on first use) matched against the whole envelope."""
    full: dict[int, Any] = {}

    def arr(n: int) -> bytes:
        return rb"\xa1b" + re.escape(_bin_head(8 * n)) + rb"(.{%d})" % (8 * n)

    def match(packed: bytes):
        i = packed.find(_CONTROLS, 40)
        if i < 0:
            return None
        t = packed[i + len(_CONTROLS)]
        rx = full.get(t)
        if rx is None:
            if not 1 <= t <= _MAX_HORIZON:
                return None
            tb = re.escape(bytes((t,)))
            rx = full[t] = re.compile(
                head + re.escape(_CONTROLS) + tb + arr(t) + rb"\xa5poses\x83\xa1d\xa3<f8\xa1s\x92"
                + tb + rb"\x03" + arr(3 * t) + rb"\xa7corners\x83\xa1d\xa3<f8\xa1s\x93" + tb
                + rb"\x04\x02" + arr(8 * t) + rb"\xa1J" + _F64 + rb"\xa6sensor" + _SENSOR
                + rb"\xa5moved([\xc2\xc3])", re.S).fullmatch
        return rx(packed)

    return match


def _table(run: str) -> dict:
    """The byte-path decoders of ``run``'s messages, by their kind's header byte (cached)."""
    if type(run) is not str:
        return {}
    pk = msgpack.Packer(use_bin_type=True).pack

    def head(kind: str) -> bytes:
        return (rb"\x88\xa1v" + re.escape(pk(SCHEMA_VERSION)) + rb"\xa1k" + re.escape(pk(kind))
                + rb"\xa3run" + re.escape(pk(run)) + rb"\xa3src(" + re.escape(pk("world"))
                + rb"|[\x00-\x7f]|\xcc.|\xcd..)\xa3seq" + _UINT + rb"\xa1t" + _F64
                + rb"\xa3pos(?:\xc0|\x92" + _F64 + _F64 + rb")\xa4body")

    patterns = {
        Plan: (_bytes_plan, head(Plan.KIND) + rb"\x89\xa4step" + _UINT + rb"\xa5agent" + _U16
               + rb"\xa5round" + _U16),
        Likelihood: (_bytes_likelihood, head(Likelihood.KIND) + rb"(?:\x86|(?P<c>\x87))\xa4step"
                     + _UINT + rb"\xa5agent" + _U16 + rb"\xa4pose" + _POSE + rb"\xa4roll" + _F64
                     + rb"\xa1z(?:\xc0|" + _F64 + rb")\xa6sensor" + _SENSOR
                     + rb"(?(c)\xa5coord((?:[\x90-\x9f]|\xdc..)(?:[\x00-\x7f]|\xcc.|\xcd..)*))"),
        Observation: (_bytes_observation, head(Observation.KIND) + rb"\x86\xa4step" + _UINT
                      + rb"\xa5agent" + _U16 + rb"\xa4pose" + _POSE + rb"\xa4roll" + _F64
                      + rb"\xa1z(?:\xc0|" + _F64 + rb")\xa9next_pose" + _POSE),
        Control: (_bytes_control, head(Control.KIND) + rb"\x83\xa4step" + _UINT + rb"\xa5agent"
                  + _U16 + rb"\xa1u" + _F64),
    }
    table = {}
    for cls, (decoder, pattern) in patterns.items():
        matcher = _plan_matcher(pattern) if cls is Plan else re.compile(pattern, re.S).fullmatch
        table[pk(cls.KIND)[0]] = (decoder, matcher)
    assert len(table) == len(patterns), "kinds must differ in their header byte"
    if len(_TABLES) >= 16:
        _TABLES.clear()
    _TABLES[run] = table
    return table


def _sensor_of(raw: bytes) -> SensorSpec | None:
    """The SensorSpec of a packed sensor map if its checks hold, else None (cached)."""
    spec = _fast_sensor(msgpack.unpackb(raw, raw=False, strict_map_key=True))
    if spec is not None:
        if len(_SENSORS) >= 256:
            _SENSORS.clear()
        _SENSORS[raw] = spec
        if len(_SPEC_BYTES) >= 256:
            _SPEC_BYTES.clear()
        _SPEC_BYTES[id(spec)] = (spec, raw)     # its encoding is these very bytes
    return spec


def _pose_of(raw: bytes):
    """A (3,) pose from its 24 bytes: finite, heading within [-pi, pi] (+1e-9); else None."""
    x, y, h = _unpack3(raw)
    if x - x == 0.0 and y - y == 0.0 and -_PI_TOL <= h <= _PI_TOL:
        return _frombuffer(bytearray(raw), _F8)
    return None


def _envelope(msg, src_g: bytes, seq_g: bytes, t_g: bytes, px, py, size: int):
    """The Envelope of ``msg`` from its head's captured bytes, or None if a check fails."""
    if src_g == _WORLD:
        src = "world"
    else:
        src = src_g[0] if len(src_g) == 1 else _from_bytes(src_g, "big") - _UBIAS[len(src_g)]
        if src >= 4096:
            return None
    seq = seq_g[0] if len(seq_g) == 1 else _from_bytes(seq_g, "big") - _UBIAS[len(seq_g)]
    if px is None:
        time = _unpack_d(t_g)[0]
        pos = None
    else:
        time, x, y = _unpack_ddd(t_g + px + py)
        if x - x != 0.0 or y - y != 0.0:
            return None
        pos = (x, y)
    if seq > _MAX_INT or not 0.0 <= time < _INF:
        return None
    out = _new(Envelope)
    d = out.__dict__
    d["msg"] = msg
    d["src"] = src
    d["seq"] = seq
    d["time"] = time
    d["pos"] = pos
    d["size"] = size
    return out


def _bytes_plan(m, packed: bytes, size: int):
    (src_g, seq_g, t_g, px, py, step_g, agent_g, round_g, cb, pb, kb, cost_g, sensor_g,
     moved_g) = m.groups()
    t = len(cb) >> 3
    step = step_g[0] if len(step_g) == 1 else _uint(step_g)
    agent = agent_g[0] if len(agent_g) == 1 else _uint(agent_g)
    rnd = round_g[0] if len(round_g) == 1 else _uint(round_g)
    cost = _unpack_d(cost_g)[0]
    sensor = _SENSORS.get(sensor_g) or _sensor_of(sensor_g)
    raw = cb + pb + kb
    hi = raw[7::8]
    if not (step <= _MAX_INT and agent <= 4095 and rnd <= 4096 and -_INF < cost < _INF
            and sensor is not None and ((0x7F not in hi and 0xFF not in hi) or _finite(raw))):
        return None
    msg = _new(Plan)
    d = msg.__dict__
    d["step"] = step
    d["agent"] = agent
    d["round"] = rnd
    buf = bytearray(raw)        # one copy; the three arrays are disjoint views of it
    d["controls"] = _ndarray((t,), _F8, buf)
    d["poses"] = _ndarray((t, 3), _F8, buf, 8 * t)
    d["corners"] = _ndarray((t, 4, 2), _F8, buf, 32 * t)
    d["individual_cost"] = cost
    d["sensor"] = sensor
    d["moved"] = moved_g == b"\xc3"
    return _envelope(msg, src_g, seq_g, t_g, px, py, size)


def _bytes_likelihood(m, packed: bytes, size: int):
    src_g, seq_g, t_g, px, py, _, step_g, agent_g, pose_g, roll_g, z_g, sensor_g, coord_g = (
        m.groups())
    step = step_g[0] if len(step_g) == 1 else _uint(step_g)
    agent = agent_g[0] if len(agent_g) == 1 else _uint(agent_g)
    roll = _unpack_d(roll_g)[0]
    z = _NAN if z_g is None else _unpack_d(z_g)[0]
    pose = _pose_of(pose_g)
    sensor = _SENSORS.get(sensor_g) or _sensor_of(sensor_g)
    coord = None
    if coord_g is not None:
        coord = msgpack.unpackb(coord_g)     # a list of unsigned integers (the pattern says)
        if len(coord) > 4096 or len(set(coord)) != len(coord):
            return None
        for a in coord:
            if a >= 4096:
                return None
        coord = tuple(coord)
    if not (step <= _MAX_INT and agent <= 4095 and -1.57 <= roll <= 1.57
            and (z_g is None or -1e9 <= z <= 1e9) and pose is not None and sensor is not None):
        return None
    msg = _new(Likelihood)
    d = msg.__dict__
    d["step"] = step
    d["agent"] = agent
    d["pose"] = pose
    d["roll"] = roll
    d["z"] = z
    d["sensor"] = sensor
    d["coordinate"] = coord
    return _envelope(msg, src_g, seq_g, t_g, px, py, size)


def _bytes_observation(m, packed: bytes, size: int):
    src_g, seq_g, t_g, px, py, step_g, agent_g, pose_g, roll_g, z_g, next_g = m.groups()
    step = step_g[0] if len(step_g) == 1 else _uint(step_g)
    agent = agent_g[0] if len(agent_g) == 1 else _uint(agent_g)
    roll = _unpack_d(roll_g)[0]
    z = _NAN if z_g is None else _unpack_d(z_g)[0]
    pose = _pose_of(pose_g)
    next_pose = _pose_of(next_g)
    if not (step <= _MAX_INT and agent <= 4095 and -1.57 <= roll <= 1.57
            and (z_g is None or -1e9 <= z <= 1e9) and pose is not None
            and next_pose is not None):
        return None
    msg = _new(Observation)
    d = msg.__dict__
    d["step"] = step
    d["agent"] = agent
    d["pose"] = pose
    d["roll"] = roll
    d["z"] = z
    d["next_pose"] = next_pose
    return _envelope(msg, src_g, seq_g, t_g, px, py, size)


def _bytes_control(m, packed: bytes, size: int):
    src_g, seq_g, t_g, px, py, step_g, agent_g, u_g = m.groups()
    step = step_g[0] if len(step_g) == 1 else _uint(step_g)
    agent = agent_g[0] if len(agent_g) == 1 else _uint(agent_g)
    u = _unpack_d(u_g)[0]
    if not (step <= _MAX_INT and agent <= 4095 and -100.0 <= u <= 100.0):
        return None
    msg = _new(Control)
    d = msg.__dict__
    d["step"] = step
    d["agent"] = agent
    d["u"] = u
    return _envelope(msg, src_g, seq_g, t_g, px, py, size)


def _claimed_src(packed: bytes):
    """The sender an envelope names (before its signature is checked: whose key to check
    it with); MessageError if there is none."""
    try:
        env = msgpack.unpackb(packed, raw=False, strict_map_key=True)
    except Exception as exc:
        raise MessageError(f"envelope not msgpack: {type(exc).__name__}") from None
    if type(env) is not dict or "src" not in env:
        raise MessageError("envelope: no sender")
    return env["src"]


def decode(data: bytes, key: bytes, run: str) -> Envelope:
    """Check and decode wire bytes; raise :class:`MessageError` saying what is wrong."""
    if type(data) is not bytes:
        if not isinstance(data, bytes | bytearray | memoryview):
            raise MessageError(f"payload of type {type(data).__name__}, not bytes")
        data = bytes(data)
    size = len(data)
    if size > _MAX_BYTES:
        raise MessageError(f"{size} bytes: over the {_MAX_BYTES} limit")
    try:
        outer = msgpack.unpackb(data, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several types on garbage
        raise MessageError(f"not msgpack: {type(exc).__name__}") from None
    if not (type(outer) is list and len(outer) == 2 and type(outer[0]) is bytes
            and type(outer[1]) is bytes):     # (msgpack makes exact lists and bytes)
        raise MessageError("not an authenticated envelope")
    packed, tag = outer
    if type(key) is not bytes and hasattr(key, "verify"):  # Ed25519, comms/keys.py
        why = key.verify(_claimed_src(packed), tag, packed)
        if why is not None:
            raise MessageError(why)
    else:
        pads = _PADS.get(key) if type(key) is bytes else None
        if pads is None:
            good = _tag(key, packed)
        else:
            inner = pads[0].copy()
            inner.update(packed)
            mac = pads[1].copy()
            mac.update(inner.digest())
            good = mac.digest()
        if not _compare_digest(good, tag):
            raise MessageError("authentication failed (bad HMAC tag)")
    if _FAST:
        try:
            entry = (_TABLES.get(run) or _table(run)).get(packed[_KIND_AT])
            if entry is not None:
                m = entry[1](packed)
                if m is not None:
                    out = entry[0](m, packed, size)
                    if out is not None:
                        return out
        except Exception:  # not this layout after all: the msgpack paths decide
            pass
    try:
        env = msgpack.unpackb(packed, raw=False, strict_map_key=True)
    except Exception as exc:
        raise MessageError(f"envelope not msgpack: {type(exc).__name__}") from None
    if _FAST:
        try:
            out = _decode_fast(env, run, size)
        except Exception:  # a missing key, a wrong container: the checking path says which
            out = None
        if out is not None:
            return out
    return _decode_checked(env, run, size)
