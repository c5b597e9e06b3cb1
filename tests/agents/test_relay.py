"""Relayed likelihoods under a communication range (``comms.relay``, agents/runtime.py).

Closed form on three UAVs in a line, 300 m apart, with a 400 m range: the middle one hears
both ends, the ends never hear each other (checked on the logged poses at every step).

- without relaying the ends never fuse each other's likelihood;
- with relaying and ideal links every agent fuses all three of every step in that step
  (the middle's copy is sent when it took it, k dt + dt / 2, and arrives then);
- with a latency of 0.3 s a hop, the relayed copy arrives at k dt + 1.1 dt, past the step's
  fusion: it is fused one step late, by re-filtering, and nothing is too old;
- the likelihoods delivered are 4 a step without relaying and 6 with it (``delivered_by_kind``
  in the summary), each agent's duplicates are dropped, and a relayed copy is gated to its
  batch's wait; a forged copy (signed by the relay, not by the author it names) is rejected
  and counted.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from small_scenarios import small_scenario

from agents.fusion import MessageMeasurements, OutOfSequenceFusion
from agents.runtime import AgentRuntime
from analysis.divergence import belief_divergence, max_pairwise_kl, pairwise_kl
from analysis.launch.run import build_agent, link_limits, run_team
from comms.codec import encode, new_run
from comms.keys import make_keyrings
from comms.memory import MemoryNetwork
from comms.messages import Likelihood, Plan, Relayed, SensorSpec
from world.scenario import ConfigError, with_overrides

RANGE, STEPS = 400.0, 6
SPEC = SensorSpec("bearing", 0.1, 0.05, 100.0, math.pi / 4)


def _line(**kw):
    return small_scenario({"team.agents": 3, "run.steps": STEPS, "grid.width": 900.0,
                           "team.spacing": 300.0, "target.start_x": 450.0,
                           "comms.comm_range": RANGE, **kw})


def _run(**kw):
    lines: list[dict] = []
    summary = run_team(_line(**kw), progress=lines.append, plot=False)
    for line in lines:     # the closed form's premise, on the poses the links used
        p = [q[:2] for q in line["poses"]]
        assert math.dist(p[0], p[1]) <= RANGE and math.dist(p[1], p[2]) <= RANGE
        assert math.dist(p[0], p[2]) > RANGE
    return lines, summary


def _agents(line):
    return {a["agent"]: a for a in line["agents"]}


def test_without_relaying_the_ends_never_fuse_each_others_likelihood():
    lines, summary = _run()
    for line in lines:
        a = _agents(line)
        assert (a[0]["fused"], a[1]["fused"], a[2]["fused"]) == ([0, 1], [0, 1, 2], [1, 2])
        assert all(x["late_fused"] == 0 and "relayed" not in x["comms"] for x in a.values())
    assert summary["delivered_by_kind"]["likelihood"] == 4 * STEPS


def test_with_relaying_and_ideal_links_everyone_fuses_all_three_in_the_step():
    lines, summary = _run(**{"comms.relay": True})
    for k, line in enumerate(lines):
        a = _agents(line)
        assert all(x["fused"] == [0, 1, 2] and x["late_fused"] == 0 and x["too_old"] == 0
                   for x in a.values())
        # the middle forwards both ends' (two a step); an end forwards the middle's, and from
        # step 1 on the other end's of the step before too (it took it at the end of that
        # step, after its own Relayed had gone: every copy is forwarded once, in the next)
        assert [a[j]["comms"]["relayed"] for j in range(3)] == [2 * k + 1, 2 * (k + 1),
                                                                2 * k + 1]
        # the middle hears each end's copy of the other end's likelihood of the step before
        # (and its own back, dropped as its own): two duplicates a step after the first
        assert a[1]["comms"]["relay_duplicates"] == 2 * k
        assert a[0]["comms"]["relayed_in"] == a[2]["comms"]["relayed_in"] == k + 1
    kinds = summary["delivered_by_kind"]
    assert kinds["likelihood"] == 6 * STEPS
    assert sum(kinds.values()) == summary["messages_delivered"]
    assert summary["rejected"] == 0


def test_with_a_latency_the_relayed_copy_is_fused_one_step_late():
    """0.3 s a hop: direct at k + 0.8 (fused in step k), relayed at k + 1.1 (in step k + 1,
    by re-filtering step k)."""
    lines, _ = _run(**{"comms.relay": True, "comms.latency": 0.3})
    for k, line in enumerate(lines):
        a = _agents(line)
        assert (a[0]["fused"], a[1]["fused"], a[2]["fused"]) == ([0, 1], [0, 1, 2], [1, 2])
        assert a[0]["late_fused"] == a[2]["late_fused"] == k and a[1]["late_fused"] == 0
        assert all(x["too_old"] == 0 for x in a.values())


def test_relaying_makes_the_beliefs_equal_and_without_it_they_drift_apart():
    on = belief_divergence(_line(**{"comms.relay": True}))
    off = belief_divergence(_line())
    assert on["max_kl"] == pytest.approx([0.0] * STEPS, abs=1e-9)
    # apart while the team searches (a detection then puts every belief on the target, where
    # the ends' different misses far from it no longer count)
    searching = off["first_detection_step"]
    searching = STEPS if searching is None or searching < 0 else searching
    assert searching >= 2
    assert all(d > 1e-6 for d in off["max_kl"][:searching])
    # and equal to the team belief (every likelihood fused in its step, in agent order)
    assert on["team_kl"] == pytest.approx([0.0] * STEPS, abs=1e-9)
    assert all(d > 1e-6 for d in off["team_kl"][:searching])
    assert on["fused_share"] == 1.0 and off["fused_share"] == pytest.approx(4 / 6)


def test_relaying_needs_a_range():
    with pytest.raises(ConfigError, match=r"comms\.relay = true with comms\.comm_range = 0"):
        with_overrides(small_scenario(), {"comms.relay": True})


# --- the runtime's handling of relayed copies, one message at a time ----------------------

class _Bus:
    """Agent 0's runtime (relaying on, Ed25519 keys) and the endpoints of agents 1 and 2."""

    def __init__(self, relay: bool = True) -> None:
        sc = _line(**{"comms.relay": relay, "run.predictions": False})
        self.run, _ = new_run()
        self.rings = make_keyrings(3)
        self.net = MemoryNetwork(3, self.run, self.rings)
        self.rt = AgentRuntime(build_agent(sc, 0, predictions=False), self.net.endpoint(0),
                               link_limits(sc), sc.seed, wait_timeout=5.0)
        self.nodes = {n: self.net.endpoint(n) for n in (1, 2)}

    def signed(self, msg, signer: int, src: int, seq: int = 0, t: float = 0.5) -> bytes:
        """``msg`` as ``src`` would send it, signed with ``signer``'s key."""
        return encode(msg, self.rings[signer], self.run, src, seq, t, None)


