"""What an agent knows when it decides, frozen: the one thing strategies and decisions see.

The core (:mod:`agents.core`) builds an :class:`AgentView` at each point where a strategy or
the decision is asked something; neither ever holds the core itself. The arrays are the
core's own (beliefs are replaced, never changed in place), so a view costs no copies.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from comms.messages import Plan
from world.scenario import Scenario

__all__ = ["AgentView", "Planner"]


class Planner(Protocol):
    """The parts of an agent's planner (:class:`agents.planner.RecedingHorizonPlanner`)
    that strategies and decisions use."""

    steps: int                     # T = N + 1 turn rates per plan
    params: Any                    # world.scenario.PlannerParams
    uav: Any                       # world.scenario.UAVParams of the agent's own platform
    kernel: NDArray                # the motion model's kernel (Eq. 28)
    road: Any                      # street weights, or None

    def prior(self, belief: NDArray) -> Any: ...

    def predict(self, belief: NDArray) -> NDArray: ...

    def track(self, pose: NDArray, controls: NDArray) -> Any: ...

    def candidates(self, pose: NDArray, belief: NDArray, previous: NDArray | None) -> NDArray: ...

    def horizon_reach(self, prior: Any, track: Any, claim: NDArray) -> NDArray: ...

    def proportional_seed(self, pose: NDArray, belief: NDArray) -> NDArray: ...

    def return_seed(self, pose: NDArray, belief: NDArray) -> NDArray: ...

    def inside_area(self, pose: NDArray) -> bool: ...

    def begin(self, belief: NDArray, pose: NDArray, rng: np.random.Generator,
              previous: NDArray | None = None, start: NDArray | None = None,
              keep: NDArray | None = None, reuse: Any = None) -> Any: ...

    def plan(self, belief: NDArray, pose: NDArray, step: int, coupling: str,
             plans: list[Plan], rng: np.random.Generator, previous: NDArray | None = None,
             start: NDArray | None = None, refine: bool = True, keep: NDArray | None = None,
             context: Any = None) -> Any: ...

    def follow(self, pose: NDArray, controls: NDArray) -> Any: ...


@dataclass(frozen=True, slots=True)
class AgentView:
    """Agent ``id``'s knowledge at step ``step``.

    pose : (3,) its pose s_k [m, m, rad] (None before its first step). belief : (ny, nx) its
    belief predicted to step k. own_plan : its latest plan (None before its first).
    plans : the latest plan held from each teammate (agent -> Plan). last_seen : each
    teammate's freshest known position, agent -> (step, x [m], y [m]), from the world's
    Start and then its likelihoods. planner : its planner's parts (models, candidates, costs).
    own_seen : its own position as the team knows it, (step, x [m], y [m]): its start at
    step 0, then its pose of the step before (what its last likelihood told the team).
    """

    id: int
    scenario: Scenario
    step: int
    pose: NDArray | None
    belief: NDArray
    own_plan: Plan | None
    plans: Mapping[int, Plan]
    last_seen: Mapping[int, tuple[int, float, float]]
    planner: Planner
    own_seen: tuple[int, float, float] | None = None

    @property
    def n_agents(self) -> int:
        """M, the team's size."""
        return self.scenario.team.agents

    @property
    def previous(self) -> NDArray | None:
        """The controls (T,) [rad/s] of the agent's latest plan, or None."""
        return None if self.own_plan is None else self.own_plan.controls

    @property
    def replanning(self) -> bool:
        """Has the agent planned this step already (a later plan round)?"""
        return self.own_plan is not None and self.own_plan.step == self.step
