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

import numpy as np

from world.scenario import Scenario

__all__ = ["Outages", "cut_window", "loiter_control"]


def cut_window(scenario: Scenario, a: int, b: int) -> tuple[float, float] | None:
    """The simulated send times [s] in which the link between agents a and b is cut by the
    scenario's ``[faults]`` (both ways), or None."""
    f = scenario.faults
    if f.cut_a < 0 or {a, b} != {f.cut_a, f.cut_b}:
        return None
    dt = scenario.world.dt
    return (f.cut_at * dt, (f.cut_at + f.cut_steps) * dt)


class Outages:
    """Who is down when: the scenario's fault (``agent`` -1: none; down for
    ``kill_at <= k < back``) and the crashes found while the run goes on (:meth:`crash`,
    :meth:`back_at`: an unplanned outage, announced by the world's Down and Rejoin)."""

    def __init__(self, agent: int = -1, kill_at: int = 0, back: int = 0,
                 n_agents: int = 1) -> None:
        self.agent, self.kill_at, self.back, self.n_agents = agent, kill_at, back, n_agents
        # agent -> [[from, back]] of its unplanned outages (back None: not back yet); the
        # donor the world named for each (agent, rejoin step) of a crash (-1: none)
        self.crashes: dict[int, list[list]] = {}
        self.donors: dict[tuple[int, int], int] = {}

    @classmethod
    def of(cls, scenario: Scenario) -> Outages:
        f = scenario.faults
        if f.agent < 0:
            return cls(n_agents=scenario.team.agents)
        return cls(f.agent, f.kill_at, f.kill_at + f.down, scenario.team.agents)

    def spans(self, agent: int) -> list[tuple[int, float]]:
        """(from, back) of every outage of ``agent`` (back inf: not back yet)."""
        out = [(self.kill_at, self.back)] if agent == self.agent else []
        out += [(a, float("inf") if b is None else b) for a, b in self.crashes.get(agent, [])]
        return out

    def down(self, agent: int, step: int) -> bool:
        """Is ``agent`` down at ``step``?"""
        return any(a <= step < b for a, b in self.spans(agent))

    def live(self, step: int) -> list[int]:
        """The agents up at ``step``."""
        return [a for a in range(self.n_agents) if not self.down(a, step)]

    def crash(self, agent: int, step: int) -> bool:
        """Agent ``agent`` crashed: down from ``step`` (False if it is already down then)."""
        if self.down(agent, step):
            return False
        self.crashes.setdefault(agent, []).append([step, None])
        return True

    def back_at(self, agent: int, step: int) -> None:
        """Agent ``agent``, down since its last crash, plans again from ``step``."""
        spans = self.crashes.get(agent)
        if spans and spans[-1][1] is None:
            spans[-1][1] = max(step, spans[-1][0])

    def crashed(self, agent: int) -> bool:
        """Is ``agent`` down after a crash, not yet back?"""
        spans = self.crashes.get(agent)
        return bool(spans) and spans[-1][1] is None

    def rejoins(self, agent: int) -> int | None:
        """The step at which ``agent`` restarts after the scenario's fault, or None."""
        return self.back if agent == self.agent else None

    def rejoins_at(self, agent: int, step: int) -> bool:
        """Does ``agent`` plan again at ``step`` after an outage?"""
        return any(b == step for _, b in self.spans(agent))

    def donor(self, agent: int, back: int | None = None) -> int | None:
        """The teammate that hands ``agent`` its belief when it rejoins at ``back`` (default:
        the scenario fault's), up at the step before and at the rejoin step; None: nobody
        (it restarts from the prior)."""
        back = self.rejoins(agent) if back is None else back
        if back is None:
            return None
        if (agent, back) in self.donors:
            named = self.donors[(agent, back)]
            return None if named < 0 else named
        return next((a for a in range(self.n_agents) if a != agent
                     and not self.down(a, back - 1) and not self.down(a, back)), None)

    def donates_to(self, agent: int) -> list[tuple[int, int]]:
        """(rejoining agent, rejoin step) pairs ``agent`` is the donor of."""
        pairs = [(j, int(b)) for j in range(self.n_agents)
                 for _, b in self.spans(j) if b != float("inf")]
        return [(j, b) for j, b in pairs if self.donor(j, b) == agent]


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
