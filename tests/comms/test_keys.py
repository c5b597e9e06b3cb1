"""Per-member Ed25519 signatures (comms/keys.py, ``comms.auth = "ed25519"``, the default):
each member signs with its own key, so no member can sign as another; a captured message
replayed is taken once; a flood of fuzzed and mutated messages into a live run is rejected
and counted, one by one, and changes nothing the run computes."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from small_scenarios import small_scenario

import analysis.launch.run as run_module
from analysis.launch.run import run_team
from comms.codec import MessageError, decode, encode, new_run
from comms.keys import Keyring, make_keyrings
from comms.memory import MemoryNetwork
from comms.messages import Control, Likelihood, Plan, SensorSpec

SPEC = SensorSpec("bearing", 0.1, 0.05, 100.0, math.pi / 4)
# six steps with a cheaper planner and no predicted costs; the UAVs start at one point (the
# default team layout)
SC = small_scenario({"run.steps": 6, "planner.budget": 4, "planner.samples": 2,
                     "run.predictions": False},
                    defaults=("team", "planner.prediction_samples"))


def _lik(agent: int, step: int = 0) -> Likelihood:
    return Likelihood(step=step, agent=agent, pose=np.array([150.0, 60.0, 1.5]), roll=0.0,
                      z=math.nan, sensor=SPEC)


def _plan(agent: int, step: int = 0) -> Plan:
    return Plan(step=step, agent=agent, round=0, controls=np.zeros(4), poses=np.zeros((4, 3)),
                corners=np.zeros((4, 4, 2)), individual_cost=1.0, sensor=SPEC)


def test_a_member_cannot_sign_as_another():
    rings = make_keyrings(3)
    run, _ = new_run()
    good = encode(_lik(1), rings[1], run, 1, 0, 0.5)
    assert decode(good, rings[0], run).src == 1 and decode(good, rings["world"], run).src == 1
    forged = encode(_lik(0), rings[1], run, 0, 0, 0.5)        # agent 1 signing as agent 0
    for reader in (rings[2], rings["world"]):
        with pytest.raises(MessageError, match=r"bad signature of 0"):
            decode(forged, reader, run)
    as_world = encode(Control(step=0, agent=0, u=0.0), rings[2], run, "world", 0, 0.5)
    with pytest.raises(MessageError, match=r"bad signature of 'world'"):
        decode(as_world, rings[0], run)
    stranger = encode(_lik(7), rings[1], run, 7, 0, 0.5)
    with pytest.raises(MessageError, match=r"no public key for sender 7"):
        decode(stranger, rings[0], run)
    hmac_signed = encode(_lik(1), b"\x01" * 32, run, 1, 0, 0.5)
    with pytest.raises(MessageError, match=r"bad signature of 1"):
        decode(hmac_signed, rings[0], run)
    other_run = make_keyrings(3)                              # another run's keys
    with pytest.raises(MessageError, match=r"bad signature of 1"):
        decode(encode(_lik(1), other_run[1], run, 1, 0, 0.5), rings[0], run)


def test_a_good_signature_is_checked_once_a_bad_one_every_time():
    """The first check of a message's signature is remembered for every keyring of the
    process (a team in one process checks each team message once, not M - 1 times); a
    message altered after signing, or the same bytes under another run's keys, is still
    rejected each time, whatever was checked before."""
    from comms import keys

    rings = make_keyrings(3)
    run, _ = new_run()
    good = encode(_lik(1), rings[1], run, 1, 0, 0.5)
    keys._GOOD.clear()
    assert decode(good, rings[0], run).src == 1
    assert len(keys._GOOD) == 1
    assert decode(good, rings[2], run).src == 1 and len(keys._GOOD) == 1   # remembered
    body = good.rfind(b"\xc4\x40")
    altered = bytearray(good)
    altered[body - 2] ^= 0x01                    # one bit of the signed bytes, signature kept
    for _ in range(2):
        with pytest.raises(MessageError):
            decode(bytes(altered), rings[2], run)
    other = make_keyrings(3)                     # the same bytes, another run's public keys
    with pytest.raises(MessageError, match=r"bad signature of 1"):
        decode(good, other[0], run)
    assert len(keys._GOOD) == 1


def test_a_keyring_travels_as_text_and_keeps_its_identity():
    rings = make_keyrings(2)
    back = Keyring.from_text(rings[1].to_text())
    run, _ = new_run()
    assert back.node == 1 and set(back.public) == {"world", 0, 1}
    assert decode(encode(_plan(1), back, run, 1, 3, 0.0), rings[0], run).seq == 3
    checker = Keyring.from_text(json.dumps({**json.loads(rings[0].to_text()),
                                            "private": None}))
    with pytest.raises(ValueError, match="no private key"):
        checker.sign(b"x")
    with pytest.raises(ValueError, match="not a searchtrack keyring"):
        Keyring.from_text('{"node": 1}')


def _mutations(genuine: list[bytes], n: int, rng: np.random.Generator) -> list[bytes]:
    """``n`` messages, each a genuine one with bytes flipped, cut, inserted or swapped in
    (never equal to a genuine one), or raw garbage."""
    out = []
    originals = set(genuine)
    while len(out) < n:
        data = bytearray(genuine[rng.integers(len(genuine))])
        kind = rng.integers(5)
        if kind == 0:
            for _ in range(int(rng.integers(1, 4))):
                data[rng.integers(len(data))] ^= 1 << int(rng.integers(8))
        elif kind == 1:
            data = data[:int(rng.integers(1, len(data)))]
        elif kind == 2:
            at = int(rng.integers(len(data)))
            data[at:at] = rng.bytes(int(rng.integers(1, 9)))
        elif kind == 3:
            a, b = sorted(rng.integers(len(data), size=2))
            data[a:b] = bytes(reversed(data[a:b]))
        else:
            data = bytearray(rng.bytes(int(rng.integers(1, 200))))
        if bytes(data) not in originals:
            out.append(bytes(data))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("count", [100_000], ids=["1e5"])
def test_fuzzed_and_replayed_messages_into_a_live_run_change_nothing(tmp_path, monkeypatch,
                                                                     count):
    """Every node's queue of a live in-process run gets mutated copies of messages the run's
    members really signed (and a replay of genuine ones, already taken): 0 crashes, every one
    rejected and counted with a reason, and the log, beliefs included, is the clean run's."""
    assert SC.comms.auth == "ed25519"
    run_team(SC, tmp_path / "clean", plot=False)
    injected: dict = {}
    rng = np.random.default_rng(11)

    class Flooded(MemoryNetwork):
        def __init__(self, n_agents, run, key):
            super().__init__(n_agents, run, key)
            genuine = [encode(_lik(a, s), key[a], run, a, s, s + 0.5)
                       for a in range(n_agents) for s in range(3)]
            genuine += [encode(_plan(a), key[a], run, a, 10 + a, 0.0)
                        for a in range(n_agents)]
            genuine += [encode(Control(step=0, agent=0, u=0.0), key["world"], run, "world",
                               0, 0.5)]
            per = count // len(self.queues)
            for node in self.queues:
                bad = _mutations(genuine, per, rng)
                for data in bad:
                    self.queues[node].put(data)
                injected[node] = len(bad)

    monkeypatch.setattr(run_module, "MemoryNetwork", Flooded)
    summary = run_team(SC, tmp_path / "flooded", plot=False)
    assert summary["rejected"] == sum(injected.values())
    assert (tmp_path / "flooded" / "steps.jsonl").read_bytes() == \
        (tmp_path / "clean" / "steps.jsonl").read_bytes()


