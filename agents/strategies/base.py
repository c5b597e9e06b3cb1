"""The contract of a cooperation strategy.

A step's planning happens in rounds 0, 1, ... Each round, the strategy says which agents
plan, and which of the plans an agent holds it may plan against; after each round it says
whether planning is over. An agent sees only the messages it was sent, so the same strategy
runs unchanged whether agents share a process or talk over a network.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from comms.messages import Plan

__all__ = ["CooperationStrategy", "make_strategy"]


class CooperationStrategy(ABC):
    """Who plans in which round, against which plans, and when a step's planning ends."""

    name: str = ""
    shares_plans: bool = True   # are plans broadcast to the team?
    optimise: bool = True       # False: fly the proportional seed only (a baseline)
    adaptive: bool = False      # True: plans go only to the teammates chosen each step

    def __init__(self, coupling: str, max_rounds: int = 1, change_tol: float = 1e-3) -> None:
        self.coupling = coupling
        self.max_rounds = max_rounds
        self.change_tol = change_tol

    @abstractmethod
    def plans_in_round(self, agent: int, n_agents: int, rnd: int) -> bool:
        """Does ``agent`` (re)plan in round ``rnd``?"""

    @abstractmethod
    def visible(self, agent: int, step: int, rnd: int, plans: dict[int, Plan]) -> list[Plan]:
        """The teammates' plans ``agent`` plans against (from the latest it holds)."""

    @abstractmethod
    def done(self, n_agents: int, rnd: int, changed: bool) -> bool:
        """Is planning over after round ``rnd``? ``changed``: did any plan move this round."""

    def policy(self, core) -> np.ndarray:
        """A baseline's turn rates (T,) for the agent ``core`` (an AgentCore) at its pose,
        flown as they are (only strategies with ``optimise = False`` have one)."""
        raise NotImplementedError(f"strategy {self.name!r} optimises; it has no fixed policy")

    def moved(self, old: np.ndarray | None, new: np.ndarray) -> bool:
        """Did a plan move by more than the tolerance (or appear)?"""
        return old is None or bool(np.max(np.abs(np.asarray(old) - new)) > self.change_tol)


def make_strategy(name: str, coupling: str, max_rounds: int = 4,
                  change_tol: float = 1e-3) -> CooperationStrategy:
    """Build a strategy by name: ``independent``, ``greedy``, ``full``, ``adaptive`` or the
    baselines ``pursuit`` and ``lawnmower``."""
    from agents.strategies.adaptive import AdaptiveCooperation
    from agents.strategies.full import FullCooperation
    from agents.strategies.greedy import GreedySequential
    from agents.strategies.independent import Independent, Pursuit
    from agents.strategies.lawnmower import Lawnmower

    table = {"independent": Independent, "greedy": GreedySequential, "full": FullCooperation,
             "adaptive": AdaptiveCooperation, "pursuit": Pursuit, "lawnmower": Lawnmower}
    if name not in table:
        raise ValueError(f"strategy must be one of {sorted(table)}, got {name!r}")
    return table[name](coupling=coupling, max_rounds=max_rounds, change_tol=change_tol)
