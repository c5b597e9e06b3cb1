"""The wire bytes are a contract (comms/codec.py): encode is pinned to the bytes it wrote before
its fast paths (digests of MESSAGES and of a seeded corpus), and both directions are tested
against a verbatim copy of that codec (tests/comms/codec_reference.py) on random messages,
altered and corrupted signed envelopes, non-canonical encodings and every bound decode checks:
the same bytes out of encode; the same accept/reject decision, reason and result out of
decode."""

from __future__ import annotations

import dataclasses
import hashlib
import math
import struct

import numpy as np
import pytest
from codec_cases import KEY, MESSAGES, RUN, _open, _packed, _paths, _plan, _sign, _signed, _value
from codec_reference import _assert_same_decoding, _assert_same_encoding, _reference_encode
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from comms.codec import encode
from comms.messages import (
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
    # the announcement of a plan round (agents.strategies.coloured), with recipients and alone
    "likelihood_round": (282, "290abfba821ca1ae65301f1f96dd733f",
                         314, "d30113b407955ec2eabf289ebe14aa68"),
    "likelihood_round_only": (273, "a69cc177063db4b39c5f899fc531a430",
                              305, "ec26dcfe1b7406811969e36b1f6db50b"),
    "plan": (675, "b141eea3753f1bdc9103931c99b687eb",
            706, "b0135dc396123a6d1aea84ea117ff03f"),
    "plan_horizon0": (386, "fcbc3d33ce7006d15f18e1e58004cd4f",
                     417, "21f03e100578b9525dc9b0fa05774813"),
    "intent": (1569, "da30e953a4233608f5dd15090e94c0e9",
               1600, "4ec2ce11e9ab16656c7173890c390a87"),
    "intent_one": (591, "b6d94ca5038c960706f1dba85e1c9b1e",
                   622, "4b32f869afd18e301f775d07b94da440"),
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
             "coordinate": coord,
             "plan_round": draw(st.none() | st.integers(0, 4096))}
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


# the kinds the reference knows (the intent came after it: tests/comms/test_codec_intent.py)
_VALID = [*(m for m in MESSAGES.values() if m.KIND != "intent"), _plan(t=64, seed=3),
          _plan(t=2, seed=4)]


@pytest.mark.slow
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


@pytest.mark.slow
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


@pytest.mark.slow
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
