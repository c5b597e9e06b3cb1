"""The contract of a cooperation strategy.

A strategy decides everything that differs between ways of cooperating; the agent core
(:mod:`agents.core`) and its runtime (:mod:`agents.runtime`) only ask it, and it sees an
agent only as a frozen :class:`agents.view.AgentView`, never the core:

- **rounds**: how many plan rounds a step can hold (:meth:`~CooperationStrategy.round_cap`),
  who plans in round r (:meth:`~CooperationStrategy.plans_in_round`), against which of the
  plans an agent holds (:meth:`~CooperationStrategy.visible`), and when planning is over
  (:meth:`~CooperationStrategy.done`); :mod:`agents.rounds` plays them;
- **the decision**: a turn-rate policy to fly as it is, or None to optimise the agent's
  expected-entropy objective with the strategy's coupling (:meth:`~CooperationStrategy.policy`;
  a :class:`Baseline` flies its policy), and whether the agent can start its decision before
  its round (:meth:`~CooperationStrategy.plans_ahead`);
- **messages**: who gets an agent's plan (:meth:`~CooperationStrategy.recipients`), whether a
  teammate's plan is to be waited for (:meth:`~CooperationStrategy.sends_to`), and what an
  agent announces with its likelihood (:meth:`~CooperationStrategy.announce`,
  :meth:`~CooperationStrategy.announced_round`) and hears from the others'
  (:meth:`~CooperationStrategy.hear`);
- **the log**: what it adds to an agent's step record (:meth:`~CooperationStrategy.begin_step`,
  :meth:`~CooperationStrategy.record`).

An agent sees only the messages it was sent, so the same strategy runs unchanged whether the
agents share a process or talk over a network. Every agent has its own strategy object, which
may keep state (e.g. the adaptive strategy's recipients).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from agents.view import AgentView
from comms.messages import Observation, Plan

__all__ = ["Baseline", "CooperationStrategy", "Solo"]


class CooperationStrategy(ABC):
    """Who plans in which round, against which plans, what each one decides and tells."""

    name: ClassVar[str] = ""

    def __init__(self, coupling: str = "bound", max_rounds: int = 4,
                 change_tol: float = 1e-3) -> None:
        self.coupling = coupling        # how the agent's cost accounts for the others
        self.max_rounds = max_rounds    # planner.max_rounds: the round limit, where it has one
        self.change_tol = change_tol    # a plan that moves less has not moved [rad/s]

    # --- rounds ----------------------------------------------------------------------------
    @abstractmethod
    def round_cap(self, n_agents: int) -> int:
        """R, the most plan rounds a step can hold (spaces the rounds in simulated time)."""

    @abstractmethod
    def plans_in_round(self, agent: int, n_agents: int, rnd: int) -> bool:
        """Does ``agent`` (re)plan in round ``rnd``?"""

    @abstractmethod
    def visible(self, agent: int, step: int, rnd: int, plans: dict[int, Plan]) -> list[Plan]:
        """The teammates' plans ``agent`` plans against (from the latest it holds)."""

    @abstractmethod
    def done(self, n_agents: int, rnd: int, changed: bool) -> bool:
        """Is planning over after round ``rnd``? ``changed``: did any plan move this round."""

    def first_round(self, agent: int, n_agents: int) -> int | None:
        """The first round ``agent`` plans in (None: it never does)."""
        return next((r for r in range(self.round_cap(n_agents))
                     if self.plans_in_round(agent, n_agents, r)), None)

    def moved(self, old: NDArray | None, new: NDArray) -> bool:
        """Did a plan move by more than the tolerance (or appear)?"""
        return old is None or bool(np.max(np.abs(np.asarray(old) - new)) > self.change_tol)

    # --- the decision ----------------------------------------------------------------------
    def policy(self, view: AgentView) -> NDArray | None:
        """The turn rates (T,) [rad/s] the agent flies as they are, or None (the default) to
        optimise its objective with this strategy's coupling against the visible plans
        (:class:`agents.decision.Decider`)."""
        return None

    def plans_ahead(self, view: AgentView) -> bool:
        """May the agent open its decision before its round, while it waits for the plans it
        needs? Yes when it plans in a later round only and its individual costs do not
        depend on those plans (any coupling but ``joint``)."""
        first = self.first_round(view.id, view.n_agents)
        return first is not None and first > 0 and self.coupling != "joint"

    # --- messages --------------------------------------------------------------------------
    def recipients(self, view: AgentView) -> tuple[int, ...]:
        """The teammates the agent's plan of this step goes to (every one by default)."""
        return tuple(a for a in range(view.n_agents) if a != view.id)

    def sends_to(self, src: int, receiver: int, n_agents: int,
                 announced: tuple[int, ...] | None, fresh: bool) -> bool:
        """Does ``src`` send its plans of a step to ``receiver`` (so that ``receiver`` waits
        for them)? ``announced``: what ``src`` announced for that step with its last
        likelihood (None: nothing heard); ``fresh``: the step is src's first (step 0 or
        its rejoin after an outage)."""
        return True

    def announce(self, view: AgentView, obs: Observation) -> tuple[int, ...] | None:
        """What the agent tells the team with its likelihood of step k about its plans of
        step k + 1 (``Likelihood.coordinate``: their recipients), or None."""
        return None

    def announced_round(self) -> int | None:
        """The plan round the agent announced with :meth:`announce` for step k + 1
        (``Likelihood.plan_round``), or None."""
        return None

    def hear(self, step: int,  # noqa: B027 - optional hook: most strategies hear nothing
             heard: Mapping[int, tuple[tuple[int, ...] | None, int | None]]) -> None:
        """Told, before step ``step``, what each teammate announced for it with its
        likelihood of the step before: agent -> (recipients, plan round)."""

    def outgoing(self, view: AgentView, plan: Plan, context) -> Plan:
        """The message the agent sends for its ``plan`` of this round, given its decision's
        ``context`` (:class:`agents.decision.DecisionContext`, None for a policy or a flight
        back into the area): the plan itself by default; Dec-MCTS sends an Intent."""
        return plan

    # --- the log ---------------------------------------------------------------------------
    def begin_step(self, view: AgentView) -> dict:
        """Fields this strategy adds to the agent's step record at the start of a step."""
        return {}

    def record(self, view: AgentView) -> dict:
        """Fields this strategy adds to the agent's step record at its end."""
        return {}


class Solo(CooperationStrategy):
    """An agent that plans alone: one round, against nobody, and no plans sent."""

    def round_cap(self, n_agents: int) -> int:
        return 1

    def plans_in_round(self, agent: int, n_agents: int, rnd: int) -> bool:
        return rnd == 0

    def visible(self, agent: int, step: int, rnd: int, plans: dict[int, Plan]) -> list[Plan]:
        return []

    def done(self, n_agents: int, rnd: int, changed: bool) -> bool:
        return True

    def recipients(self, view: AgentView) -> tuple[int, ...]:
        return ()

    def sends_to(self, src, receiver, n_agents, announced, fresh) -> bool:
        return False


class Baseline(Solo):
    """A solo policy flown as it is: no expected entropy is evaluated (pursuit, lawnmower)."""

    @abstractmethod
    def policy(self, view: AgentView) -> NDArray:
        """The turn rates (T,) [rad/s] the agent flies from its pose."""

    def plans_ahead(self, view: AgentView) -> bool:
        return False
