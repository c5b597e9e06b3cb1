"""The agent core: one agent's parts, wired, driven by messages.

The parts: a filter (:class:`agents.filter.GridFilter`) behind out-of-sequence fusion of the
team's likelihoods (:mod:`agents.fusion`), a planner (:mod:`agents.planner`: models, costs,
optimiser), a decision component (:class:`agents.decision.Decider`) and a cooperation strategy
(:mod:`agents.strategies`). The strategy and the decision see a frozen
:class:`agents.view.AgentView`, never the core. The core never reaches into another agent:
what it knows of the team arrives as messages through :meth:`AgentCore.receive`, and what
it tells the team leaves as the messages its methods return. A runner calls, for step k:

1. ``begin_step(k, pose)``, ``prepare(k)`` (work ahead, optional);
2. in each plan round r the round protocol (:mod:`agents.rounds`) names it for,
   ``plan_round(k, r)`` -> the Plan to send; ``receive`` of the teammates' plans;
3. ``control(k)`` -> the Control for the world, and ``account(k)`` -> the predicted costs;
4. ``observe(obs)`` -> the Likelihood to send to the team; ``receive`` of the teammates';
5. ``finish_step(k)`` -> this step's log record; the belief is then predicted to k + 1.
"""

from __future__ import annotations

import math
import time

import numpy as np
from numpy.typing import NDArray

from agents.decision import Decider
from agents.filter import GridFilter, filter_motion
from agents.fusion import MessageMeasurements, OutOfSequenceFusion
from agents.planner import RecedingHorizonPlanner
from agents.strategies.base import CooperationStrategy
from agents.view import AgentView
from comms.messages import Control, Likelihood, Observation, Plan, SensorSpec
from world.scenario import Scenario
from world.target import initial_belief

__all__ = ["AgentCore"]