def test_captured_messages_replayed_later_are_rejected(tmp_path, monkeypatch):
    """A spy copies the team messages of the first steps as they are sent and replays them
    into every agent's queue later in the run: each copy is refused as already taken and the
    log is the clean run's."""
    run_team(SC, tmp_path / "clean", plot=False)
    captured: list[bytes] = []
    counts = {"replayed": 0}

    class Spied(MemoryNetwork):
        def endpoint(self, node):
            ep = super().endpoint(node)
            put = ep._put

            def spy(dest, data):
                if dest == "team" and len(captured) < 12:
                    captured.append((node, data))
                elif dest == "team" and len(captured) >= 12 and counts["replayed"] == 0:
                    for j in range(self.n_agents):
                        for src, old in captured:
                            if src != j:       # (a node drops its own echo unread)
                                self.queues[j].put(old)
                                counts["replayed"] += 1
                put(dest, data)
            ep._put = spy
            return ep

    monkeypatch.setattr(run_module, "MemoryNetwork", Spied)
    summary = run_team(SC, tmp_path / "spied", plot=False)
    assert counts["replayed"] > 0
    assert summary["rejected"] == counts["replayed"] > 0
    assert (tmp_path / "spied" / "steps.jsonl").read_bytes() == \
        (tmp_path / "clean" / "steps.jsonl").read_bytes()
