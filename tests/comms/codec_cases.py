"""Messages and helpers shared by the codec's tests (tests/comms/test_codec_*.py): a valid
message of every kind, the run's key, envelopes opened, edited and signed again, and arbitrary
msgpack values to put into them."""

from __future__ import annotations

import dataclasses
import hashlib
import hmac
import math

import msgpack
import numpy as np
from hypothesis import strategies as st

from comms.codec import encode, new_run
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


def _intent(k: int = 3, t: int = 4, seed: int = 2) -> Intent:
    plan = _plan(t, seed)
    rng = np.random.default_rng(seed)
    poses = np.zeros((k - 1, t, 3))
    for i in range(k - 1):
        poses[i] = plan.poses + rng.uniform(-5, 5, plan.poses.shape)
    poses[..., 2] = np.clip(poses[..., 2], -3.0, 3.0)
    probs = rng.uniform(0.1, 1.0, k)
    return Intent(**{f.name: getattr(plan, f.name) for f in dataclasses.fields(Plan)},
                  alternatives=rng.uniform(-0.2, 0.2, (k - 1, t)), alt_poses=poses,
                  alt_corners=rng.uniform(0, 300, (k - 1, t, 4, 2)),
                  probs=np.sort(probs / probs.sum())[::-1].copy())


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
    "likelihood_round": Likelihood(step=7, agent=1, pose=np.array([3.0, 4.0, 0.5]), roll=0.1,
                                   z=0.25, sensor=SPEC, coordinate=(0, 3), plan_round=2),
    "likelihood_round_only": Likelihood(step=7, agent=1, pose=np.array([3.0, 4.0, 0.5]),
                                        roll=0.1, z=0.25, sensor=SPEC, plan_round=0),
    "plan": _plan(),
    "plan_horizon0": _plan(t=1, seed=1),
    "intent": _intent(),
    "intent_one": _intent(k=1, t=2, seed=3),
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


def _packed(data: bytes) -> bytes:
    return msgpack.unpackb(data, raw=False)[0]


def _signed(packed: bytes, key: bytes = KEY) -> bytes:
    """Wire bytes of arbitrary envelope bytes, signed the way the codec signs."""
    return msgpack.packb([packed, hmac.new(key, packed, hashlib.sha256).digest()],
                         use_bin_type=True)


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


REJOIN_MESSAGES = {
    "rejoin": Rejoin(step=9, agent=1, pose=np.array([120.0, 80.0, 0.3])),
    "down": Down(step=7, agent=2),
    "belief_request": BeliefRequest(step=9, agent=1),
    "belief_state": BeliefState(step=9, agent=0, belief=np.full((3, 4), 1.0 / 12)),
}
