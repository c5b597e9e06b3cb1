"""The codec's paths of a message kind, derived from its schema (comms/schema.py).

Each function here turns a :class:`comms.schema.Kind` into Python source, compiled once at
import, so that a path runs as fast as one written out by hand and yet cannot disagree with
the declaration:

- :func:`writer`: the body's bytes as msgpack packs the body map (a fixmap header, then each
  key and value in wire order), every value read and converted in wire order first (so that
  a message that cannot be encoded raises as packing its body map would), then packed in
  document order: runs of scalar keys and values as one packed tuple less its header, arrays
  as a header cached per shape and their raw bytes, a nested record as bytes cached per
  object (see comms/codec.py).
- :func:`map_reader`: the message of an unpacked body map if every check of the checked path
  holds, else None (or it raises on a missing key or a wrong container; the caller then runs
  the checked path, which names the fault). The tests are written for the values msgpack
  produces: ``type(v) is int`` is "an integer, not a bool"; floats are compared with chained
  bounds (NaN fails every comparison).
- :func:`byte_pattern` and :func:`byte_reader`: a regular expression of the body's bytes as
  the writer writes them (literal keys and type bytes, a group per value) and the function
  that checks the captured bytes and builds the message (None if a check fails). A float64
  is non-finite only if its exponent bits are all ones, so its most significant byte (every
  8th of the little-endian bytes) is then 0x7f or 0xff: arrays with neither are finite.
"""

from __future__ import annotations

import math
import re
import struct

import msgpack
import numpy as np

from comms.schema import (
    HORIZON,
    MAX_AGENTS,
    MAX_HORIZON,
    Array,
    Bool,
    Choice,
    Copies,
    Float,
    Ids,
    Int,
    Kind,
    Map,
    Nested,
    Str,
    array_map,
)

__all__ = ["arr_head", "byte_pattern", "byte_reader", "compile_source",
           "horizon_locator", "map_reader", "writer"]

_packb = msgpack.Packer(use_bin_type=True).pack
_F8 = np.dtype("<f8")
_ndarray = np.ndarray
_frombuffer = np.frombuffer
_PI_TOL = math.pi + 1e-9
_unpack3 = struct.Struct("<3d").unpack

UINT = rb"([\x00-\x7f]|\xcc.|\xcd..|\xce....|\xcf........)"   # a msgpack unsigned integer
U16 = rb"([\x00-\x7f]|\xcc.|\xcd..)"                          # one below 65536
F64 = rb"\xcb(.{8})"
_IDS = rb"((?:[\x90-\x9f]|\xdc..)(?:[\x00-\x7f]|\xcc.|\xcd..)*)"  # a list of ids < 65536
_UBIAS = (0, 0, 0xCC << 8, 0xCD << 16, 0, 0xCE << 32, 0, 0, 0, 0xCF << 64)  # by encoded length
_from_bytes = int.from_bytes


def arr_head(shape: tuple) -> bytes:
    """The packed array map (schema.array_map) of a float64 array of ``shape``, up to its raw
    bytes."""
    full = _packb(array_map(np.zeros(shape)))
    return full[:len(full) - 8 * math.prod(shape)]


def uint(g: bytes) -> int:
    """The value of a captured msgpack unsigned integer."""
    return g[0] if len(g) == 1 else _from_bytes(g, "big") - _UBIAS[len(g)]


def num(v) -> float:
    """float(v) for an integer (not a bool), else NaN (which fails any range test)."""
    return float(v) if type(v) is int else math.nan


def finite(raw: bytes) -> bool:
    """Are all the little-endian float64 values in ``raw`` finite?"""
    hi = raw[7::8]
    if 0x7F not in hi and 0xFF not in hi:
        return True
    return bool(np.isfinite(_frombuffer(raw, _F8)).all())


_BAD = object()     # a list of ids that fails its checks


def map_ids(v, distinct: bool):
    """The tuple of a list of agent ids if its checks hold (see Ids.check), else _BAD."""
    if type(v) is not list or len(v) > 4096:
        return _BAD
    for a in v:
        if type(a) is not int or not 0 <= a < 4096:
            return _BAD
    if distinct and len(set(v)) != len(v):
        return _BAD
    return tuple(v)


