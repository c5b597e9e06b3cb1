"""Greedy sequential cooperation: agents plan in index order, each given the plans its
predecessors announced (this step, or the freshest it holds when latency delays them)."""

from __future__ import annotations

from agents.strategies.base import CooperationStrategy
from comms.messages import Plan


class GreedySequential(CooperationStrategy):
    """Round r: agent r plans against the plans of agents 0 .. r - 1."""

    name = "greedy"

    def round_cap(self, n_agents: int) -> int:
        return max(n_agents, 1)

    def plans_in_round(self, agent: int, n_agents: int, rnd: int) -> bool:
        return agent == rnd

    def visible(self, agent: int, step: int, rnd: int, plans: dict[int, Plan]) -> list[Plan]:
        return [plans[a] for a in sorted(plans) if a < agent and plans[a].step <= step]

    def done(self, n_agents: int, rnd: int, changed: bool) -> bool:
        return rnd >= n_agents - 1
