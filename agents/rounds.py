"""The plan rounds of one step, as a pure protocol: integers and plans in, no agent core.

In round r of step k every agent the strategy names plans against the teammates' plans it
holds from the rounds before (:meth:`RoundProtocol.visible`), waits for the plans that will
be sent to it (:meth:`RoundProtocol.waits_for`), and the rounds go on until the strategy's
``done`` or its round cap (:meth:`RoundProtocol.over`); round r happens at simulated time
``k dt + (dt / 2) r / R`` (:meth:`RoundProtocol.time`, R the cap). :func:`play_rounds` is the
one loop over the rounds: the agent runtime (over any transport, so the in-process run too)
and :func:`run_rounds` (every message delivered at once, for the bound check) both play it.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass
from typing import Protocol

from numpy.typing import NDArray

from comms.messages import Plan

__all__ = ["RoundProtocol", "RoundRules", "play_rounds", "run_rounds"]


class RoundRules(Protocol):
    """The part of a cooperation strategy (:class:`agents.strategies.base.CooperationStrategy`)
    that says how a step's rounds go."""

    def round_cap(self, n_agents: int) -> int: ...

    def plans_in_round(self, agent: int, n_agents: int, rnd: int) -> bool: ...

    def visible(self, agent: int, step: int, rnd: int, plans: dict[int, Plan]) -> list[Plan]: ...

    def done(self, n_agents: int, rnd: int, changed: bool) -> bool: ...

    def moved(self, old: NDArray | None, new: NDArray) -> bool: ...

    def sends_to(self, src: int, receiver: int, n_agents: int,
                 announced: tuple[int, ...] | None, fresh: bool) -> bool: ...


@dataclass(frozen=True)
class RoundProtocol:
    """The rounds of a team of ``n_agents`` under ``rules`` (a strategy)."""

    rules: RoundRules
    n_agents: int

    @property
    def cap(self) -> int:
        """R, the most rounds a step can hold."""
        return self.rules.round_cap(self.n_agents)

    def planners(self, rnd: int, down: Callable[[int], bool] = lambda a: False) -> list[int]:
        """The agents that plan in round ``rnd`` (those not ``down``), in index order."""
        return [a for a in range(self.n_agents)
                if not down(a) and self.rules.plans_in_round(a, self.n_agents, rnd)]

    def visible(self, agent: int, step: int, rnd: int,
                plans: Mapping[int, Plan]) -> list[Plan]:
        """The plans ``agent`` plans against in round ``rnd``, of the latest held from each
        teammate (its own left out)."""
        return self.rules.visible(agent, step, rnd,
                                  {b: p for b, p in plans.items() if b != agent})

    def waits_for(self, agent: int, planners: Collection[int],
                  sends: Callable[[int], bool]) -> list[int]:
        """The round's planners whose plans ``agent`` waits for: the teammates among
        ``planners`` that send theirs to it (``sends(src)``: the strategy's ``sends_to``
        with what src announced)."""
        return [a for a in planners if a != agent and sends(a)]

    def over(self, rnd: int, changed: bool) -> bool:
        """Is planning over after round ``rnd`` (``changed``: did any plan move in it)?"""
        return self.rules.done(self.n_agents, rnd, changed) or rnd + 1 >= self.cap

    def time(self, t0: float, dt: float, rnd: int) -> float:
        """The simulated time [s] of round ``rnd`` of the step that starts at ``t0``."""
        return t0 + 0.5 * dt * rnd / self.cap


def play_rounds(protocol: RoundProtocol, play: Callable[[int], bool]) -> int:
    """Play a step's rounds: ``play(rnd)`` plays round ``rnd`` (plans, sends, gathers) and
    says whether any plan moved in it; returns how many rounds were played."""
    rnd = 0
    while True:
        if protocol.over(rnd, play(rnd)):
            return rnd + 1
        rnd += 1


def run_rounds(strategy: RoundRules, n_agents: int, step: int,
               plan: Callable[[int, int, list[Plan]], Plan],
               held: dict[int, Plan] | None = None) -> dict[int, Plan]:
    """Play one step's rounds in one process, every message delivered at once.

    ``plan(agent, rnd, visible)`` makes an agent's Plan of a round; ``held``: the plans the
    agents hold when the step starts (e.g. the previous step's). Returns every agent's final
    plan (agent -> Plan; only the agents that planned).
    """
    protocol = RoundProtocol(strategy, n_agents)
    plans = dict(held or {})
    final: dict[int, Plan] = {}

    def play(rnd: int) -> bool:
        new = {a: plan(a, rnd, protocol.visible(a, step, rnd, plans))
               for a in protocol.planners(rnd)}
        changed = any(strategy.moved(final[a].controls if a in final else None, p.controls)
                      for a, p in new.items())
        plans.update(new)
        final.update(new)
        return changed

    play_rounds(protocol, play)
    return final
