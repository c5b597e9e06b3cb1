"""Wire format: msgpack envelopes, signed (Ed25519, per sender) or authenticated (HMAC-SHA256,
one key for the run), validated on decode.

A message on the wire is ``msgpack([envelope_bytes, tag])`` with ``tag`` the sender's
Ed25519 signature of ``envelope_bytes`` when ``key`` is a :class:`comms.keys.Keyring`
(checked with the public key of the sender the envelope names), or
``HMAC-SHA256(run key, envelope_bytes)`` when ``key`` is bytes; the envelope a msgpack map::

    {"v": SCHEMA_VERSION, "k": kind, "run": run id, "src": sender, "seq": n,
     "t": simulated send time [s], "pos": sender (x, y) [m] or None, "body": {...}}

The body of each kind is declared once in comms/schema.py (its fields, their types and
bounds); arrays travel as ``{"d": dtype, "s": shape, "b": raw bytes}`` (little-endian
float64), the observation ∅ as nil. :func:`decode` checks the tag, the version, the run, the
kind and every field's type, shape, range and finiteness, and raises :class:`MessageError`
with the reason; a receiver counts and logs it and goes on. Nothing here raises anything else
on bad bytes.

Both directions cost a few microseconds per message. The HMAC's inner and outer SHA-256 states
are computed once per key (RFC 2104) and copied per message. Every per-kind path is derived
from the schema by comms/derive.py: :func:`encode` writes the map's bytes as msgpack does,
with a writer per kind, a packer per thread and cached pieces (the leading keys per run and
kind, array headers per shape, a sensor spec's map per object). :func:`decode` matches the
envelope of the kinds sent every step (schema ``fast="bytes"``) against the byte layout encode
writes and checks the values it captures; the bookkeeping kinds (``fast="map"``) are unpacked
and checked as a map. Whatever fails those checks is checked once more, field by field in the
schema's order, by the path that names the first fault. The paths accept exactly the same
messages and return equal ones: tests/comms/test_codec_wire.py pins them, and the bytes encode
writes, to the reference implementation (the codec before these paths).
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

from comms import derive
from comms.messages import SCHEMA_VERSION
from comms.schema import KINDS, MAX_HORIZON, MAX_INT, Float, Int, MessageError, array_map, need

__all__ = ["Envelope", "MessageError", "decode", "encode", "new_run"]

_MAX_BYTES = 1 << 22   # 4 MiB: no message of a run is anywhere near
_MAX_HORIZON = MAX_HORIZON
_MAX_INT = MAX_INT
_need = need


@dataclass(frozen=True)
class Envelope:
    """A decoded message with its routing facts."""

    msg: Any
    src: int | str
    seq: int
    time: float            # simulated send time [s]
    pos: tuple | None      # sender's (x, y) at sending [m]
    size: int              # bytes on the wire
    raw: bytes | None = None   # the wire bytes themselves (set by Endpoint.recv: a relay
    #                            forwards them as they are, comms.messages.Relayed)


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
# The envelope is written as msgpack writes the map: constant keys as literal bytes, scalar
# values through the packer, arrays of float64 as a header cached per shape and their raw bytes,
# a nested record (a SensorSpec) as the bytes cached per object (it is frozen). A kind's writer
# (derive.writer) gets the message, the packer, the envelope's leading bytes (map header, "v",
# "k", "run" and the "src" key) and the rest of its head: src, "seq", seq, "t", time, "pos",
# pos, "body" (packed as a tuple, less its header).

_F8 = np.dtype("<f8")
_ndarray = np.ndarray
_local = threading.local()      # one msgpack packer per thread (a packer is not thread-safe)
_ARR_HEADS: dict[tuple, bytes] = {}             # shape -> {"d": "<f8", "s": shape, "b": <bin hdr>
_STRUCT_BYTES: dict[int, tuple] = {}            # id(record) -> (record, its packed map)
_PREFIXES: dict[tuple, bytes] = {}              # (kind, run) -> map header, "v", "k", "run", "src"
_SCALARS = (str, float, int, bool)
_BY_CLASS: dict[type, Any] = {}                # message class -> its schema (see _install)
_BY_NAME: dict[str, Any] = {}                   # kind -> its schema


def _packer():
    pack = _local.pack = msgpack.Packer(use_bin_type=True).pack
    return pack


def _arr_bytes(a, pk) -> bytes:
    """The packed array map of ``a`` (schema.array_map)."""
    if type(a) is _ndarray and a.dtype is _F8:
        shape = a.shape
        head = _ARR_HEADS.get(shape)
        if head is not None:
            return head + a.tobytes()   # C order, as ascontiguousarray would lay it out
        if shape:                       # (ascontiguousarray makes a 0-d array 1-d)
            head = derive.arr_head(shape)
            if len(_ARR_HEADS) >= 256:
                _ARR_HEADS.clear()
            _ARR_HEADS[shape] = head
            return head + a.tobytes()
    return pk(array_map(a))


def _struct_part(s, pk, kind):
    """The packed map of record ``s`` of schema ``kind`` (bytes), or the map itself if it does
    not pack (the caller packs it in its place, to raise there)."""
    hit = _STRUCT_BYTES.get(id(s))
    if hit is not None and hit[0] is s:
        return hit[1]
    d = kind.body(s)
    try:
        packed = pk(d)
    except Exception:
        return d
    if type(s) is kind.cls and all(type(v) in _SCALARS for v in d.values()):
        # frozen, of immutable fields: its bytes never change
        if len(_STRUCT_BYTES) >= 256:
            _STRUCT_BYTES.clear()
        _STRUCT_BYTES[id(s)] = (s, packed)
    return packed


_WRITERS: dict[type, Any] = {}                 # message class -> its writer (derive.writer)


def _kind_of(msg):
    """The schema of ``msg``'s type (a subclass of a message type is encoded as that type)."""
    for cls, kind in _BY_CLASS.items():
        if isinstance(msg, cls):
            return kind
    raise TypeError(f"cannot encode {type(msg).__name__}")