def pose_of(raw: bytes):
    """A (3,) pose from its 24 bytes: finite, heading within [-pi, pi] (+1e-9); else None."""
    x, y, h = _unpack3(raw)
    if x - x == 0.0 and y - y == 0.0 and -_PI_TOL <= h <= _PI_TOL:
        return _frombuffer(bytearray(raw), _F8)
    return None


def _bounds(v: str, lo: float, hi: float) -> str:
    """A chained test that ``v`` is finite and in [lo, hi] (NaN fails it)."""
    low = f"{lo!r} <= " if math.isfinite(lo) else "-_INF < "
    high = f" <= {hi!r}" if math.isfinite(hi) else " < _INF"
    return f"{low}{v}{high}"


def compile_source(src: str, name: str, env: dict):
    """The function ``name`` defined by ``src`` in a namespace of ``env`` (and this module's
    helpers)."""
    ns = {"_new": object.__new__, "_NAN": math.nan, "_INF": math.inf, "_F8": _F8,
          "_ndarray": _ndarray, "_PI_TOL": _PI_TOL, "_uint": uint, "_num": num, "_finite": finite,
          "_map_ids": map_ids, "_BAD": _BAD, "_pose_of": pose_of,
          "_unpack_d": struct.Struct(">d").unpack, "_unpackb": msgpack.unpackb, **env}
    exec(compile(src, f"<schema of {name}>", "exec"), ns)   # the source is built above
    return ns[name]


# --- encode -----------------------------------------------------------------------------------

def _wire_z(z: float):
    """The observation z on the wire: nil for NaN (∅), else the float."""
    return None if math.isnan(z) else float(z)


def writer(kind: Kind, env: dict):
    """``write(m, pk, lead, head) -> bytes``: the envelope's bytes, ``lead`` its leading bytes
    and ``head`` the rest of its head (packed as a tuple, less its header); ``env`` names the
    codec's ``_arr_bytes`` and ``_struct_part`` (see comms/codec.py)."""
    name = f"_write_{kind.name}"
    lines = [f"def {name}(m, pk, lead, head):"]
    pieces, group = ["lead", "pk(head)[1:]"], []    # group: (literal key or None, source)

    def flush():
        if any(key is None for key, _ in group):
            pieces.append(f"pk(({', '.join(src for _, src in group)},))[1:]")
        elif group:
            pieces.append(repr(b"".join(_packb(key) for key, _ in group)))
        group.clear()

    n = len(kind.fields)
    header = repr(bytes((0x80 | n,)))
    absent: list[str] = []          # one test per optional field: is it left off?
    for i, f in enumerate(kind.fields):
        v, attr = f"v{i}", f"m.{f.attr}"
        if isinstance(f, Array):
            lines.append(f"    {v} = _arr_bytes({attr}, pk)")
            group.append((f.name, repr(f.name)))
            flush()
            pieces.append(v)
        elif isinstance(f, Nested):
            lines.append(f"    {v} = _struct_part({attr}, pk, _nested_{f.name})")
            group.append((f.name, repr(f.name)))
            flush()
            pieces.append(f"{v} if type({v}) is bytes else pk({v})")
        elif f.optional:
            lines += [f"    {v} = {attr}", f"    if {v} is not None:",
                      f"        {v} = _wire{i}({v})"]
            flush()
            pieces.append(f"b'' if {v} is None else {_packb(f.name)!r} + pk({v})")
            absent.append(f"({v} is None)")
        else:
            if isinstance(f, Float) and f.nil_nan:
                conv = f"_z({attr})"
            elif isinstance(f, Ids | Copies) or (isinstance(f, Int) and f.coerce):
                conv = f"_wire{i}({attr})"
            else:
                conv = attr
            lines.append(f"    {v} = {conv}")
            group += [(f.name, repr(f.name)), (None, v)]
    flush()
    if absent:      # the map's header counts the fields present
        header = f"_HEADS[{' + '.join(absent)}]"
    pieces.insert(2, header)
    lines.append(f"    return b''.join(({', '.join(pieces)}))")
    names = {f"_nested_{f.name}": f.kind for f in kind.fields if isinstance(f, Nested)}
    names.update({f"_wire{i}": f.wire for i, f in enumerate(kind.fields)})
    names["_HEADS"] = tuple(bytes((0x80 | (n - a),)) for a in range(len(absent) + 1))
    return compile_source("\n".join(lines), name, {**env, **names, "_z": _wire_z})


