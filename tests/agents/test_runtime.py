"""Unit tests of the agent runtime's message handling (agents/runtime.py, ``AgentRuntime``):
one message at a time through a real in-memory endpoint (comms/memory.py, wired as
analysis/launch/run.py wires it), checked by what the runtime files and the reasons it counts.

- a team message must come from the agent it names;
- a team message of a step its sender is down at (or before this agent's restart) is
  dropped;
- a team message numbered below an earlier one of its sender is counted out of order;
- observations, Down and Shutdown count only from the world (a teammate's Shutdown is
  dropped and counted); Shutdown ends the agent
  (RunComplete when the world is done, RunAborted otherwise), and so does a Down naming it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from small_scenarios import small_scenario

from agents.runtime import AgentRuntime, RunAborted, RunComplete
from analysis.launch.run import build_agent, link_limits
from comms.codec import encode, new_run
from comms.memory import MemoryNetwork
from comms.messages import Down, Likelihood, Observation, Plan, SensorSpec, Shutdown
from world.scenario import Scenario

SPEC = SensorSpec("bearing", 0.1, 0.05, 100.0, math.pi / 4)
FORGED = "team message from a non-agent or a forged agent id"
DOWN = "team message of a down agent's step or before the restart"
OUT_OF_ORDER = "team message out of order"


class Bus:
    """Agent 0's runtime on a memory network of three agents and the world, and the other
    nodes' endpoints to send it messages."""

    def __init__(self, sc: Scenario, start_step: int = 0) -> None:
        self.run, self.key = new_run()
        self.net = MemoryNetwork(sc.team.agents, self.run, self.key)
        self.rt = AgentRuntime(build_agent(sc, 0, predictions=False), self.net.endpoint(0),
                               link_limits(sc), sc.seed, wait_timeout=5.0,
                               start_step=start_step)
        self.nodes = {n: self.net.endpoint(n) for n in ("world", 1, 2)}

    def send(self, src, msg, t: float = 0.0) -> None:
        """``src`` sends ``msg`` to agent 0 at simulated time ``t``."""
        self.nodes[src].send(0, msg, t)

    def take(self) -> bool:
        """The runtime takes and files the one message waiting for it (its message-handling
        entry point)."""
        return self.rt._pump(1.0)

    @property
    def reasons(self):
        return self.rt.ep.reasons


def _scenario(**kw) -> Scenario:
    return small_scenario({"team.agents": 3, "run.predictions": False, **kw})


def _plan(agent: int, step: int = 0, rnd: int = 0) -> Plan:
    return Plan(step=step, agent=agent, round=rnd, controls=np.zeros(4),
                poses=np.zeros((4, 3)), corners=np.zeros((4, 4, 2)), individual_cost=1.0,
                sensor=SPEC)


def _lik(agent: int, step: int = 0) -> Likelihood:
    return Likelihood(step=step, agent=agent, pose=np.array([150.0, 60.0, 1.5]), roll=0.0,
                      z=math.nan, sensor=SPEC)


def _obs(agent: int, step: int = 0) -> Observation:
    pose = np.array([110.0, 60.0, math.pi / 2])
    return Observation(step=step, agent=agent, pose=pose, roll=0.0, z=math.nan,
                       next_pose=pose)


def test_a_team_message_under_another_agents_id_is_rejected():
    """A Plan or Likelihood naming an agent other than its sender (a teammate, or the
    world) is rejected with its reason and filed nowhere; the genuine one is filed."""
    bus = Bus(_scenario())
    bus.send(1, _plan(2))
    bus.send(1, _lik(2))
    bus.send("world", _lik(1))
    assert all(bus.take() for _ in range(3))
    assert bus.rt.ep.rejected == 3 and bus.reasons[FORGED] == 3
    assert bus.rt.plans_sent == {} and bus.rt.liks_sent == set() and bus.rt.held == []
    bus.send(1, _plan(1, step=0, rnd=0))
    assert bus.take()
    assert bus.rt.plans_sent == {(0, 0, 1): True} and len(bus.rt.held) == 1
    assert bus.rt.ep.rejected == 3