def _lik(agent: int, step: int = 0) -> Likelihood:
    return Likelihood(step=step, agent=agent, pose=np.array([150.0, 60.0, 1.5]), roll=0.0,
                      z=math.nan, sensor=SPEC)


def test_a_forged_relayed_copy_is_rejected_and_counted_the_genuine_one_queued():
    bus = _Bus()
    genuine = bus.signed(_lik(2), 2, 2)
    forged = bus.signed(_lik(2, step=1), 1, 2, seq=1)       # agent 1 signing as agent 2
    plan = Plan(step=0, agent=2, round=0, controls=np.zeros(2), poses=np.zeros((2, 3)),
                corners=np.zeros((2, 4, 2)), individual_cost=1.0, sensor=SPEC)
    wrapped = bus.signed(plan, 2, 2, seq=2)                  # genuine, but not a likelihood
    bus.nodes[1].send(0, Relayed(step=0, agent=1, copies=((0.5, genuine), (0.5, forged),
                                                          (0.5, wrapped))), 1.0)
    assert bus.rt._pump(1.0)
    reasons = bus.rt.ep.reasons
    assert bus.rt.ep.rejected == 2
    assert reasons["relayed copy: authentication failed (bad signature of 2)"] == 1
    assert reasons["relayed copy that is not a teammate's likelihood"] == 1
    assert [(h[1], h[3], h[6]) for h in bus.rt.held] == [(2, 1, 0)]   # author, relay, gate
    assert (0, 1) in bus.rt.relays_sent
    # a Relayed naming another relay than its sender is rejected like any team message
    bus.nodes[1].send(0, Relayed(step=1, agent=2, copies=()), 2.0)
    assert bus.rt._pump(1.0) and bus.rt.ep.rejected == 3 and (1, 2) not in bus.rt.relays_sent