# --- decode: the map path ---------------------------------------------------------------------

def _map_lines(kind: Kind) -> tuple[list, list]:
    """Source lines reading and converting body ``b``'s values, and the tests they must pass."""
    lines, conds, horizon = [], [], False
    for i, f in enumerate(kind.fields):
        v, key = f"v{i}", repr(f.name)
        if isinstance(f, Int) and f.optional:
            lines.append(f"    {v} = b.get({key})")
            conds.append(f"({v} is None or (type({v}) is int and {f.lo!r} <= {v} <= {f.hi!r}))")
        elif isinstance(f, Int):
            lines.append(f"    {v} = b[{key}]")
            conds.append(f"type({v}) is int and {f.lo!r} <= {v} <= {f.hi!r}")
        elif isinstance(f, Float):
            if f.nil_nan:
                lines += [f"    w{i} = b.get({key})",
                          f"    {v} = _NAN if w{i} is None else w{i} if type(w{i}) is float "
                          f"else _num(w{i})"]
                conds.append(f"(w{i} is None or {_bounds(v, f.lo, f.hi)})")
            else:
                lines += [f"    {v} = b[{key}]", f"    if type({v}) is not float:",
                          f"        {v} = _num({v})"]
                conds.append(_bounds(v, f.lo, f.hi))
        elif isinstance(f, Bool):
            lines.append(f"    {v} = b.get({key}, {f.default!r})")
            conds.append(f"type({v}) is bool")
        elif isinstance(f, Choice):
            lines.append(f"    {v} = b[{key}]")
            conds.append(f"{v} in {f.options!r}")
        elif isinstance(f, Array):
            lines += _map_array_lines(i, f, horizon)
            conds.append(f"{v} is not None")
            horizon = horizon or HORIZON in f.shape
        elif isinstance(f, Ids):
            get = f"b.get({key})" if f.optional else f"b.get({key}, [])"
            lines.append(f"    {v} = {get}")
            if f.optional:
                lines.append(f"    if {v} is not None:")
                lines.append(f"        {v} = _map_ids({v}, {f.distinct})")
            else:
                lines.append(f"    {v} = _map_ids({v}, {f.distinct})")
            conds.append(f"{v} is not _BAD")
        elif isinstance(f, Nested):
            lines.append(f"    {v} = _nested_{f.name}(b[{key}])")
            conds.append(f"{v} is not None")
        elif isinstance(f, Str | Map):
            lines.append(f"    {v} = b[{key}]")
            conds.append(f"type({v}) is {'str' if isinstance(f, Str) else 'dict'}")
        else:
            raise TypeError(f"{f.name}: a field of unknown type {type(f).__name__}")
    return lines, conds


def _map_array_lines(i: int, f: Array, horizon: bool) -> list:
    """Source lines setting v<i> to the array of body ``b``'s map ``f.name`` if its checks hold
    (see Array.check), else None; a first horizon axis sets t, a later one must equal it."""
    v, n = f"v{i}", [f"n{i}_{k}" for k in range(len(f.shape))]
    tests = []
    for d, w in zip(n, f.shape, strict=True):
        if w is None:
            tests.append(f"type({d}) is int and {d} >= 0")
        elif w != HORIZON:
            tests.append(f"type({d}) is int and {d} == {w}")
        elif horizon:
            tests.append(f"type({d}) is int and {d} == t")
        else:
            tests.append(f"type({d}) is int and 1 <= {d} <= {MAX_HORIZON}")
    size = " * ".join(["8", *n])
    tests += [f"len(r{i}) == {size}", f"_finite(r{i})"]
    out = [f"    a{i} = b[{f.name!r}]", f"    s{i} = a{i}['s']", f"    r{i} = a{i}['b']",
           f"    {v} = None",
           f"    if (a{i}['d'] == '<f8' and type(s{i}) is list and len(s{i}) == {len(n)}"
           f" and type(r{i}) is bytes):",
           f"        {', '.join(n)}, = s{i}",
           "        if " + " and ".join(tests) + ":",
           f"            {v} = _ndarray(({', '.join(n)},), _F8, bytearray(r{i}))"]
    if f.heading:
        out.append(f"            if not -_PI_TOL <= {v}[2] <= _PI_TOL:")
        out.append(f"                {v} = None")
    if f.probabilities:
        out.append(f"            if not ({v}.size > 0 and bool(({v} >= 0.0).all())):")
        out.append(f"                {v} = None")
    if HORIZON in f.shape and not horizon:
        out.append(f"    t = -1 if {v} is None else {n[f.shape.index(HORIZON)]}")
    return out