def _writer(msg):
    return _WRITERS[_kind_of(msg).cls]


def _body(msg) -> dict:
    """The body map of ``msg``: what the writers write (used as such for an odd run)."""
    return _kind_of(msg).body(msg)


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

_SEQ, _TIME = Int("seq"), Float("t", 0.0)     # the envelope's checked fields


def _decode_body(kind, b: dict):
    k = _BY_NAME.get(kind) if type(kind) is str else None
    if k is None:
        raise MessageError(f"unknown kind {kind!r}")
    return k.check(b)


def _decode_checked(env, run: str, size: int) -> Envelope:
    """Check an authenticated envelope field by field; raise MessageError at the first fault."""
    _need(isinstance(env, dict), "envelope: must be a map")
    _need(env.get("v") == SCHEMA_VERSION, f"schema version {env.get('v')!r}, expected "
          f"{SCHEMA_VERSION}")
    _need(env.get("run") == run, f"run {env.get('run')!r} is not this run")
    src = env.get("src")
    _need(src == "world" or (isinstance(src, int) and not isinstance(src, bool)
                             and 0 <= src < 4096), f"src = {src!r}")
    seq = _SEQ.check(env, {})
    t = _TIME.check(env, {})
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
# For the kinds the schema gives ``fast="map"`` (start, step record, hello, shutdown), and for
# the sensor map of the byte path below: derive.map_reader's function of the kind takes the
# unpacked body and returns the message if every check of the checking path holds, else None
# (or it raises: a missing key, a wrong container type); either way decode() then runs the
# checking path, which gives the reason.

_FAST = sys.byteorder == "little"   # arrays are read as native float64 in place
_new = object.__new__
_INF = math.inf
_num = derive.num
_FAST_BODIES: dict[str, Any] = {}              # kind -> its map reader (derive.map_reader)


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
# the values. For the kinds the schema gives ``fast="bytes"`` (plan, likelihood, observation,
# control) a pattern compiled per run matches that layout (derive.byte_pattern): this run and
# schema version, unsigned integers, float64 scalars, nil where nil is allowed, float64 arrays
# of the right shapes and byte counts, in this key order. A match is thus an envelope whose map
# holds exactly these keys with values of these types (as msgpack would unpack them), and the
# remaining checks (ranges, finiteness, headings, distinct recipients) are applied to the
# captured bytes (derive.byte_reader). Any other layout (keys in another order or missing or
# extra, values of other types or written in longer forms) goes to the msgpack paths above,
# which decide.

