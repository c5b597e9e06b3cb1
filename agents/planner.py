"""The receding-horizon planner: choose N + 1 turn rates minimising the expected entropy.

At step k an agent chooses ``u_k .. u_{k+N}`` within ``±psi_dot_max`` and applies ``u_k``
only (Eq. 3). Its objective depends on the coupling mode:

- ``individual``: ``J_q`` (Eq. 11), its own sensor alone, the others ignored;
- ``bound``: ``J_q + sum_{m != q} sum_t w_t Î_t(z^m; z^q)`` (Eq. 10 with the pairwise
  approximation Eq. 9 and the most informative bound Eq. 23 from the others' announced
  footprints; ``w_t`` from :func:`agents.bound.coupling_weights`). ``C`` and the others' ``J_m``
  do not depend on q's controls and are left out of the minimisation;
- ``joint``: the team's expected entropy with the others' planned observations simulated
  with their full sensor models in the same samples.

The cost is not convex (Fig. 3), so the optimiser evaluates a global candidate set in one
batch — constant turn rates, turn-then-straight and straight-then-turn primitives, the
previous plan shifted by a step, and the paper's seed (proportional heading-rate control
toward the most likely cell) — then refines the best by coordinate search (each turn rate
±delta, delta halving when no move helps) until the evaluation budget is spent. All
evaluations of one decision share common random numbers.

The costs are components (:mod:`agents.costs`), composed into the one objective a
decision minimises (:func:`agents.costs.compose`); the optimiser is a component too
(:class:`agents.optimiser.CoordinateSearch`); one decision's shared work (predicted prior,
common random numbers, memo of individual costs) is a :class:`agents.decision.DecisionContext`.

A UAV whose ground position is outside the area sees none of it over a horizon of a few
steps (a U-turn takes pi / psi_dot_max = 16 s), so no candidate is better than another and the
myopic optimum can keep it outside, circling beyond the edge; there it flies back instead, by
the same proportional control toward the centre of the most probable footprint-sized box
(:meth:`RecedingHorizonPlanner.return_seed`).
"""

from __future__ import annotations

import math
import time

import numpy as np
from numpy.typing import NDArray

from agents import kernels
from agents.bound import coupling_weights, horizon_bound
from agents.costs import Composition, Objective, compose
from agents.decision import Decision, DecisionContext
from agents.estimator import HorizonEstimator, StratifiedEstimator
from agents.filter import RoadWeights, filter_motion, motion_weights, predict_fast
from agents.grid import Grid
from agents.horizon import Draws, PredictedPrior, SensorTrack
from agents.mcts import MCTS
from agents.optimiser import CoordinateSearch, Optimiser, minimise
from comms.messages import Intent, Plan, SensorSpec
from world.core import make_sensor, sensor_spec
from world.footprint import footprint_corners
from world.kinematics import roll_angle, wrap_angle
from world.scenario import PlannerParams, Scenario, UAVParams, WorldParams
from world.sensors import Sensor, sensor_from_spec

__all__ = ["Decision", "RecedingHorizonPlanner", "make_optimiser"]