def _build(kind: Kind, indent: str) -> list:
    """Source lines building the message from the values v<i> (without __init__)."""
    out = [f"{indent}msg = _new(_CLS)", f"{indent}d = msg.__dict__"]
    out += [f"{indent}d[{f.attr!r}] = v{i}" for i, f in enumerate(kind.fields)]
    return out


def map_reader(kind: Kind):
    """``read(b) -> message | None``: the map path of ``kind`` (see the module docstring)."""
    name = f"_map_{kind.name}"
    lines, conds = _map_lines(kind)
    src = [f"def {name}(b):", *lines, "    if (" + "\n            and ".join(conds) + "):",
           *_build(kind, "        "), "        return msg", "    return None"]
    nested = {f"_nested_{f.name}": map_reader(f.kind) for f in kind.fields
              if isinstance(f, Nested)}
    return compile_source("\n".join(src), name, {"_CLS": kind.cls, **nested})


# --- decode: the byte path --------------------------------------------------------------------

def _rx(f, t: int | None, capture: bool = True) -> bytes:
    """The pattern of field ``f``'s value as the writer writes it (T = ``t``)."""
    if f.rx_kind is None:
        raise ValueError(f"{f.name}: no byte form")
    grp = b"(" if capture else b"(?:"
    if f.rx_kind == "uint":
        rx = U16 if f.hi < 0x10000 else UINT
    elif f.rx_kind == "float":
        rx = rb"\xcb" + grp + rb".{8})"
        if f.nil_nan:
            rx = rb"(?:\xc0|" + rx + rb")"
    elif f.rx_kind == "bool":
        rx = rb"([\xc2\xc3])"
    elif f.rx_kind == "choice":
        rx = rb"(?:" + b"|".join(re.escape(_packb(o)) for o in f.options) + rb")"
    elif f.rx_kind == "array":
        shape = tuple(t if w == HORIZON else w for w in f.shape)
        assert None not in shape and not f.probabilities, f"{f.name}: no byte form"
        n = 8 * math.prod(shape)
        rx = re.escape(arr_head(shape)) + grp + rb".{%d})" % n
    elif f.rx_kind == "nested":
        k = f.kind
        rx = re.escape(bytes((0x80 | len(k.fields),))) + b"".join(
            re.escape(_packb(g.name)) + _rx(g, t, capture=False) for g in k.fields)
        rx = b"(" + rx + b")"
    else:   # ids
        rx = _IDS
    assert capture or f.rx_kind in ("float", "choice", "array"), f"{f.name}: nested"
    return rx


def horizon_locator(kind: Kind) -> bytes | None:
    """The bytes just before the first horizon array's T (its key and header up to its shape's
    first entry), or None if ``kind`` has no horizon."""
    for f in kind.fields:
        if isinstance(f, Array) and HORIZON in f.shape:
            assert f.shape[0] == HORIZON, "the horizon is the first axis of its first array"
            head = arr_head((1, *f.shape[1:]))
            return _packb(f.name) + head[:head.index(b"\xa1s") + 3]   # "s", its list header
    return None


def byte_pattern(kind: Kind, t: int | None = None) -> bytes:
    """The pattern of ``kind``'s body (T = ``t`` for a kind with a horizon), a group per
    field in wire order (after the header's group when some fields are optional)."""
    n = len(kind.fields)
    k = sum(f.optional for f in kind.fields)
    # with optional fields the header is captured (the reader checks it counts the fields
    # present), and each optional field may be left off
    out = [b"([" + re.escape(bytes((0x80 | (n - k),))) + b"-" + re.escape(bytes((0x80 | n,)))
           + b"])" if k else re.escape(bytes((0x80 | n,)))]
    for f in kind.fields:
        part = re.escape(_packb(f.name)) + _rx(f, t)
        out.append(rb"(?:" + part + rb")?" if f.optional else part)
    return b"".join(out)