class AgentCore:
    """Agent j of a team of M: its filter, planner, decision and strategy, wired."""

    def __init__(self, agent: int, scenario: Scenario, strategy: CooperationStrategy,
                 spec: SensorSpec, sensor, rng: np.random.Generator,
                 predictions: bool = True) -> None:
        self.id, self.scenario, self.strategy, self.spec, self.rng = (agent, scenario,
                                                                     strategy, spec, rng)
        self.planner = RecedingHorizonPlanner.from_scenario(scenario, sensor=sensor, spec=spec,
                                                            agent=agent)
        self.grid = self.planner.grid
        self.filter = GridFilter(self.grid, filter_motion(scenario),
                                 initial_belief(scenario.target, self.grid.xs, self.grid.ys))
        self.fusion = OutOfSequenceFusion(self.filter, scenario.comms.oosm_window,
                                          MessageMeasurements({spec: sensor}))
        self.decider = Decider(self.planner, rng)
        self.predictions_enabled = predictions
        self.pose: NDArray | None = None
        self.step = 0
        self.plans: dict[int, Plan] = {}           # the latest plan held from each teammate
        self.own_plan: Plan | None = None
        # each teammate's freshest position (step, x, y): from the Start, then its likelihoods
        self.last_seen: dict[int, tuple[int, float, float]] = {}
        self.own_seen: tuple[int, float, float] | None = None    # what the team knows of it
        self.rejected = 0
        self.belief_observer = None   # optional callable(agent, step, posterior (ny, nx))
        self.keep_posterior = False   # keep this step's posterior in ``posterior`` (telemetry)
        self.posterior = None
        self._moved = True
        self._log: dict = {}
        self._timing: dict = {}

    @property
    def late_fused(self) -> int:
        return self.fusion.late_fused

    @property
    def too_old(self) -> int:
        return self.fusion.too_old

    def view(self) -> AgentView:
        """What this agent knows now, frozen (for its strategy and its decision)."""
        return AgentView(self.id, self.scenario, self.step, self.pose, self.filter.belief,
                         self.own_plan, dict(self.plans), dict(self.last_seen), self.planner,
                         self.own_seen)

    # --- the step ------------------------------------------------------------------------------
    def begin_step(self, step: int, pose: NDArray) -> None:
        """Start step k at pose s_k with the belief predicted to k."""
        # the team knows this agent's pose of the step before (its last likelihood); on its
        # first step (step 0, or back from an outage) its pose now
        seen = self.pose if self.pose is not None else pose
        self.own_seen = (step - 1 if self.pose is not None else step,
                         float(seen[0]), float(seen[1]))
        self.step, self.pose = step, np.asarray(pose, dtype=float)
        self._log = {"agent": self.id, "rounds": 0, "evaluations": 0}
        self._timing = {"agent": self.id, "plan_s": 0.0, "plan_cpu_s": 0.0, "predict_s": 0.0}
        self._log.update(self.strategy.begin_step(self.view()))

    def prepare(self, step: int) -> bool:
        """Open this step's decision ahead of its round where the strategy allows it
        (:meth:`agents.decision.Decider.prepare`); True if there is work for :meth:`idle`."""
        view = self.view()
        return self.decider.prepare(view, self.strategy.plans_ahead(view))

    def idle(self) -> bool:
        """One batch of the work opened by :meth:`prepare`; False when there is no more."""
        return self.decider.idle()

    def plan_round(self, step: int, rnd: int) -> Plan:
        """Plan in round ``rnd`` (one the round protocol names this agent for): the
        strategy's policy flown as it is, or the decision against the teammates' plans it
        shows; returns the Plan to send."""
        view = self.view()
        visible = self.strategy.visible(self.id, step, rnd, self.plans)
        policy = self.strategy.policy(view)
        decision = (self.planner.follow(self.pose, policy) if policy is not None
                    else self.decider.decide(view, self.strategy.coupling, visible))
        if decision.returning:
            self._log["returning"] = True
        if decision.ahead is not None:
            self._timing["ahead_evaluations"] = decision.ahead
        self._moved = self.strategy.moved(
            view.previous if view.replanning else None, decision.controls)
        self.own_plan = Plan(step=step, agent=self.id, round=rnd, controls=decision.controls,
                             poses=decision.poses, corners=decision.corners,
                             individual_cost=decision.individual_cost, sensor=self.spec,
                             moved=self._moved)
        if policy is None:
            self.own_plan = self.strategy.outgoing(view, self.own_plan, self.decider.context)
            self._moved = self.own_plan.moved
        self._log["rounds"] += 1
        self._log["evaluations"] += decision.evaluations
        self._log["objective"] = (decision.objective if math.isfinite(decision.objective)
                                  else None)
        self._timing["plan_s"] += decision.seconds
        self._timing["plan_cpu_s"] += decision.cpu_seconds
        return self.own_plan

    def moved_last_round(self) -> bool:
        """Did this agent's plan move in the round it last planned?"""
        return self._moved

    def receive(self, msg) -> None:
        """Take a teammate's message. Unknown or malformed ones are counted and dropped."""
        if isinstance(msg, Plan):
            held = self.plans.get(msg.agent)
            if msg.agent != self.id and (held is None
                                         or (msg.step, msg.round) >= (held.step, held.round)):
                self.plans[msg.agent] = msg
        elif isinstance(msg, Likelihood):
            seen = self.last_seen.get(msg.agent)
            if msg.agent != self.id and (seen is None or msg.step > seen[0]):
                self.last_seen[msg.agent] = (msg.step, float(msg.pose[0]), float(msg.pose[1]))
            self.fusion.hold(msg, self.step)
        else:
            self.rejected += 1

    def control(self, step: int) -> Control:
        """The turn rate to apply now: the first of the current plan."""
        if self.own_plan is None:
            raise RuntimeError(f"agent {self.id} has no plan at step {step}")
        return Control(step=step, agent=self.id, u=float(self.own_plan.controls[0]))

    def account(self, step: int) -> dict | None:
        """The team cost this agent predicts for the final plans of this step (Fig. 6-8)."""
        if not self.predictions_enabled or self.own_plan is None:
            return None
        t0 = time.perf_counter()
        others = [p for _, p in sorted(self.plans.items())]
        pred = self.planner.predictions(self.filter.belief, self.pose, step,
                                        self.own_plan.controls, others, self.rng)
        self._log["predicted"] = pred
        self._timing["predict_s"] = time.perf_counter() - t0
        return pred

    def observe(self, obs: Observation) -> Likelihood:
        """Own observation of step k -> the Likelihood message for the team (kept too)."""
        to = self.strategy.announce(self.view(), obs)
        lik = Likelihood(step=obs.step, agent=self.id, pose=obs.pose, roll=obs.roll, z=obs.z,
                         sensor=self.spec, coordinate=to,
                         plan_round=self.strategy.announced_round())
        self.fusion.hold(lik, obs.step)
        return lik

    def restore(self, belief: NDArray) -> None:
        """A restarted agent takes its donor's belief, predicted to the rejoin step (ny, nx)
        (world/faults.py): it goes on from what the team knew, not from its prior."""
        belief = np.asarray(belief, dtype=float)
        if belief.shape != self.filter.belief.shape:
            raise ValueError(f"agent {self.id}: a belief of shape {belief.shape} for a grid of "
                             f"{self.filter.belief.shape}")
        self.filter.belief = belief / belief.sum()

    def know_start(self, poses: NDArray) -> None:
        """The world's Start gives every UAV's start pose (M, 3): where teammates are at
        step 0, before any of their likelihoods arrive."""
        for a, pose in enumerate(np.asarray(poses, dtype=float)):
            if a != self.id:
                self.last_seen.setdefault(a, (0, float(pose[0]), float(pose[1])))

    def finish_step(self, step: int) -> dict:
        """Fuse step k's likelihoods, and late ones by re-filtering (:mod:`agents.fusion`,
        Eq. 27, 29); log; predict to k + 1 (Eq. 28). Returns this step's deterministic log
        record (timings apart, in :attr:`timing`)."""
        held, collapsed = self.fusion.fuse(step)
        f = self.filter
        rec = {**self._log, "step": step, "entropy": float(f.entropy()),
               "mean": f.mean().tolist(), "cov": f.covariance().tolist(),
               "map": f.map_cell()[1].tolist(),
               "control": float(self.own_plan.controls[0]) if self.own_plan else None,
               "plan": self.own_plan.controls.tolist() if self.own_plan else None,
               "fused": sorted(held), "late_fused": self.late_fused, "too_old": self.too_old,
               "collapsed": collapsed,
               "detected": [a for a in sorted(held) if not np.isnan(held[a].z)]}
        rec.update(self.strategy.record(self.view()))
        self.timing = dict(self._timing)
        if self.belief_observer is not None:
            self.belief_observer(self.id, step, f.belief)
        self.posterior = f.belief.copy() if self.keep_posterior else None
        f.predict()
        return rec
