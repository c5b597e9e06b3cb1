"""The run's injected faults as the world and every agent read them (``[faults]``).

A fault is part of the scenario, in simulated steps, so every process knows the schedule and
a run with faults is as deterministic as one without: agent j is *down* for the steps
``kill_at <= k < back`` (``back = kill_at + down``). While it is down the world flies its UAV
on the rest of its last plan and then a loiter turn, sends it nothing and waits for nothing
from it; its teammates plan without it and drop whatever it sent for those steps (over Zenoh
its process may still be finishing a step when the orchestrator's SIGKILL reaches it). At
step ``back`` it starts again: the world announces the rejoin to the team (a barrier: nobody
plans step ``back`` before the restarted agent is up), and the *donor* (the lowest-numbered
teammate up at ``back - 1`` and at ``back``) sends it its belief as predicted to ``back``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from world.scenario import Scenario

__all__ = ["Outages", "loiter_control"]


@dataclass(frozen=True)
class Outages:
    """Who is down when. ``agent`` -1: no fault."""

    agent: int = -1
    kill_at: int = 0
    back: int = 0
    n_agents: int = 1

    @classmethod
    def of(cls, scenario: Scenario) -> Outages:
        f = scenario.faults
        if f.agent < 0:
            return cls(n_agents=scenario.team.agents)
        return cls(f.agent, f.kill_at, f.kill_at + f.down, scenario.team.agents)

    def down(self, agent: int, step: int) -> bool:
        """Is ``agent`` down at ``step``?"""
        return agent == self.agent and self.kill_at <= step < self.back

    def live(self, step: int) -> list[int]:
        """The agents up at ``step``."""
        return [a for a in range(self.n_agents) if not self.down(a, step)]

    def rejoins(self, agent: int) -> int | None:
        """The step at which ``agent`` restarts, or None if it never goes down."""
        return self.back if agent == self.agent else None

    def donor(self, agent: int) -> int | None:
        """The teammate that hands ``agent`` its belief when it rejoins (up at the step
        before and at the rejoin step), or None (nobody: it restarts from the prior)."""
        back = self.rejoins(agent)
        if back is None:
            return None
        return next((a for a in range(self.n_agents) if a != agent
                     and not self.down(a, back - 1) and not self.down(a, back)), None)

    def donates_to(self, agent: int) -> list[tuple[int, int]]:
        """(rejoining agent, rejoin step) pairs ``agent`` is the donor of."""
        return [(self.agent, self.back)] if (self.agent >= 0
                                             and self.donor(self.agent) == agent) else []


def loiter_control(plan: list[float] | None, plan_step: int, step: int,
                   max_turn_rate: float) -> float:
    """The turn rate [rad/s] the world flies a down agent's UAV at ``step``: its last plan
    (made at ``plan_step``) while it lasts, then a loiter turn at the maximum rate (the
    direction of the plan's last turn, left if it had none)."""
    if plan:
        offset = step - plan_step
        if 0 <= offset < len(plan):
            return float(plan[offset])
        last = next((u for u in reversed(plan) if u != 0.0), 1.0)
        return float(np.sign(last) * max_turn_rate)
    return float(max_turn_rate)
