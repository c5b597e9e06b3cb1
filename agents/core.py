"""The agent core: one agent's filter, planner and cooperation strategy, driven by messages.

The core never reaches into another agent: everything it knows of the team arrives as
messages (:mod:`comms.messages`) through :meth:`AgentCore.receive`, and everything it tells
the team leaves as the messages its methods return. A runner (in-process or a process shell
around a transport) calls, for each step k:

1. ``begin_step(k, pose)``;
2. for each plan round r while the strategy goes on: ``plan_round(k, r)`` -> a Plan to send
   (or None), then ``receive`` of the teammates' plans of that round;
3. ``control(k)`` -> the Control for the world, and ``account(k)`` -> the predicted costs;
4. ``observe(obs)`` -> the Likelihood to send to the team; ``receive`` of the teammates';
5. ``finish_step(k)`` -> this step's log record; the belief is then predicted to k + 1.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
from numpy.typing import NDArray

from agents.filter import BoxLikelihood, GridFilter, cell_likelihood_box, filter_motion
from agents.planner import Decision, RecedingHorizonPlanner
from agents.strategies.base import CooperationStrategy
from comms.messages import Control, Likelihood, Observation, Plan, SensorSpec
from world.footprint import footprint_corners
from world.scenario import Scenario
from world.sensors import sensor_from_spec
from world.target import prior_belief

__all__ = ["AgentCore"]


class AgentCore:
    """Agent j of a team of M."""

    def __init__(self, agent: int, scenario: Scenario, strategy: CooperationStrategy,
                 spec: SensorSpec, sensor, rng: np.random.Generator,
                 predictions: bool = True) -> None:
        self.id = agent
        self.scenario = scenario
        self.strategy = strategy
        self.spec = spec
        self.rng = rng
        self.planner = RecedingHorizonPlanner.from_scenario(scenario, sensor=sensor, spec=spec,
                                                            agent=agent)
        self.grid = self.planner.grid
        self.filter = GridFilter(self.grid, filter_motion(scenario), self.initial_belief())
        self.predictions_enabled = predictions
        self.pose: NDArray | None = None
        self.step = 0
        self._moved = True
        self.plans: dict[int, Plan] = {}           # latest plan held from each agent
        self.own_plan: Plan | None = None
        self.likelihoods: dict[int, dict[int, Likelihood]] = {}   # step -> agent -> msg
        self.rejected = 0
        self._log: dict = {}
        self._timing: dict = {}
        # out-of-sequence fusion: for the last steps, the predicted prior and what was fused
        self.window = scenario.comms.oosm_window
        self.history: dict[int, tuple[NDArray, dict[int, Likelihood]]] = {}
        self.late_fused = 0
        self.too_old = 0
        self.belief_observer = None   # optional callable(agent, step, posterior (ny, nx))
        self._sensors: dict[SensorSpec, object] = {spec: sensor}
        self._context = None               # a decision opened ahead of its round (prepare)
        self._context_step = -1
        self._round_context = None         # this step's decision context, for a later round
        # the freshest position held of each teammate (step, x, y): from the Start, then
        # from its likelihoods (the adaptive strategy's coordination bound reads it)
        self.last_seen: dict[int, tuple[int, float, float]] = {}

    def initial_belief(self) -> NDArray:
        """The prior P(x_0) (:func:`world.target.prior_belief`): uniform (search), a Gaussian
        around the target's known start (tracking; ``target.prior = "gaussian"``, needs
        ``target.start = "fixed"``), or a search prior around a last known position
        (``lkp``, ``hypotheses``)."""
        t = self.scenario.target
        if t.prior == "uniform":
            return np.full(self.grid.shape, 1.0 / (self.grid.nx * self.grid.ny))
        return prior_belief(t, self.grid.xs, self.grid.ys)

    # --- the step ------------------------------------------------------------------------------
    def begin_step(self, step: int, pose: NDArray) -> None:
        """Start step k at pose s_k with the belief predicted to k."""
        self.step = step
        self.pose = np.asarray(pose, dtype=float)
        self._log = {"agent": self.id, "rounds": 0, "evaluations": 0}
        self._timing = {"agent": self.id, "plan_s": 0.0, "predict_s": 0.0}
        self._log.update(self.strategy.begin_step(self))

    def prepare(self, step: int) -> bool:
        """Before the plan rounds of step k: if this agent will plan in a later round only
        (greedy order) against the plans of the agents before it, open its decision now,
        so that it evaluates its individual costs while it waits (:meth:`idle`); with
        ``bound`` or ``individual`` coupling they do not depend on those plans. The
        decision, and everything drawn from the agent's generator, is the same as
        without it. Returns whether there is such work."""
        self._context = None
        if not self.strategy.plans_ahead(self) or not self.planner.inside_area(self.pose):
            return False
        previous = self.own_plan.controls if self.own_plan is not None else None
        self._context = self.planner.begin(self.filter.belief, self.pose, self.rng, previous)
        self._context_step = step
        return True

    def idle(self) -> bool:
        """One batch of the decision opened by :meth:`prepare` (evaluated ahead of time);
        False when there is nothing more to do."""
        return self._context is not None and self._context.speculate()

    def plan_round(self, step: int, rnd: int) -> Plan | None:
        """Plan in round ``rnd`` if the strategy says so (its :meth:`decide`); returns the
        Plan (the runtime sends it to the strategy's recipients), or None."""
        if not self.strategy.plans_in_round(self.id, self.scenario.team.agents, rnd):
            return None
        visible = self.strategy.visible(self.id, step, rnd, self.plans)
        decision = self.strategy.decide(self, step, rnd, visible)
        self._moved = self.strategy.moved(
            self.own_plan.controls if self.own_plan is not None and self.own_plan.step == step
            else None, decision.controls)
        plan = Plan(step=step, agent=self.id, round=rnd, controls=decision.controls,
                    poses=decision.poses, corners=decision.corners,
                    individual_cost=decision.individual_cost, sensor=self.spec,
                    moved=self._moved)
        self._log["rounds"] += 1
        self._timing["plan_s"] += decision.seconds
        self._log["evaluations"] += decision.evaluations
        self._log["objective"] = (decision.objective if math.isfinite(decision.objective)
                                  else None)
        self.own_plan = plan
        return plan

    def optimise(self, step: int, rnd: int, visible: list[Plan]) -> Decision:
        """The receding-horizon decision of round ``rnd`` against the teammates' plans
        ``visible``, with the strategy's coupling (Eq. 5-9): from the decision opened ahead
        (:meth:`prepare`) if there is one; back into the area if the UAV is outside it;
        otherwise a fresh or, in a later round of the step, a continued decision."""
        previous = self.own_plan.controls if self.own_plan is not None else None
        same_step = self.own_plan is not None and self.own_plan.step == step
        context, self._context = self._context, None
        if context is not None and (same_step or self._context_step != step):
            raise RuntimeError(f"agent {self.id}: a decision prepared for step "
                               f"{self._context_step} cannot plan step {step}, round {rnd}")
        if context is not None:
            # opened before the earlier rounds (prepare): the same decision, its individual
            # costs partly evaluated while this agent waited for the plans it needs
            decision = self.planner.plan(self.filter.belief, self.pose, step,
                                         self.strategy.coupling, visible, self.rng, previous,
                                         context=context)
            self._timing["ahead_evaluations"] = context.speculated
            self._round_context = context
        elif not self.planner.inside_area(self.pose):
            # outside the area nothing is in view over the horizon: fly back in
            back = self.planner.return_seed(self.pose, self.filter.belief)
            decision = self.planner.plan(self.filter.belief, self.pose, step, "individual", [],
                                         self.rng, start=back[None], refine=False)
            self._round_context = None
            self._log["returning"] = True
        else:
            # a later round of this step re-plans from this step's plan, as it is, with the
            # earlier round's common random numbers and individual costs; the first round
            # starts from the last step's plan (shifted by the candidate set)
            reuse = self._round_context if same_step else None
            t0 = time.perf_counter()
            context = self.planner.begin(self.filter.belief, self.pose, self.rng,
                                         None if same_step else previous,
                                         keep=previous if same_step else None, reuse=reuse)
            decision = self.planner.plan(self.filter.belief, self.pose, step,
                                         self.strategy.coupling, visible, self.rng,
                                         context=context)
            self._round_context = context
            decision = dataclasses.replace(decision, seconds=time.perf_counter() - t0)
        return decision

    def moved_last_round(self) -> bool:
        """Did this agent's plan move in the round it last planned?"""
        return self._moved

    def receive(self, msg) -> None:
        """Take a teammate's message. Unknown or malformed ones are counted and dropped."""
        if isinstance(msg, Plan):
            if msg.agent == self.id:
                return
            held = self.plans.get(msg.agent)
            if held is None or (msg.step, msg.round) >= (held.step, held.round):
                self.plans[msg.agent] = msg
        elif isinstance(msg, Likelihood):
            seen = self.last_seen.get(msg.agent)
            if msg.agent != self.id and (seen is None or msg.step > seen[0]):
                self.last_seen[msg.agent] = (msg.step, float(msg.pose[0]), float(msg.pose[1]))
            if msg.step in self.history or msg.step >= self.step:
                self.likelihoods.setdefault(msg.step, {})[msg.agent] = msg
            else:
                self.too_old += 1          # older than the re-filtering window: dropped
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
        others = [p for a, p in sorted(self.plans.items()) if a != self.id]
        pred = self.planner.predictions(self.filter.belief, self.pose, step,
                                        self.own_plan.controls, others, self.rng)
        self._log["predicted"] = pred
        self._timing["predict_s"] = time.perf_counter() - t0
        return pred

    def observe(self, obs: Observation) -> Likelihood:
        """Own observation of step k -> the Likelihood message for the team (kept too)."""
        lik = Likelihood(step=obs.step, agent=self.id, pose=obs.pose, roll=obs.roll, z=obs.z,
                         sensor=self.spec, coordinate=self.strategy.announce(self, obs))
        self.likelihoods.setdefault(obs.step, {})[self.id] = lik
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

    def likelihood_on_grid(self, msg: Likelihood) -> BoxLikelihood:
        """Rebuild ``P(z | x)`` on this agent's grid from a likelihood message, averaged over
        each cell, on the cells its footprint touches (Eq. 29,
        :func:`agents.filter.cell_likelihood_box`)."""
        sensor = self._sensors.get(msg.sensor)
        if sensor is None:
            sensor = self._sensors[msg.sensor] = sensor_from_spec(msg.sensor)
        corners = footprint_corners(msg.pose, msg.roll, msg.sensor.altitude, msg.sensor.fov)
        return cell_likelihood_box(sensor, msg.z, msg.pose, corners, self.grid)

    def finish_step(self, step: int) -> dict:
        """Fuse every likelihood held for step k (Eq. 27, 29), and any that arrived late for
        an earlier step within the window by re-filtering from that step; log; predict to
        k + 1 (Eq. 28). Returns this step's deterministic log record (timings apart, in
        :attr:`timing`)."""
        late = sorted(s for s in self.likelihoods if s < step)
        collapsed = False
        if late:
            first = late[0]
            belief = self.history[first][0]
            for s in range(first, step):
                prior, fused = self.history[s]
                new = self.likelihoods.pop(s, {})
                self.late_fused += len(new)
                fused = {**fused, **new}
                self.history[s] = (belief, fused)
                self.filter.belief = belief
                collapsed |= self.filter.update_boxes(
                    [self.likelihood_on_grid(fused[a]) for a in sorted(fused)])
                self.filter.predict()
                belief = self.filter.belief
        prior = self.filter.belief
        held = self.likelihoods.pop(step, {})
        collapsed |= self.filter.update_boxes(
            [self.likelihood_on_grid(held[a]) for a in sorted(held)])
        if self.window > 0:
            self.history[step] = (prior, dict(held))
            for s in [s for s in self.history if s <= step - self.window]:
                del self.history[s]
        mean = self.filter.mean()
        cov = self.filter.covariance()
        _, map_xy = self.filter.map_cell()
        rec = dict(self._log)
        rec.update({
            "step": step,
            "entropy": float(self.filter.entropy()),
            "mean": mean.tolist(),
            "cov": cov.tolist(),
            "map": map_xy.tolist(),
            "control": float(self.own_plan.controls[0]) if self.own_plan else None,
            "plan": self.own_plan.controls.tolist() if self.own_plan else None,
            "fused": sorted(held),
            "late_fused": self.late_fused,
            "too_old": self.too_old,
            "collapsed": collapsed,
            "detected": [a for a in sorted(held) if not np.isnan(held[a].z)],
        })
        rec.update(self.strategy.record(self))
        self.timing = dict(self._timing)
        if self.belief_observer is not None:
            self.belief_observer(self.id, step, self.filter.belief)
        self.filter.predict()
        return rec