def byte_reader(kind: Kind, env: dict):
    """``read(m, packed, size) -> Envelope | None``: the message of a byte-path match ``m``
    (groups: the head's five, then the body's), its head checked by ``env["_envelope"]``."""
    name = f"_bytes_{kind.name}"
    n = len(kind.fields)
    opt = [i for i, f in enumerate(kind.fields) if f.optional]
    groups = ["src_g", "seq_g", "t_g", "px", "py", *(["hdr"] if opt else []),
              *(f"g{i}" for i in range(n))]
    lines, conds, plain = [f"    {', '.join(groups)} = m.groups()"], [], []
    if opt:     # the header counts exactly the fields present
        conds.append(f"hdr[0] == {0x80 | n} - ({' + '.join(f'(g{i} is None)' for i in opt)})")
    for i, f in enumerate(kind.fields):
        v, g = f"v{i}", f"g{i}"
        if isinstance(f, Int) and f.optional:
            lines.append(f"    {v} = None if {g} is None else {g}[0] if len({g}) == 1 "
                         f"else _uint({g})")
            conds.append(f"({v} is None or {v} <= {f.hi!r})")
        elif isinstance(f, Int):
            lines.append(f"    {v} = {g}[0] if len({g}) == 1 else _uint({g})")
            conds.append(f"{v} <= {f.hi!r}")
        elif isinstance(f, Float):
            if f.nil_nan:
                lines.append(f"    {v} = _NAN if {g} is None else _unpack_d({g})[0]")
                conds.append(f"({g} is None or {_bounds(v, f.lo, f.hi)})")
            else:
                lines.append(f"    {v} = _unpack_d({g})[0]")
                conds.append(_bounds(v, f.lo, f.hi))
        elif isinstance(f, Bool):
            lines.append(f"    {v} = {g} == b'\\xc3'")
        elif isinstance(f, Array) and f.heading:
            lines.append(f"    {v} = _pose_of({g})")
            conds.append(f"{v} is not None")
        elif isinstance(f, Array):
            plain.append((i, f))
        elif isinstance(f, Nested):
            lines.append(f"    {v} = _CACHE_{f.name}.get({g}) or _struct_of({g}, "
                         f"_CACHE_{f.name}, _nested_{f.name}, _KIND_{f.name})")
            conds.append(f"{v} is not None")
        else:   # optional ids: a list of unsigned integers (the pattern says)
            distinct = f" or len(set({v})) != len({v})" if f.distinct else ""
            lines += [f"    {v} = None", f"    if {g} is not None:",
                      f"        {v} = _unpackb({g})",
                      f"        if len({v}) > {MAX_AGENTS}{distinct}:", "            return None",
                      f"        for a in {v}:", f"            if a >= {MAX_AGENTS}:",
                      "                return None",
                      f"        {v} = tuple({v})"]
    if plain:   # one finite test and one copy: the arrays are disjoint views of it
        for i0, f0 in plain:
            if HORIZON in f0.shape:
                rest = math.prod(w for w in f0.shape if w != HORIZON)
                lines.append(f"    t = len(g{i0}) // {8 * rest}")
                break
        lines.append(f"    raw = {' + '.join(f'g{i}' for i, _ in plain)}")
        lines.append("    hi = raw[7::8]")
        conds.append("((0x7F not in hi and 0xFF not in hi) or _finite(raw))")
    src = [f"def {name}(m, packed, size):", *lines,
           "    if not (" + "\n            and ".join(conds or ["True"]) + "):",
           "        return None"]
    if plain:
        src.append("    buf = bytearray(raw)")
        offset = "0"
        for i, f in plain:
            shape = ", ".join("t" if w == HORIZON else str(w) for w in f.shape)
            size = " * ".join(["8", *("t" if w == HORIZON else str(w) for w in f.shape)])
            src.append(f"    v{i} = _ndarray(({shape},), _F8, buf, {offset})")
            offset = size if offset == "0" else f"{offset} + {size}"
    src += _build(kind, "    ")
    src.append("    return _envelope(msg, src_g, seq_g, t_g, px, py, size)")
    extra = {}
    for f in kind.fields:
        if isinstance(f, Nested):
            extra[f"_CACHE_{f.name}"] = env["_caches"].setdefault(f.kind, {})
            extra[f"_nested_{f.name}"] = map_reader(f.kind)
            extra[f"_KIND_{f.name}"] = f.kind
    return compile_source("\n".join(src), name, {**env, **extra, "_CLS": kind.cls})
