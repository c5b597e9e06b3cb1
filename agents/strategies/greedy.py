"""Greedy sequential cooperation by rounds of agents that cannot interact.

Each step the team's interaction graph (:mod:`agents.interaction`: which pairs' footprints
over the horizon can overlap) is coloured greedily by agent index, and the colours plan in
sequence: in round c every agent of colour c plans against the plans its neighbours of lower
colours sent it. Agents of one colour have no edge between them, so planning them together
gives the decisions of sequential greedy in the order (colour, index) with each agent
planning against its neighbours' plans (tests/agents/test_scheduled_rounds.py checks it byte
for byte); a step needs as many rounds as the graph needs colours, not M. A plan goes to the
sender's neighbours only (both ways: a later neighbour plans against it, an earlier one
predicts the team cost with it, :meth:`agents.core.AgentCore.account`).

Who plans when must be known to every agent before a step's rounds (an agent waits for
exactly the plans that will be sent to it). Agent j computes the graph of step k + 1 when it
observes at step k, from the positions the team knows (each teammate's from its last
likelihood or the world's Start, its own as the team knows it: :attr:`AgentView.own_seen`),
and announces its round and recipients with its step-k likelihood (``plan_round``,
``coordinate``); the runtime hands every teammate's announcement to the strategy before the
step (:meth:`Scheduled.hear`). Step 0's schedule every agent computes alike from the Start.
Where the agents' views of the positions differ (a limited link), each one's announcement
still says exactly what it will do, so nobody waits for a plan that is not coming; an agent
back from an outage plans its first step alone and sends nothing.

With no position known (nothing heard: :func:`agents.rounds.run_rounds` in the bound check)
the graph is complete and the rounds are the index order: agent r plans in round r against
the plans of agents 0 .. r - 1, the paper's greedy.

:class:`IndexOrder` is that index order on every step, whatever the positions (the adaptive
strategy chooses its own recipients on it).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray

from agents.interaction import colour_greedy, half_sides, interaction_graph, known_positions
from agents.strategies.base import CooperationStrategy
from agents.view import AgentView
from comms.messages import Observation, Plan
from world.footprint import max_reach

__all__ = ["GreedySequential", "IndexOrder", "Scheduled"]


class IndexOrder(CooperationStrategy):
    """Round r: agent r plans against the plans of agents 0 .. r - 1 (every step M rounds)."""

    def round_cap(self, n_agents: int) -> int:
        return max(n_agents, 1)

    def plans_in_round(self, agent: int, n_agents: int, rnd: int) -> bool:
        return agent == rnd

    def visible(self, agent: int, step: int, rnd: int, plans: dict[int, Plan]) -> list[Plan]:
        return [plans[a] for a in sorted(plans) if a < agent and plans[a].step <= step]

    def done(self, n_agents: int, rnd: int, changed: bool) -> bool:
        return rnd >= n_agents - 1


class Scheduled(CooperationStrategy):
    """Rounds from a per-step schedule: each agent's round and the teammates its plan goes
    to, from the step's interaction graph (module docstring); :meth:`assign` says how the
    graph gives the rounds."""

    def __init__(self, coupling: str = "bound", max_rounds: int = 4,
                 change_tol: float = 1e-3) -> None:
        super().__init__(coupling, max_rounds, change_tol)
        self.rounds: dict[int, int] | None = None        # this step: agent -> its round
        self.to: dict[int, tuple[int, ...]] = {}         # this step: agent -> its recipients
        self.heard: Mapping[int, tuple[tuple[int, ...] | None, int | None]] = {}
        self.next: tuple[int, int, tuple[int, ...]] | None = None   # (step, round, to)
        self._reach: NDArray | None = None

    # --- the schedule ----------------------------------------------------------------------
    def assign(self, adj: NDArray, step: int, seed: int) -> NDArray[np.int64]:
        """The round (M,) of every agent at ``step`` from the adjacency (M, M)."""
        return colour_greedy(adj)

    def team_schedule(self, view: AgentView, step: int
                      ) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
        """Every agent's round (M,) and the adjacency (M, M) of the decision at ``step``, from
        the positions this agent knows (:func:`agents.interaction.half_sides` with each
        agent's own airspeed and footprint reach)."""
        sc, m = view.scenario, view.n_agents
        seen = dict(view.last_seen)
        if view.own_seen is not None:
            seen[view.id] = view.own_seen
        xy, since = known_positions(m, seen)
        if self._reach is None:
            self._reach = np.array([max_reach(sc.platform(a), sc.world.gravity)
                                    for a in range(m)])
        speeds = np.array([sc.platform(a).speed for a in range(m)])
        half = half_sides(since, step, view.planner.steps, sc.world.dt, speeds, self._reach)
        adj = interaction_graph(xy, half)
        return self.assign(adj, step, sc.seed), adj

    def _complete(self, n_agents: int) -> None:
        """Nothing known: the complete graph's schedule, the index order."""
        rounds = self.assign(~np.eye(n_agents, dtype=bool), 0, 0)
        self.rounds = {a: int(r) for a, r in enumerate(rounds)}
        self.to = {a: tuple(b for b in range(n_agents) if b != a) for a in range(n_agents)}

    def hear(self, step: int,
             heard: Mapping[int, tuple[tuple[int, ...] | None, int | None]]) -> None:
        """What each teammate announced, with its likelihood of step ``step - 1``, about its
        plans of ``step``: agent -> (its recipients, its round) (called before the step)."""
        self.heard = heard

    def begin_step(self, view: AgentView) -> dict:
        k, me = view.step, view.id
        if k == 0:
            # everyone computes the same schedule from the world's Start
            rounds, adj = self.team_schedule(view, 0)
            self.rounds = {a: int(r) for a, r in enumerate(rounds)}
            self.to = {a: tuple(np.flatnonzero(adj[a]).tolist()) for a in range(len(rounds))}
        elif self.next is not None and self.next[0] == k:
            self.rounds = {a: r for a, (_, r) in self.heard.items() if r is not None}
            self.to = {a: to for a, (to, r) in self.heard.items()
                       if r is not None and to is not None}
            # not to a teammate that announced nothing for this step (back from an outage
            # now, or down): it has no schedule, so waits for no plan
            self.rounds[me] = self.next[1]
            self.to[me] = tuple(a for a in self.next[2] if a in self.heard)
        else:
            # back from an outage: nothing announced for this step, so it plans alone
            self.rounds, self.to = {me: 0}, {me: ()}
        return {}

    def announce(self, view: AgentView, obs: Observation) -> tuple[int, ...]:
        rounds, adj = self.team_schedule(view, obs.step + 1)
        self.next = (obs.step + 1, int(rounds[view.id]),
                     tuple(np.flatnonzero(adj[view.id]).tolist()))
        return self.next[2]

    def announced_round(self) -> int | None:
        return None if self.next is None else self.next[1]

    # --- rounds ----------------------------------------------------------------------------
    def round_cap(self, n_agents: int) -> int:
        return max(n_agents, 1)

    def plans_in_round(self, agent: int, n_agents: int, rnd: int) -> bool:
        if self.rounds is None:
            self._complete(n_agents)
        return self.rounds.get(agent) == rnd

    def visible(self, agent: int, step: int, rnd: int, plans: dict[int, Plan]) -> list[Plan]:
        if self.rounds is None:
            self._complete(max([agent, *plans]) + 1)
        mine = self.rounds.get(agent, 0)
        return [plans[a] for a in sorted(plans)
                if self.rounds.get(a, mine) < mine and agent in self.to.get(a, ())
                and plans[a].step <= step]

    def done(self, n_agents: int, rnd: int, changed: bool) -> bool:
        if self.rounds is None:
            self._complete(n_agents)
        return rnd >= max(self.rounds.values(), default=0)

    # --- messages --------------------------------------------------------------------------
    def recipients(self, view: AgentView) -> tuple[int, ...]:
        if self.rounds is None:
            self._complete(view.n_agents)
        return self.to.get(view.id, ())

    def sends_to(self, src, receiver, n_agents, announced, fresh) -> bool:
        if self.rounds is None:
            self._complete(n_agents)
        return receiver in self.to.get(src, ())


class GreedySequential(Scheduled):
    """Greedy cooperation in rounds of the interaction graph's colours (module docstring)."""

    name = "greedy"