def make_optimiser(params: PlannerParams, umax: float, kind: str | None = None,
                   rounds: int = 1) -> Optimiser:
    """The optimiser ``planner.optimiser`` names (or ``kind``): the coordinate search
    (:class:`agents.optimiser.CoordinateSearch`) or the tree search (:class:`agents.mcts.MCTS`)
    with the ``planner.mcts_*`` fields; ``rounds``: the searches a step holds, which share
    the budget (Dec-MCTS's communication rounds)."""
    kind = params.optimiser if kind is None else kind
    if kind == "coordinate":
        return CoordinateSearch(params.budget, umax)
    if kind == "mcts":
        return MCTS(max(1, params.budget // rounds), umax, params.mcts_levels, params.mcts_hold,
                    params.mcts_exploration, params.mcts_discount, params.mcts_batch,
                    params.mcts_wall)
    raise ValueError(f"planner.optimiser must be 'coordinate' or 'mcts', got {kind!r}")


class RecedingHorizonPlanner:
    """Plans one agent's turn rates; pure computation (no messaging, no state but params
    and the predicted prior of the belief it last planned on)."""

    def __init__(self, grid: Grid, kernel: NDArray, sensor: Sensor, spec: SensorSpec,
                 uav: UAVParams, world: WorldParams, params: PlannerParams,
                 estimator: HorizonEstimator | None = None,
                 road: RoadWeights | None = None, optimiser: Optimiser | None = None,
                 extra_costs: tuple[str, ...] = ()) -> None:
        self.grid = grid
        self.kernel = np.ascontiguousarray(kernel, dtype=float)
        self.road = road if self.kernel.size > 1 else None   # street weights (Eq. 28 on streets)
        self.sensor = sensor
        self.spec = spec
        self.uav = uav
        self.fastest = uav.speed     # the team's fastest UAV [m/s]: bounds any footprint's roll
        self.world = world
        self.params = params
        self.estimator = estimator if estimator is not None else StratifiedEstimator()
        self.optimiser = (optimiser if optimiser is not None
                          else make_optimiser(params, uav.max_turn_rate))
        self.composition = Composition(params.outside_cost, tuple(extra_costs))
        self.steps = params.horizon + 1
        self._spans: dict[tuple[float, float], float] = {}
        self._prior: tuple[NDArray, PredictedPrior] | None = None

    @classmethod
    def from_scenario(cls, scenario: Scenario, params: PlannerParams | None = None,
                      kernel: NDArray | None = None, sensor: Sensor | None = None,
                      spec: SensorSpec | None = None, agent: int = 0,
                      extra_costs: tuple[str, ...] = ()) -> RecedingHorizonPlanner:
        """The planner of agent ``agent`` of ``scenario``: the one way a planner is built from
        a scenario (its grid, the motion model the filter applies, Eq. 28, on streets or not
        (:func:`agents.filter.filter_motion`), the agent's sensor and platform); ``params``,
        ``kernel`` (a free walk's), ``sensor`` and ``spec`` replace the scenario's where
        given; ``extra_costs``: registered cost terms (:func:`agents.costs.register_cost`)
        added to every objective."""
        grid = Grid.from_params(scenario.grid)
        road = None
        if kernel is None:
            kernel, road = motion_weights(filter_motion(scenario), grid)
        params = scenario.planner if params is None else params
        optimiser = None
        if scenario.team.strategy == "dec_mcts":   # Dec-MCTS grows a tree in every round
            optimiser = make_optimiser(params, scenario.platform(agent).max_turn_rate, "mcts",
                                       params.max_rounds)
        planner = cls(grid, kernel, make_sensor(scenario, agent) if sensor is None else sensor,
                      sensor_spec(scenario, agent) if spec is None else spec,
                      scenario.platform(agent), scenario.world, params, road=road,
                      optimiser=optimiser, extra_costs=extra_costs)
        planner.fastest = max(scenario.platform(j).speed for j in range(scenario.team.agents))
        return planner

    # --- models of the own UAV over the horizon -------------------------------------------------
    def track(self, pose: NDArray, controls: NDArray) -> SensorTrack:
        """Views of C candidate plans: controls (C, T) from ``pose`` (3,) -> SensorTrack.

        Observation t is taken at the pose after ``u_0 .. u_{t-1}`` (Eq. 24) with roll from
        ``u_t`` (Eq. 25) (:func:`agents.kernels.track`).
        """
        controls = kernels.as_input(np.atleast_2d(controls))
        u = self.uav
        poses, corners = kernels.track(kernels.as_input(pose), controls, u.speed,
                                       self.world.dt, u.max_turn_rate, self.world.gravity,
                                       u.altitude, u.fov)
        return SensorTrack(self.sensor, poses, corners, self.footprint_span)

    @property
    def footprint_span(self) -> float:
        """The largest extent of the footprint at any allowed roll, any heading [m]."""
        return self._span(self.uav.altitude, self.uav.fov)

    def _span(self, altitude: float, fov: float) -> float:
        """The largest extent [m] of a footprint from ``altitude`` [m] with ``fov`` [rad] at
        any heading and roll the team can fly (its fastest UAV at the turn-rate bound)."""
        if (altitude, fov) not in self._spans:  # cached: track() runs on the hot path
            roll = roll_angle(self.uav.max_turn_rate, self.fastest, self.world.gravity)
            c = footprint_corners(np.zeros(3), roll, altitude, fov)   # another sensor's spec
            self._spans[(altitude, fov)] = float(max(np.ptp(c[:, 0]), np.ptp(c[:, 1]))
                                                 * math.sqrt(2.0))
        return self._spans[(altitude, fov)]

    def prior(self, belief: NDArray) -> PredictedPrior:
        """The predicted prior of ``belief`` (ny, nx) over the horizon, built once per belief
        (the plan rounds of a step and its predictions share it; beliefs are never changed in
        place)."""
        if self._prior is None or self._prior[0] is not belief:
            self._prior = (belief, PredictedPrior.build(self.grid, belief, self.kernel,
                                                        self.steps, road=self.road))
        return self._prior[1]

    def predict(self, belief: NDArray) -> NDArray:
        """``belief`` (ny, nx) predicted one step with the filter's motion model (Eq. 28, on
        the streets when the planner has them; compiled: :func:`agents.filter.predict_fast`)."""
        return predict_fast(belief, self.kernel, self.road)

    def candidates(self, pose: NDArray, belief: NDArray,
                   previous: NDArray | None) -> NDArray:
        """The global candidate set (C, T): the paper's seed first (it wins ties, so a UAV with
        nothing in reach heads for the most likely cell), the shifted previous plan, then
        constant-turn and turn-then-straight / straight-then-turn primitives."""
        t_steps, umax = self.steps, self.uav.max_turn_rate
        cands = [self.proportional_seed(pose, belief)]
        if previous is not None and len(previous) >= 1:
            prev = np.asarray(previous, float)
            cands.append(np.resize(np.r_[prev[1:], prev[-1:]], t_steps))
        cands += [np.full(t_steps, a * umax) for a in (-1.0, -0.5, 0.0, 0.5, 1.0)]
        for a in (-umax, umax):
            for s in sorted({max(1, t_steps // 3), max(1, (2 * t_steps) // 3)}):
                if s < t_steps:
                    cands.append(np.r_[np.full(s, a), np.zeros(t_steps - s)])
                    cands.append(np.r_[np.zeros(s), np.full(t_steps - s, a)])
        out = np.clip(np.round(np.array(cands), 12), -umax, umax)
        _, first = np.unique(out, axis=0, return_index=True)
        return out[np.sort(first)]                    # unique, in the order above

    def proportional_seed(self, pose: NDArray, belief: NDArray) -> NDArray:
        """The paper's seed: ``u = gain * (bearing to the most likely cell - heading)``; among
        equally likely cells (a uniform search prior) the nearest one."""
        return self._steer(pose, belief)

    def steps_outside(self, pose: NDArray, controls: NDArray) -> NDArray[np.float64]:
        """(C,) how many of the T poses of each candidate (C, T) from ``pose`` lie outside
        the area (the UAV's ground position)."""
        return self.outside(self.track(pose, controls))

    def outside(self, track: SensorTrack) -> NDArray[np.float64]:
        """(C,) how many of the T poses of each of ``track``'s candidates lie outside the
        area (the UAV's ground position)."""
        poses = track.poses                                            # (C, T, 3)
        lo, hi = self.grid.lo, self.grid.hi
        out = ((poses[..., 0] < lo[0]) | (poses[..., 0] > hi[0])
               | (poses[..., 1] < lo[1]) | (poses[..., 1] > hi[1]))
        return out.sum(axis=1).astype(float)

    def inside_area(self, pose: NDArray) -> bool:
        """Is the UAV's ground position (pose (3,) [m]) over the area?"""
        lo, hi = self.grid.lo, self.grid.hi
        return bool(lo[0] <= pose[0] <= hi[0] and lo[1] <= pose[1] <= hi[1])

    def return_seed(self, pose: NDArray, belief: NDArray) -> NDArray:
        """Turn rates (T,) back into the area: proportional control (gain ``seed_gain``)
        toward the centre of the footprint-sized box of cells holding the most probability
        (the nearest among equals), so that a UAV outside comes back to where there is most
        to see rather than to an edge cell."""
        from scipy.ndimage import uniform_filter  # rarely needed: imported on first use

        side = 2.0 * self.uav.altitude * math.tan(0.5 * self.uav.fov)
        f = max(1, round(side / self.grid.cell))
        boxes = uniform_filter(np.asarray(belief, float), size=f, mode="constant")
        return self._steer(pose, boxes)

    def _steer(self, pose: NDArray, field_: NDArray) -> NDArray:
        """Proportional heading-rate control toward the nearest cell where ``field_``
        (ny, nx) is largest (within 1e-9 relative)."""
        pose = np.asarray(pose, dtype=float)
        tx, ty = kernels.nearest_max_cell(kernels.as_input(field_),
                                          float(pose[0]), float(pose[1]), self.grid.xs,
                                          self.grid.ys, 1e-9)
        u = self.uav
        out = np.zeros(self.steps)
        x, y, psi = float(pose[0]), float(pose[1]), float(pose[2])
        for t in range(self.steps):
            err = float(wrap_angle(math.atan2(ty - y, tx - x) - psi))
            out[t] = min(max(self.params.seed_gain * err, -u.max_turn_rate), u.max_turn_rate)
            if t + 1 < self.steps:   # the pose after this turn rate (Eq. 24)
                poses, _ = kernels.track(np.array([x, y, psi]), np.array([[out[t], 0.0]]),
                                         u.speed, self.world.dt, u.max_turn_rate,
                                         self.world.gravity, u.altitude, u.fov)
                x, y, psi = poses[0, 1]
        return out

    # --- the objective ----------------------------------------------------------------------------
    def objective(self, ctx: DecisionContext, coupling: str, plans: list[Plan] = (),
                  step: int = 0, rng: np.random.Generator | None = None) -> Objective:
        """The objective a decision on ``ctx`` minimises with ``coupling`` against the
        teammates' plans ``plans`` (aligned to ``step``) (:func:`agents.costs.compose`):
        the one that :meth:`plan` optimises, for tests, figures and predictions alike. The
        team's common random numbers are drawn from ``ctx.rng`` (with any coupling, so
        that the generator's stream does not depend on it), or from ``rng``; ValueError for
        an unknown coupling (:func:`agents.costs.compose`)."""
        others = self.teammate_views(plans, step) if coupling != "individual" else []
        team_draws = Draws.draw(ctx.rng if rng is None else rng, self.steps, ctx.k,
                                1 + len(others))
        expected = (self.teammate_distributions(plans, step)
                    if coupling == "bound" and any(isinstance(p, Intent) for p in plans)
                    else None)
        return compose(ctx, coupling, others, team_draws, expected)

    # --- the value beyond the horizon (planner.terminal = "reach") -----------------------------
    def terminal_weight(self, prior: PredictedPrior) -> float:
        """The weight [nats per unit of discounted probability] of the reach in the plan's
        value, ``kappa / (1 - gamma)``: finding the target is worth kappa, the entropy at the
        horizon's end above ``planner.terminal_entropy`` (that of a tracked target's belief),
        and a detection s steps after the horizon lowers every later entropy of the
        discounted sum ``sum_s gamma^s E[H_{N+s}]`` (gamma = exp(-dt / tau)), whence
        ``1 / (1 - gamma)``. 0 with ``planner.terminal = "none"``; it fades to 0 once the
        target is found (the belief's entropy falls to that level)."""
        if self.params.terminal != "reach":
            return 0.0
        kappa = max(float(prior.entropies()[-1]) - self.params.terminal_entropy, 0.0)
        return kappa / (1.0 - math.exp(-self.world.dt / self.params.terminal_tau))

    def _coarse(self, prior: PredictedPrior) -> tuple:
        factor = max(1, round(self.params.terminal_cell / self.grid.cell))
        return prior.coarse_last(factor)

    def horizon_reach(self, prior: PredictedPrior, track: SensorTrack,
                      claim: NDArray) -> NDArray[np.float64]:
        """The probability each candidate (C,) can sweep after the horizon
        (:func:`agents.kernels.horizon_reach`): the best straight run from its last pose over
        what its own plan leaves and no teammate claims (``claim`` (ny, nx)), discounted by
        ``exp(-time / planner.terminal_tau)``."""
        coarse, cxs, cys, side = self._coarse(prior)
        g, u = self.grid, self.uav
        x0, y0 = cxs[0] - side / 2, cys[0] - side / 2
        return kernels.horizon_reach(coarse / (side * side), claim, x0, y0, side, g.x0, g.y0,
                                     g.x0 + g.nx * g.cell, g.y0 + g.ny * g.cell,
                                     kernels.as_input(track.poses),
                                     kernels.as_input(track.corners), float(self.sensor.p_miss),
                                     u.speed, u.max_turn_rate, self._width(),
                                     self.params.terminal_tau, side, self._aims(prior, claim))

    def _aims(self, prior: PredictedPrior, claim: NDArray) -> NDArray[np.float64]:
        """(A, 2) the centres of the four coarse cells holding the most unclaimed probability
        (departures toward them are tried, so that a small distant blob is not missed
        between the fixed headings)."""
        coarse, cxs, cys, _ = self._coarse(prior)
        score = (coarse * claim).ravel()
        top = np.argsort(-score, kind="stable")[:4]
        iy, ix = np.divmod(top, coarse.shape[1])
        return np.ascontiguousarray(np.stack([cxs[ix], cys[iy]], axis=-1))

    def _width(self) -> float:
        return 2.0 * self.uav.altitude * math.tan(0.5 * self.uav.fov)

    def claims(self, prior: PredictedPrior,
               others: list[tuple[SensorTrack, NDArray]]) -> NDArray[np.float64]:
        """(ny, nx) the share of each coarse cell no teammate sweeps sooner,
        ``prod_m (1 - e_m)``, e_m from teammate m's last planned pose: the strip ahead of it,
        discounted by the time to get there (each teammate's reach claims the mass it is
        heading for)."""
        coarse, cxs, cys, _ = self._coarse(prior)
        if not others:
            return np.ones(coarse.shape)
        last = np.array([tr.poses[0, -1] for tr, _ in others], dtype=float)
        e = kernels.reach_weights(last, cxs, cys, self.uav.speed, self._width(),
                                  self.params.terminal_tau)
        return np.ascontiguousarray(np.prod(1.0 - e, axis=0).reshape(coarse.shape))

    def draws(self, rng: np.random.Generator, n_others: int, samples: int | None = None) -> dict:
        """Common random numbers of one decision, for the own sensor and for the team;
        ``samples`` histories per sensor (default: the planner's) spread over the steps."""
        t = self.steps
        k = max(1, round((samples or self.params.samples) / t))
        return {"own": Draws.draw(rng, t, k, 1), "team": Draws.draw(rng, t, k, 1 + n_others)}

    def teammate_views(self, plans: list[Plan], step: int) -> list[tuple[SensorTrack, NDArray]]:
        """Tracks of the teammates' announced plans aligned to ``step`` (stale ones shifted):
        of a Dec-MCTS :class:`comms.messages.Intent`, its most probable sequence."""
        return self._views(plans, step, first_only=True)[0]

    def teammate_distributions(self, plans: list[Plan], step: int
                               ) -> tuple[list[tuple[SensorTrack, NDArray]], tuple[float, ...]]:
        """Every sequence of the teammates' plans aligned to ``step`` as views (track,
        corners (1, T, 4, 2)), with its probability: all K of a Dec-MCTS
        :class:`comms.messages.Intent`, a plain plan as one sequence of probability 1."""
        return self._views(plans, step, first_only=False)

    def _views(self, plans: list[Plan], step: int, first_only: bool
               ) -> tuple[list[tuple[SensorTrack, NDArray]], tuple[float, ...]]:
        views, shares = [], []
        for plan in plans:
            seqs = plan.sequences(step, self.steps)
            if not seqs:
                continue
            span = self._span(plan.sensor.altitude, plan.sensor.fov)
            sensor = sensor_from_spec(plan.sensor)
            for poses, corners, prob in seqs[:1] if first_only else seqs:
                views.append((SensorTrack(sensor, poses[None], corners[None], span),
                              corners[None]))
                shares.append(prob)
        return views, tuple(shares)

    # --- the decision -----------------------------------------------------------------------------
    def begin(self, belief: NDArray, pose: NDArray, rng: np.random.Generator,
              previous: NDArray | None = None, start: NDArray | None = None,
              keep: NDArray | None = None,
              reuse: DecisionContext | None = None) -> DecisionContext:
        """The context of a decision (draws the own sensor's common random numbers from
        ``rng`` now, or takes them, its candidates and its memo of individual costs from
        ``reuse``, an earlier plan round's context of the same step); :meth:`plan` with
        ``context=`` completes it."""
        return DecisionContext(self, belief, pose, rng, previous, start, keep, reuse)

    def plan(self, belief: NDArray, pose: NDArray, step: int, coupling: str,
             plans: list[Plan], rng: np.random.Generator,
             previous: NDArray | None = None, start: NDArray | None = None,
             refine: bool = True, keep: NDArray | None = None,
             context: DecisionContext | None = None) -> Decision:
        """Choose the plan of one agent at ``step``.

        belief : (ny, nx) predicted belief ``P(x_k | z_{1:k-1})``. pose : (3,) pose s_k.
        plans : the teammates' latest plans. rng : the agent's generator (common random
        numbers are drawn from it once). previous : the agent's last plan (T,) or None.
        start : optional candidate set (C, T) replacing the global one (for Fig. 3).
        refine : False skips the coordinate refinement (the best of the candidates wins).
        keep : (T,) a plan of this same step (an earlier plan round's) tried first, as it is:
        it wins ties, so a re-planning round moves a plan only for a real gain.
        context : a :meth:`begin` made for this decision (with the same belief, pose, rng,
        previous, start and keep), possibly with costs evaluated ahead of time; the
        decision is the same as without it.
        """
        t0, c0 = time.perf_counter(), time.thread_time()
        ctx = context if context is not None else self.begin(belief, pose, rng, previous,
                                                             start, keep)
        objective = self.objective(ctx, coupling, plans, step, rng)
        best = minimise(self.optimiser, ctx, lambda c: objective(ctx, c), refine)
        track = self.track(ctx.pose, best.best[None])
        best_ind = float(ctx.individual(best.best[None])[0].sum())
        return Decision(controls=best.best, poses=track.poses[0], corners=track.corners[0],
                        objective=best.value, individual_cost=best_ind,
                        evaluations=best.used, seconds=time.perf_counter() - t0,
                        cpu_seconds=time.thread_time() - c0)

    def follow(self, pose: NDArray, controls: NDArray) -> Decision:
        """The decision of a baseline that flies ``controls`` (T,) from ``pose`` (3,) as they
        are: their track and footprints, no cost evaluated (objective and J_q are NaN)."""
        t0, c0 = time.perf_counter(), time.thread_time()
        controls = np.asarray(controls, dtype=float)
        track = self.track(pose, controls[None])
        return Decision(controls=controls, poses=track.poses[0], corners=track.corners[0],
                        objective=math.nan, individual_cost=math.nan, evaluations=0,
                        seconds=time.perf_counter() - t0, cpu_seconds=time.thread_time() - c0)

    def predictions(self, belief: NDArray, pose: NDArray, step: int, controls: NDArray,
                    plans: list[Plan], rng: np.random.Generator) -> dict:
        """The team cost this agent predicts for its plan and the teammates' (Fig. 6-8).

        ``individual``: C + J_q + sum_m J_m (the coupling ignored, Eq. 5 without J_c);
        ``bound``: plus the coupling bounded pairwise from footprints (Eq. 9, 23), for every
        pair (the pair's lower-index agent's sensor model, the other's region);
        ``joint``: the team's expected entropy, all sensors simulated. All in nats, summed
        over the T steps of the horizon; C = (1 - M) sum_t H(P(x_t)).
        """
        views = self.teammate_views(plans, step)
        fresh = [p for p in plans if p.aligned(step, self.steps) is not None]
        prior = self.prior(belief)
        draws = self.draws(rng, len(views), self.params.prediction_samples)
        own = self.track(pose, np.asarray(controls)[None])
        m_agents = 1 + len(views)
        c_term = (1 - m_agents) * float(prior.entropies().sum())
        j_own = float(self.estimator(prior, [own], draws["own"]).sum())
        j_others = sum(p.individual_cost for p in fresh)
        individual = c_term + j_own + j_others
        w = coupling_weights(self.steps, self.params.coupling_extension)
        tracks = [own] + [v[0] for v in views]
        coupling = 0.0
        for a in range(len(tracks)):
            for b in range(a + 1, len(tracks)):
                coupling += float(horizon_bound(prior, tracks[a], tracks[b].corners)[0] @ w)
        joint = float(self.estimator(prior, tracks, draws["team"]).sum())
        return {"individual": individual, "bound": individual + coupling, "joint": joint,
                "C": c_term, "J_own": j_own, "coupling": coupling}