_UINT = derive.UINT
_F64 = derive.F64
_KIND_AT = len(b"\x88\xa1v" + msgpack.packb(SCHEMA_VERSION) + b"\xa1k")  # the kind's header
_UBIAS = (0, 0, 0xCC << 8, 0xCD << 16, 0, 0xCE << 32, 0, 0, 0, 0xCF << 64)  # by encoded length
_unpack_d = struct.Struct(">d").unpack
_unpack_ddd = struct.Struct(">ddd").unpack
_from_bytes = int.from_bytes
_WORLD = b"\xa5world"                    # "world", packed
_TABLES: dict[str, dict] = {}           # run -> {kind's header byte: (decoder, matcher)}
_RECORDS: dict = {}                     # nested schema -> {its packed map: its checked record}


def _struct_of(raw: bytes, cache: dict, read, kind):
    """The record of a packed map of schema ``kind`` if its checks hold (``read``, its map
    path), else None (cached in ``cache``)."""
    rec = read(msgpack.unpackb(raw, raw=False, strict_map_key=True))
    if rec is not None:
        if len(cache) >= 256:
            cache.clear()
        cache[raw] = rec
        if len(_STRUCT_BYTES) >= 256:
            _STRUCT_BYTES.clear()
        _STRUCT_BYTES[id(rec)] = (rec, raw)     # its encoding is these very bytes
    return rec


def _horizon_matcher(kind, head: bytes):
    """The matcher of a run's messages of a kind with a horizon: the pattern for T (read at
    the first horizon array's shape, compiled on first use) matched against the whole
    envelope."""
    full: dict[int, Any] = {}
    locator = derive.horizon_locator(kind)

    def match(packed: bytes):
        i = packed.find(locator, 40)
        if i < 0:
            return None
        t = packed[i + len(locator)]
        rx = full.get(t)
        if rx is None:
            if not 1 <= t <= _MAX_HORIZON:
                return None
            rx = full[t] = re.compile(head + derive.byte_pattern(kind, t), re.S).fullmatch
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

    table = {}
    for kind in _BYTE_KINDS:
        if derive.horizon_locator(kind) is not None:
            matcher = _horizon_matcher(kind, head(kind.name))
        else:
            matcher = re.compile(head(kind.name) + derive.byte_pattern(kind), re.S).fullmatch
        table[pk(kind.name)[0]] = (_BYTE_READERS[kind.name], matcher)
    assert len(table) == len(_BYTE_KINDS), "kinds must differ in their header byte"
    if len(_TABLES) >= 16:
        _TABLES.clear()
    _TABLES[run] = table
    return table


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


_BYTE_KINDS: list = []                          # the schemas of the byte path's kinds
_BYTE_READERS: dict[str, Any] = {}              # kind -> its byte reader (derive.byte_reader)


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


# --- the kinds ---------------------------------------------------------------------------------

def _install(kinds: tuple) -> None:
    """Derive every path of ``kinds`` (comms/schema.py) and make them the codec's: the one
    place a kind's schema enters the codec (called with schema.KINDS on import)."""
    env = {"_envelope": _envelope, "_struct_of": _struct_of, "_caches": _RECORDS}
    for table in (_BY_CLASS, _BY_NAME, _WRITERS, _FAST_BODIES, _BYTE_READERS, _TABLES):
        table.clear()
    _BYTE_KINDS.clear()
    for k in kinds:
        _BY_CLASS[k.cls] = _BY_NAME[k.name] = k
        _WRITERS[k.cls] = derive.writer(k, {"_arr_bytes": _arr_bytes, "_struct_part": _struct_part})
        if k.fast == "map":
            _FAST_BODIES[k.name] = derive.map_reader(k)
        elif k.fast == "bytes":
            _BYTE_KINDS.append(k)
            _BYTE_READERS[k.name] = derive.byte_reader(k, env)


_install(KINDS)
