"""Tests of when team messages reach an agent in a team run (agents/runtime.py with the link
model of comms/links.py, over the in-memory transport): the step at which a teammate's
likelihood is fused and at which its plan is handed to the core, for a given latency."""

from __future__ import annotations

import json
import math
import threading

import pytest
from small_scenarios import small_scenario

from agents.core import AgentCore
from analysis.launch.run import run_team
from comms.messages import Likelihood, Plan
from world.scenario import Scenario

pytestmark = pytest.mark.processes   # real processes and Zenoh sessions on loopback


def _scenario(**kw) -> Scenario:
    """The small scenario for six steps, greedy (the send times LAGS is written for)."""
    return small_scenario({"run.steps": 6, "team.strategy": "greedy", **kw})


def _records(path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def _late_count(k: int, latency: float, dt: float = 1.0) -> int:
    """Teammate likelihoods of steps < k fused late by the end of step k: the likelihood of
    step s is sent at (s + 1/2) dt and fused at the first step end (k + 1) dt after
    (s + 1/2) dt + latency."""
    if latency <= 0.5 * dt:
        return 0
    return max(0, math.floor(k + 0.5 - latency / dt) + 1)


@pytest.mark.parametrize("latency", [0.0, 0.4, 0.6, 1.0, 2.2, 3.7],
                         ids=["none", "0.4s", "0.6s", "1s", "2.2s", "3.7s"])
def test_likelihood_is_fused_at_the_step_its_latency_gives(tmp_path, latency):
    """With dt = 1 s a teammate's likelihood of step k is fused on time at k when
    latency <= dt / 2 ('fused' holds both agents), else late at step
    k + ceil(latency - dt / 2) (counted in 'late_fused', re-filtered)."""
    sc = _scenario(**{"comms.latency": latency})
    run_team(sc, tmp_path)
    recs = _records(tmp_path / "steps.jsonl")
    assert len(recs) == sc.run.steps
    on_time = latency <= 0.5
    for k, rec in enumerate(recs):
        for j, a in enumerate(rec["agents"]):
            assert a["fused"] == ([0, 1] if on_time else [j]), (k, j)
            assert a["late_fused"] == _late_count(k, latency), (k, j)
            assert a["too_old"] == 0


def test_likelihood_older_than_the_window_is_dropped_in_a_run(tmp_path):
    """With a latency beyond oosm_window steps, every teammate likelihood is dropped as too
    old (counted in too_old) and none is fused."""
    sc = _scenario(**{"comms.latency": 2.7, "comms.oosm_window": 1})
    run_team(sc, tmp_path)
    recs = _records(tmp_path / "steps.jsonl")
    # the likelihood of step s arrives at s + 3.2 and is handed over during step s + 3
    for k, rec in enumerate(recs):
        for j, a in enumerate(rec["agents"]):
            assert a["fused"] == [j]
            assert a["late_fused"] == 0
            assert a["too_old"] == max(0, k - 2), (k, j)


@pytest.fixture
def deliveries(monkeypatch):
    """Record (receiver, receiver's step, kind, sender, message step) of every team message
    handed to an AgentCore."""
    log: list[tuple] = []
    lock = threading.Lock()
    original = AgentCore.receive

    def receive(self, msg):
        if isinstance(msg, Plan | Likelihood):
            with lock:
                log.append((self.id, self.step, type(msg).__name__, msg.agent, msg.step))
        return original(self, msg)

    monkeypatch.setattr(AgentCore, "receive", receive)
    return log


# (plan of agent 0 -> agent 1, plan of agent 1 -> agent 0, likelihoods) step lags for greedy
# with 2 agents at dt = 1 s: agent 0 plans (and sends) at k, agent 1 at k + 1/4, likelihoods
# go out at k + 1/2; deliveries happen at k, k + 1/4 (the round times) and k + 1 (fusion).
LAGS = {0.0: (0, 0, 0), 0.2: (0, 0, 0), 0.6: (0, 0, 1), 1.2: (1, 1, 1), 2.2: (2, 2, 2)}


@pytest.mark.parametrize("latency", list(LAGS), ids=[f"{x}s" for x in LAGS])
def test_plans_and_likelihoods_reach_the_teammate_at_the_expected_step(tmp_path, deliveries,
                                                                       latency):
    """Every plan and likelihood sent at step k reaches the teammate's core during step
    k + lag, lag fixed by the latency and the send times in the step; none is handed over
    twice, and all that are due before the run ends are handed over."""
    sc = _scenario(**{"comms.latency": latency})
    steps = sc.run.steps
    run_team(sc, tmp_path)
    lag = {("Plan", 0): LAGS[latency][0], ("Plan", 1): LAGS[latency][1],
           ("Likelihood", 0): LAGS[latency][2], ("Likelihood", 1): LAGS[latency][2]}
    seen = set()
    for receiver, step_now, kind, sender, msg_step in deliveries:
        assert receiver != sender
        assert step_now - msg_step == lag[(kind, sender)], (kind, sender, msg_step, step_now)
        key = (receiver, kind, sender, msg_step)
        assert key not in seen
        seen.add(key)
    for (kind, sender), d in lag.items():
        got = sorted(k for r, kd, s, k in seen if kd == kind and s == sender)
        assert got == list(range(steps - d)), (kind, sender)
