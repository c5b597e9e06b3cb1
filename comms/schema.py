"""The wire schema: each message kind's body declared once, as an ordered list of fields.

A field names its key on the wire, the message attribute it carries, its type and the bounds
decode checks. From these declarations comms/derive.py builds every path of comms/codec.py:
the writer of a body's bytes, the body map of an odd envelope, the checked decode (which names
the first fault), the map and byte fast paths. A new field of a message is its attribute in
comms/messages.py and one line here.

Field types (``name`` the key on the wire, ``attr`` the message attribute, default the name):

- :class:`Int` an integer (not a bool) in [lo, hi];
- :class:`Float` a finite number in [lo, hi] (an integer is taken as its float); with
  ``nil_nan`` NaN travels as nil (the observation ∅) and nil or an absent key decode to NaN;
- :class:`Bool`, :class:`Str`, :class:`Map` (a JSON-like map, the log record);
- :class:`Choice` one of a few strings (a sensor's kind);
- :class:`Array` a float64 array ``{"d": "<f8", "s": shape, "b": bytes}`` of a shape whose
  axes are fixed, free (None) or :data:`HORIZON` (the plan's T = N + 1 steps, 1 ..
  :data:`MAX_HORIZON`, the same in every array of the message); ``heading`` checks a pose's
  heading, ``probabilities`` a non-empty array of values >= 0;
- :class:`Ids` a list of agent ids (distinct, or not), ``optional``: None is left off the
  wire and an absent key (or nil) decodes to None;
- :class:`Nested` a frozen record of its own fields (the SensorSpec), as a map;
- :class:`Copies` relayed messages: a list of ``[t, bytes]`` pairs, t a finite simulated
  time >= 0 [s], bytes a message's signed wire form (checked by the receiver, not here), at
  most :data:`MAX_COPY_BYTES` each.

A :class:`Kind` is a message class with its fields in wire order; ``first`` lists the fields
decode checks before the others (the first fault named is the first in that order), and
``fast`` the fast decode path the kind takes: "bytes" for the kinds sent every step (a match
of the bytes saves a quarter to a third of a decode over unpacking and checking the map),
"map" for the bookkeeping kinds (unpacked and checked at 40 % or less of the checked path's
cost), None for the rare kinds of a restart and for the relayed copies (the checked path
alone: a Relayed is one message per agent and step, its copies' own checks are the
receiver's).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from comms.messages import (
    BeliefRequest,
    BeliefState,
    Control,
    Down,
    Hello,
    Intent,
    Likelihood,
    Observation,
    Plan,
    Rejoin,
    Relayed,
    SensorSpec,
    Shutdown,
    Start,
    StepRecord,
    Telemetry,
)
from world.catalogue import SENSOR_KINDS

__all__ = ["HORIZON", "KINDS", "MAX_AGENTS", "MAX_COPIES", "MAX_HORIZON", "MAX_INT", "SENSOR",
           "Array", "Bool", "Choice", "Copies", "Field", "Float", "Ids", "Int", "Kind", "Map",
           "MessageError", "Nested", "Str", "array_map"]

MAX_INT = 2**62        # bound of steps and sequence numbers (Int's default)
MAX_HORIZON = 64       # the longest plan, T steps
MAX_AGENTS = 4096      # agent ids are 0 .. MAX_AGENTS - 1
MAX_COPIES = 65536     # relayed copies in one message
MAX_COPY_BYTES = 4096  # the size of one relayed copy (a likelihood is about 300 bytes)
HORIZON = "T"          # an array axis of the plan's length


class MessageError(ValueError):
    """A message failed authentication or validation (the reason is the text)."""


def need(cond: bool, reason: str) -> None:
    """Raise MessageError(reason) unless ``cond``."""
    if not cond:
        raise MessageError(reason)


def array_map(a) -> dict:
    """The wire form of an array: ``{"d": "<f8", "s": shape, "b": C-order bytes}``."""
    a = np.ascontiguousarray(a, dtype="<f8")
    return {"d": "<f8", "s": list(a.shape), "b": a.tobytes()}


class Field:
    """One body field: its key on the wire, its attribute, and how decode checks it."""

    optional = False        # left off the wire when its value is None
    rx_kind = None          # how the byte path matches it (comms/derive.py); None: no byte form

    def __init__(self, name: str, attr: str | None = None) -> None:
        self.name = name
        self.attr = attr or name

    def wire(self, v):
        """The value as the body map holds it (encode)."""
        return v

    def check(self, b: dict, ctx: dict):
        """The decoded value of this field in body ``b``, or MessageError naming the fault;
        ``ctx`` carries what one field tells another (the horizon)."""
        raise NotImplementedError


class Int(Field):
    """An integer (not a bool) in [lo, hi]; ``coerce``: encode writes int(value);
    ``optional``: None is left off the wire (an absent key decodes to None)."""

    def __init__(self, name, lo: int = 0, hi: int = MAX_INT, attr=None, coerce=False,
                 optional=False) -> None:
        super().__init__(name, attr)
        self.lo, self.hi, self.coerce, self.optional = lo, hi, coerce, optional
        self.rx_kind = "uint" if lo == 0 else None

    def wire(self, v):
        return int(v) if self.coerce else v

    def check(self, b, ctx):
        v = b.get(self.name)
        if v is None and self.optional:
            return None
        need(isinstance(v, int) and not isinstance(v, bool) and self.lo <= v <= self.hi,
             f"{self.name} = {v!r}: must be an integer in [{self.lo}, {self.hi}]")
        return v


class Float(Field):
    """A finite number in [lo, hi], decoded as a float; ``nil_nan``: NaN <-> nil."""

    rx_kind = "float"

    def __init__(self, name, lo: float = -math.inf, hi: float = math.inf, attr=None,
                 nil_nan=False) -> None:
        super().__init__(name, attr)
        self.lo, self.hi, self.nil_nan = lo, hi, nil_nan

    def wire(self, v):
        return (None if math.isnan(v) else float(v)) if self.nil_nan else v

    def check(self, b, ctx):
        v = b.get(self.name)
        if v is None and self.nil_nan:
            return math.nan
        need(isinstance(v, int | float) and not isinstance(v, bool),
             f"{self.name} = {v!r}: must be a number")
        v = float(v)
        need(math.isfinite(v) and self.lo <= v <= self.hi,
             f"{self.name} = {v!r}: must be finite, in [{self.lo}, {self.hi}]")
        return v


class Bool(Field):
    """true or false; an absent key decodes to ``default``."""

    rx_kind = "bool"

    def __init__(self, name, default: bool, attr=None) -> None:
        super().__init__(name, attr)
        self.default = default

    def check(self, b, ctx):
        v = b.get(self.name, self.default)
        need(isinstance(v, bool), f"{self.name} = {v!r}: must be true or false")
        return v


class Str(Field):
    """A string."""

    def check(self, b, ctx):
        need(isinstance(b.get(self.name), str), f"{self.name}: must be a string")
        return b[self.name]


class Map(Field):
    """A map (of JSON-like values)."""

    def check(self, b, ctx):
        need(isinstance(b.get(self.name), dict), f"{self.name}: must be a map")
        return b[self.name]


class Choice(Field):
    """One of ``options`` (strings); ``label`` names it in the reason."""

    rx_kind = "choice"

    def __init__(self, name, options: tuple, label: str, attr=None) -> None:
        super().__init__(name, attr)
        self.options, self.label = options, label

    def check(self, b, ctx):
        need(b.get(self.name) in self.options, f"{self.label} = {b.get(self.name)!r}")
        return b[self.name]


class Array(Field):
    """A float64 array of ``shape`` (int: that length; None: any; HORIZON: the plan's T)."""

    rx_kind = "array"

    def __init__(self, name, shape: tuple, attr=None, heading=False, probabilities=False):
        super().__init__(name, attr)
        self.shape, self.heading, self.probabilities = shape, heading, probabilities
        assert not heading or shape == (3,), "a heading is the third entry of a (3,) pose"

    def wire(self, a) -> dict:
        return array_map(a)

    def check(self, b, ctx):
        name = self.name
        shape = tuple(ctx.get(HORIZON) if w == HORIZON else w for w in self.shape)
        v = b.get(name)
        need(isinstance(v, dict) and v.get("d") == "<f8" and isinstance(v.get("s"), list)
             and isinstance(v.get("b"), bytes), f"{name}: must be a float64 array")
        s = v["s"]
        need(len(s) == len(shape)
             and all(isinstance(d, int) and not isinstance(d, bool) and d >= 0 for d in s)
             and all(w is None or w == d for w, d in zip(shape, s, strict=True)),
             f"{name}: shape {s} is not {list(shape)}")
        n = math.prod(s)    # exact (a product of dimensions must not wrap around)
        need(len(v["b"]) == 8 * n, f"{name}: {len(v['b'])} bytes for shape {s}")
        a = np.frombuffer(v["b"], dtype="<f8").reshape(s).astype(float)
        need(bool(np.all(np.isfinite(a))), f"{name}: holds non-finite values")
        if HORIZON in self.shape and HORIZON not in ctx:
            t = a.shape[self.shape.index(HORIZON)]
            need(1 <= t <= MAX_HORIZON, f"{name}: {t} steps, need 1 .. {MAX_HORIZON}")
            ctx[HORIZON] = t
        if self.heading:
            need(abs(a[2]) <= math.pi + 1e-9, f"{name}: heading {a[2]!r} outside [-pi, pi]")
        if self.probabilities:
            need(bool(np.all(a >= 0.0)) and a.size > 0,
                 f"{name}: must be a non-empty array of probabilities")
        return a


class Ids(Field):
    """A list of agent ids (``distinct``: no repeats), decoded as a tuple; ``optional``: None
    is left off the wire (an absent key decodes to None), else an absent key is ()."""

    def __init__(self, name, attr=None, distinct=False, optional=False) -> None:
        super().__init__(name, attr)
        self.distinct, self.optional = distinct, optional
        self.rx_kind = "ids" if optional else None

    def wire(self, v):
        return [int(a) for a in v]

    def check(self, b, ctx):
        v = b.get(self.name) if self.optional else b.get(self.name, [])
        if v is None and self.optional:
            return None
        need(isinstance(v, list) and len(v) <= MAX_AGENTS
             and all(isinstance(a, int) and not isinstance(a, bool) and 0 <= a < MAX_AGENTS
                     for a in v) and (not self.distinct or len(set(v)) == len(v)),
             f"{self.name} = {v!r}: must be a list of "
             f"{'distinct ' if self.distinct else ''}agent ids")
        return tuple(v)


class Nested(Field):
    """A record of its own fields (``kind``: a :class:`Kind`), as a map."""

    rx_kind = "nested"

    def __init__(self, name, kind: Kind, attr=None) -> None:
        super().__init__(name, attr)
        self.kind = kind

    def wire(self, s) -> dict:
        return {f.name: f.wire(getattr(s, f.attr)) for f in self.kind.fields}

    def check(self, b, ctx):
        s = b.get(self.name)
        need(isinstance(s, dict), f"{self.name}: must be a map")
        return self.kind.check(s)


class Copies(Field):
    """Relayed copies: a list of ``[t, bytes]`` (t >= 0 finite [s]), decoded as a tuple of
    (float, bytes) pairs."""

    def wire(self, v):
        return [[float(t), bytes(b)] for t, b in v]

    def check(self, b, ctx):
        v = b.get(self.name)
        need(isinstance(v, list) and len(v) <= MAX_COPIES,
             f"{self.name}: must be a list of at most {MAX_COPIES} [time, bytes] pairs")
        out = []
        for i, c in enumerate(v):
            need(isinstance(c, list) and len(c) == 2 and isinstance(c[0], int | float)
                 and not isinstance(c[0], bool) and isinstance(c[1], bytes),
                 f"{self.name}[{i}]: must be a [time, bytes] pair")
            t = float(c[0])
            need(math.isfinite(t) and t >= 0.0, f"{self.name}[{i}]: time {c[0]!r} must be "
                 f"finite, >= 0")
            need(0 < len(c[1]) <= MAX_COPY_BYTES, f"{self.name}[{i}]: {len(c[1])} bytes, "
                 f"need 1 .. {MAX_COPY_BYTES}")
            out.append((t, c[1]))
        return tuple(out)


@dataclass(frozen=True)
class Kind:
    """A message class and its body fields in wire order (see the module docstring)."""

    cls: type
    fields: tuple
    first: tuple = ()       # names of the fields checked before the others
    fast: str | None = None  # "bytes" | "map" | None

    def __post_init__(self) -> None:
        names = [f.name for f in self.fields]
        assert len(set(names)) == len(names) and set(self.first) <= set(names)
        opt = [i for i, f in enumerate(self.fields) if f.optional]
        assert opt == list(range(len(names) - len(opt), len(names))), \
            "optional fields come last"
        assert len(names) <= 15, "a body is a fixmap"

    @property
    def name(self) -> str:
        return self.cls.KIND

    def check_order(self) -> list:
        """The fields in the order decode checks them."""
        first = [f for n in self.first for f in self.fields if f.name == n]
        return first + [f for f in self.fields if f.name not in self.first]

    def body(self, msg) -> dict:
        """The body map of ``msg`` (the values read and converted in wire order)."""
        out = {}
        for f in self.fields:
            v = getattr(msg, f.attr)
            if not (f.optional and v is None):
                out[f.name] = f.wire(v)
        return out

    def check(self, b: dict):
        """The message of body map ``b``; MessageError naming the first fault."""
        ctx: dict = {}
        values = {f.attr: f.check(b, ctx) for f in self.check_order()}
        return self.cls(**values)


class IntentKind(Kind):
    """The Intent's schema: its arrays' fields, then the check that they hold K - 1
    alternatives and K probabilities summing to 1."""

    def check(self, b: dict):
        msg = super().check(b)
        k = len(msg.probs)
        need(msg.alternatives.shape[0] == msg.alt_poses.shape[0] == msg.alt_corners.shape[0]
             == k - 1, f"alternatives: {msg.alternatives.shape[0]} sequences, "
             f"{msg.alt_poses.shape[0]} poses and {msg.alt_corners.shape[0]} footprints for "
             f"{k} probabilities (need {k - 1} of each)")
        need(abs(float(msg.probs.sum()) - 1.0) <= 1e-6,
             f"probs: sum to {float(msg.probs.sum())!r}, need 1")
        return msg


# --- the declarations -------------------------------------------------------------------------

_STEP = Int("step")
_AGENT = Int("agent", 0, MAX_AGENTS - 1)

SENSOR = Kind(SensorSpec, (
    Choice("kind", tuple(SENSOR_KINDS), label="sensor.kind"),
    Float("p_miss", 0.0, 0.999999),
    Float("sigma", 1e-9, 1e6),
    Float("altitude", 0.0),
    Float("fov", 1e-6, math.pi - 1e-6)))

_PLAN = (_STEP, _AGENT, Int("round", 0, MAX_AGENTS), Array("controls", (HORIZON,)),
         Array("poses", (HORIZON, 3)), Array("corners", (HORIZON, 4, 2)),
         Float("J", attr="individual_cost"), Nested("sensor", SENSOR),
         Bool("moved", default=True))

KINDS = (
    Kind(Observation, (_STEP, _AGENT, Array("pose", (3,), heading=True),
                       Float("roll", -1.57, 1.57), Float("z", -1e9, 1e9, nil_nan=True),
                       Array("next_pose", (3,), heading=True)), fast="bytes"),
    Kind(Control, (_STEP, _AGENT, Float("u", -100.0, 100.0)), fast="bytes"),
    Kind(Likelihood, (_STEP, _AGENT, Array("pose", (3,), heading=True),
                      Float("roll", -1.57, 1.57), Float("z", -1e9, 1e9, nil_nan=True),
                      Nested("sensor", SENSOR),
                      Ids("coord", "coordinate", distinct=True, optional=True),
                      Int("rnd", 0, MAX_AGENTS, attr="plan_round", optional=True)),
         first=("coord",), fast="bytes"),
    # an Intent is a Plan and its alternatives (placed first: a Plan's subclass is encoded
    # by the first kind it is an instance of)
    IntentKind(Intent, (*_PLAN, Array("alts", (None, HORIZON), attr="alternatives"),
                        Array("alt_poses", (None, HORIZON, 3)),
                        Array("alt_corners", (None, HORIZON, 4, 2)),
                        Array("probs", (None,), probabilities=True)),
               first=("controls", "moved")),
    Kind(Plan, _PLAN, first=("controls", "moved"), fast="bytes"),
    Kind(Start, (Array("poses", (None, 3)),), fast="map"),
    Kind(StepRecord, (_STEP, _AGENT, Map("record"), Map("timing")),
         first=("record", "timing"), fast="map"),
    Kind(Hello, (_AGENT, Int("pid", 0, 2**31)), fast="map"),
    Kind(Shutdown, (Str("reason"),), fast="map"),
    Kind(Rejoin, (_STEP, _AGENT, Array("pose", (3,)), Int("donor", -1, MAX_AGENTS - 1,
                                                            coerce=True), Ids("down")),
         first=("down",)),
    Kind(BeliefRequest, (_STEP, _AGENT)),
    Kind(BeliefState, (_STEP, _AGENT, Array("belief", (None, None), probabilities=True)),
         first=("belief",)),
    Kind(Down, (_STEP, _AGENT)),
    Kind(Relayed, (_STEP, _AGENT, Copies("copies"))),
    Kind(Telemetry, (_STEP, Map("record"), Array("belief", (None, None)),
                     Int("factor", 1, 1 << 16)), first=("record",)),
)
