"""Adaptive cooperation (the paper's outlook): coordinate with a teammate only while the two
can be coupled at all.

Agents plan in index order (the paper's greedy sequential cooperation,
:class:`agents.strategies.greedy.IndexOrder`), but agent j sends its plan
to a later agent i only when the bound on their coupling over the horizon exceeds
``planner.coordination_threshold``; otherwise i plans as if j were not there, and j's plan
costs no bytes. The bound is the most informative one (Eq. 21-23) with i taken as the
perfect sensor on *everything it could see* over the horizon: the square around i's freshest
known position that holds every footprint i can reach by then. A perfect sensor on a larger
region is more informative (its report on the smaller region is a function of its report on
the larger), so this bounds the coupling whatever i plans; below the threshold, ignoring it
costs the pair at most the threshold (for two agents the loss of ignoring the coupling
cannot exceed the coupling). :meth:`AdaptiveCooperation.coordination_set` computes it.

Which plans go where must be known to the receiver before the round (so that it waits for
exactly the plans sent to it): agent j decides the recipients of its step k + 1 plans when it
observes at step k and announces them in its step-k Likelihood (``coordinate``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from agents.bound import coupling_weights, reachable_bound
from agents.strategies.greedy import IndexOrder
from agents.view import AgentView
from comms.messages import Plan
from world.footprint import max_reach

__all__ = ["AdaptiveCooperation"]


class AdaptiveCooperation(IndexOrder):
    """Greedy order; plans go only to the later agents the sender is coupled with."""

    name = "adaptive"

    def __init__(self, coupling: str = "bound", max_rounds: int = 4,
                 change_tol: float = 1e-3) -> None:
        super().__init__(coupling, max_rounds, change_tol)
        self.to: tuple[int, ...] | None = None     # this step's recipients (None: step 0)
        self.next_to: tuple[int, ...] | None = None   # decided and announced a step ahead
        self.bounds: dict[int, float] = {}         # teammate -> its coupling bound [nats]
        self._reach: dict[int, float] = {}         # teammate -> its footprint's reach [m]

    @staticmethod
    def default_recipients(agent: int, n_agents: int) -> tuple[int, ...]:
        """Before anything is known (step 0, or a rejoin), an agent sends its plans to every
        later agent (the ones that plan after it)."""
        return tuple(range(agent + 1, n_agents))

    def visible(self, agent: int, step: int, rnd: int, plans: dict[int, Plan]) -> list[Plan]:
        # only this step's plans: an old plan from a teammate that has since stopped
        # coordinating is not a prediction of what it will do
        return [plans[a] for a in sorted(plans) if a < agent and plans[a].step == step]

    def begin_step(self, view: AgentView) -> dict:
        if self.next_to is not None:
            self.to = self.next_to
        if self.to is None:
            self.to = self.default_recipients(view.id, view.n_agents)
        return {"coordinate": list(self.to)}

    def recipients(self, view: AgentView) -> tuple[int, ...]:
        return self.to                              # set by begin_step

    def sends_to(self, src, receiver, n_agents, announced, fresh) -> bool:
        if announced is None:
            announced = self.default_recipients(src, n_agents) if fresh else ()
        return receiver in announced

    def announce(self, view: AgentView, obs) -> tuple[int, ...]:
        self.next_to = self.coordination_set(view, obs.step, obs.next_pose)
        return self.next_to

    def record(self, view: AgentView) -> dict:
        return {"coordination_bounds": {str(a): round(b, 9)
                                        for a, b in sorted(self.bounds.items())}}

    def coordination_set(self, view: AgentView, step: int,
                         next_pose: NDArray) -> tuple[int, ...]:
        """The later teammates the agent will send its step ``step + 1`` plans to: those
        whose coupling with its plan can exceed ``planner.coordination_threshold``.

        For teammate i, last seen at (x_i, y_i) at step s (``view.last_seen``), the bound is
        :func:`agents.bound.reachable_bound` (Eq. 21-23, per-step extension) on the square
        of half-side ``V dt (step + 1 + t - s) + reach`` [m] around (x_i, y_i) (V and reach
        of i's own platform), which holds every footprint i can have at step + 1 + t, and
        this agent's sensor along its current plan shifted to step + 1 from ``next_pose``
        (3,), on the belief predicted to step + 1 without the step's observations (module
        docstring). A teammate never heard from is coordinated with. Returns the recipients
        (sorted); the bounds [nats] are kept for the log.
        """
        sc = view.scenario
        later = list(range(view.id + 1, view.n_agents))
        self.bounds = {}
        if not later or view.own_plan is None:
            return tuple(later)
        p = view.planner
        dt = sc.world.dt
        controls = view.own_plan.controls
        shifted = np.r_[controls[1:], controls[-1:]]
        track = p.track(next_pose, shifted[None])
        prior = p.prior(p.predict(view.belief))
        w = coupling_weights(p.steps, p.params.coupling_extension)
        out = []
        for i in later:
            seen = view.last_seen.get(i)
            if seen is None:
                out.append(i)
                continue
            s, x, y = seen
            mate = sc.platform(i)            # the teammate's own platform: how far it gets
            if i not in self._reach:
                self._reach[i] = max_reach(mate, sc.world.gravity)
            half = mate.speed * dt * (step + 1 + np.arange(p.steps) - s) + self._reach[i]
            self.bounds[i] = bound = reachable_bound(prior, track, np.array([x, y]), half, w)
            if bound >= p.params.coordination_threshold:
                out.append(i)
        return tuple(out)