def test_a_team_message_of_a_step_its_sender_is_down_at_is_dropped():
    """Agent 1 down for steps 2 .. 4 ([faults]); agent 2 declared down by the world from
    step 3: their team messages of those steps are dropped with the reason, the ones of
    the steps before are filed."""
    bus = Bus(_scenario(**{"faults.agent": 1, "faults.kill_at": 2, "faults.down": 3}))
    bus.send("world", Down(step=3, agent=2))
    assert bus.take()
    for src, step in [(1, 2), (1, 4), (2, 3), (2, 6)]:
        bus.send(src, _plan(src, step=step))
        assert bus.take()
    assert bus.reasons[DOWN] == 4 and bus.rt.plans_sent == {}
    for src, step in [(1, 1), (1, 5), (2, 2)]:
        bus.send(src, _lik(src, step=step))
        assert bus.take()
    assert bus.reasons[DOWN] == 4
    assert bus.rt.liks_sent == {(1, 1), (5, 1), (2, 2)}          # (step, sender)
    assert bus.rt.ep.rejected == 0


def test_a_team_message_from_before_the_restart_is_dropped():
    """An agent restarted at step 4 drops the teammates' messages of earlier steps."""
    bus = Bus(_scenario(), start_step=4)
    bus.send(1, _lik(1, step=3))
    bus.send(2, _plan(2, step=4))
    assert bus.take() and bus.take()
    assert bus.reasons[DOWN] == 1
    assert bus.rt.liks_sent == set() and bus.rt.plans_sent == {(4, 0, 2): True}


def test_a_team_message_numbered_below_its_senders_last_is_counted_out_of_order():
    """Agent 1's messages numbered 5 then 3 (both genuine): the second is counted out of
    order, and both are filed."""
    bus = Bus(_scenario())
    for seq, step in [(5, 1), (3, 0)]:
        bus.nodes[1].inject(0, encode(_lik(1, step), bus.key, bus.run, 1, seq, step + 0.5))
    assert bus.take() and bus.reasons[OUT_OF_ORDER] == 0
    assert bus.take() and bus.reasons[OUT_OF_ORDER] == 1
    assert bus.rt.liks_sent == {(0, 1), (1, 1)} and bus.rt.ep.rejected == 0


def test_an_observation_counts_only_from_the_world_and_for_this_agent():
    bus = Bus(_scenario())
    bus.send(1, _obs(0, step=0))                 # a teammate posing as the world
    bus.send("world", _obs(1, step=0))           # the world's, for another agent
    assert bus.take() and bus.take()
    assert bus.rt.observations == {}
    mine = _obs(0, step=0)
    bus.send("world", mine)
    assert bus.take()
    assert list(bus.rt.observations) == [0]
    np.testing.assert_array_equal(bus.rt.observations[0].next_pose, mine.next_pose)


def test_shutdown_by_the_world_ends_the_agent():
    """'done' from the world: RunComplete (the run's normal end); any other reason:
    RunAborted naming it."""
    bus = Bus(_scenario())
    bus.send("world", Shutdown(reason="done"))
    with pytest.raises(RunComplete, match="agent 0: the world ended the run"):
        bus.take()
    bus.send("world", Shutdown(reason="the world stopped"))
    with pytest.raises(RunAborted, match=r"shut down by the world \(the world stopped\)") \
            as err:
        bus.take()
    assert not isinstance(err.value, RunComplete)


def test_a_teammates_shutdown_is_dropped_and_counted():
    """Only the world ends a run: a (signed, well-formed) Shutdown from a teammate is
    dropped with its reason, and the agent goes on."""
    bus = Bus(_scenario())
    bus.send(1, Shutdown(reason="done"))
    bus.send(2, Shutdown(reason="stop"))
    assert bus.take() and bus.take()
    assert bus.rt.ep.reasons["shutdown from a sender that is not the world"] == 2
    bus.send("world", Shutdown(reason="done"))
    with pytest.raises(RunComplete):
        bus.take()


def test_down_for_itself_aborts_for_a_teammate_marks_it_down():
    """The world's Down naming this agent ends it (RunAborted); naming a teammate, that
    teammate is down from the step; a teammate's Down is ignored."""
    bus = Bus(_scenario())
    bus.send(1, Down(step=1, agent=2))
    bus.send("world", Down(step=3, agent=1))
    assert bus.take() and bus.take()
    assert not bus.rt.outages.down(2, 5)
    assert [bus.rt.outages.down(1, k) for k in (2, 3, 9)] == [False, True, True]
    bus.send("world", Down(step=3, agent=0))
    with pytest.raises(RunAborted, match="agent 0: declared down by the world from step 3"):
        bus.take()