def test_a_relayed_copy_waits_for_its_batch_and_a_second_copy_is_a_duplicate():
    bus = _Bus()
    genuine = bus.signed(_lik(2), 2, 2)
    bus.nodes[1].send(0, Relayed(step=0, agent=1, copies=((0.5, genuine),)), 1.0)
    bus.net.endpoint(2).inject(0, genuine)               # the same bytes, directly from 2
    assert bus.rt._pump(1.0) and bus.rt._pump(1.0)
    rt = bus.rt
    rt._deliver_until(1.0)
    assert rt.stats["delivered"] == 1 and len(rt.held) == 1     # the copy is gated
    assert rt.core.fusion.held[0].keys() == {2}
    rt.relay_open = 0                                        # its batch's wait is done
    rt._deliver_until(1.0)
    assert rt.held == [] and rt.stats["delivered"] == 1
    assert rt.relay_stats["relay_duplicates"] == 1 and rt.relay_stats["relayed_in"] == 0
    assert [(c[1], c[4]) for c in rt.to_forward] == [(2, 0)]   # forwarded once, later


def test_relayed_copies_are_refused_when_relaying_is_off():
    bus = _Bus(relay=False)
    bus.nodes[1].send(0, Relayed(step=0, agent=1, copies=()), 1.0)
    assert bus.rt._pump(1.0) and bus.rt.ep.rejected == 1 and bus.rt.held == []


def test_the_fusion_drops_a_second_likelihood_of_an_agent_and_step():
    class _Filter:
        belief = np.full((2, 2), 0.25)

        def fuse(self, measurements):
            self.fused = len(measurements)
            return False

        def predict(self):
            return None

    f = _Filter()
    fusion = OutOfSequenceFusion(f, 3, MessageMeasurements())
    fusion.measure = lambda msg: msg
    assert fusion.hold(_lik(1), 0) and not fusion.hold(_lik(1), 0)
    fusion.fuse(0)
    assert not fusion.hold(_lik(1), 1)          # fused already: not again, late or not
    assert fusion.duplicates == 2 and fusion.late_fused == 0 and f.fused == 1


def test_max_pairwise_kl_closed_form():
    eps = 1e-6
    p = np.array([[0.5, 0.5], [0.0, 0.0]])
    q = np.array([[0.25, 0.25], [0.25, 0.25]])
    mix = lambda x: (1 - eps) * x.ravel() / x.sum() + eps / x.size   # noqa: E731
    kl = lambda a, b: float(np.sum(mix(a) * np.log(mix(a) / mix(b))))   # noqa: E731
    assert max_pairwise_kl([q, q, q]) == pytest.approx(0.0, abs=1e-15)
    assert max_pairwise_kl([q]) == 0.0
    k = pairwise_kl([p, q, q])
    assert k[1, 2] == k[2, 1] == pytest.approx(0.0, abs=1e-15) and k[0, 0] == 0.0
    assert k[0, 1] == pytest.approx(kl(p, q), rel=1e-12)
    assert k[1, 0] == pytest.approx(kl(q, p), rel=1e-12)
    # the larger direction: q puts mass where p has only its eps share
    assert max_pairwise_kl([p, q]) == max_pairwise_kl([q, p])
    assert max_pairwise_kl([p, q]) == pytest.approx(kl(q, p), rel=1e-12)
    assert kl(p, q) == pytest.approx(math.log(2), rel=1e-4) and kl(q, p) > 6.0
