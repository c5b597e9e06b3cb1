"""The paper's central claim, checked step by step on a two-agent run.

For two agents, the loss of ignoring the coupling cannot exceed the coupling: if each agent
optimises its own cost alone (the independent solution u_ind) and the team instead optimises
the joint cost (u_full), then ``J(u_ind) - J(u_full) <= J_c(u_ind)``, and the coupling at the
independent solution is bounded by the most informative bound, ``J_c <= sum_t Î_t``.

At every step of a run (re-run from its config, so the beliefs are the run's), this module
plans both solutions from the same predicted belief and poses, with the same common random
numbers: u_ind by each agent's ``individual`` optimisation (given as many passes as full
cooperation gets), u_full by rounds of ``joint`` re-optimisation, and evaluates the team's
expected entropy J of both (Eq. 3, all sensors simulated) and the bound at u_ind. It also
plans the greedy solution (agent 0 alone, agent 1 given agent 0's plan, joint cost), whose
gap to full cooperation is bounded by the same coupling. It reports, per step, the gaps,
the bound, and whether each gap is within the bound.

The argument needs u_ind to *minimise* the sum of the individual costs:
``J(u_ind) - J(u_full) = [sum_q J_q(u_ind) - sum_q J_q(u_full)] + J_c(u_ind) - J_c(u_full)``,
and the bracket is <= 0 only then. The optimiser is local and budgeted, so each step also
records the bracket (``individual_gain_of_full``, with common random numbers): a step where
the full plans beat the independent ones on their own objective (``independent_suboptimal``)
is one where the premise failed, not the bound.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from agents.bound import coupling_weights, horizon_bound
from agents.estimator import expected_entropy
from agents.filter import predict
from agents.horizon import PredictedPrior
from agents.strategies import make_strategy, run_rounds
from analysis.launch.run import build_agent, run_team
from comms.messages import Plan
from world.scenario import load_scenario

__all__ = ["bound_check"]


def _plan_msg(agent: int, step: int, rnd: int, decision, spec) -> Plan:
    return Plan(step=step, agent=agent, round=rnd, controls=decision.controls,
                poses=decision.poses, corners=decision.corners,
                individual_cost=decision.individual_cost, sensor=spec)


class _Solver:
    """One step's two-agent plans by a strategy's own rounds
    (:func:`agents.rounds.run_rounds`), from one predicted belief and the poses."""

    def __init__(self, planners, prior, poses, step, rng) -> None:
        self.planners, self.prior, self.poses = planners, prior, poses   # one per agent
        self.step, self.rng = step, rng
        self.warm: dict[int, np.ndarray] = {}    # agent -> its latest plan's controls

    def __call__(self, strategy, passes: int = 1, alone: list[Plan] | None = None,
                 held: dict[int, Plan] | None = None) -> list[Plan]:
        """The plans [agent 0, agent 1]: each decision re-optimised ``passes`` times; an agent
        with no plan to plan against takes its plan in ``alone`` (if given)."""
        def plan(j: int, rnd: int, visible: list[Plan]) -> Plan:
            if alone is not None and not visible:
                return alone[j]
            d = None
            for _ in range(passes):
                keep = d.controls if d is not None else self.warm.get(j)
                d = self.planners[j].plan(self.prior, self.poses[j], self.step,
                                          strategy.coupling, visible, self.rng, keep=keep)
            self.warm[j] = d.controls
            return _plan_msg(j, self.step, rnd, d, self.planners[j].spec)

        final = run_rounds(strategy, 2, self.step, plan, held=held)
        return [final[j] for j in range(2)]


def bound_check(run_dir: str | Path, rounds: int = 2, every: int = 1) -> dict:
    """Per-step gap and bound of a two-agent run directory; see the module docstring."""
    run_dir = Path(run_dir)
    scenario = load_scenario(run_dir / "config.toml")
    if scenario.team.agents != 2:
        raise ValueError(f"team.agents = {scenario.team.agents}: the check is for two agents")
    beliefs: dict[int, np.ndarray] = {}
    lines: list[dict] = []
    run_team(scenario, None, progress=lines.append,
             belief_observer=lambda a, k, b: beliefs.__setitem__(k, b.copy()) if a == 0
             else None)
    # each agent's own planner: its sensor and platform (a team of different members)
    planners = [build_agent(scenario, j, predictions=False).planner for j in range(2)]
    planner = planners[0]
    rng = np.random.default_rng(np.random.SeedSequence([scenario.seed, 0xB0D]))
    w = coupling_weights(planner.steps, "per_step")
    rows = []
    for line in lines[:-1:max(1, every)]:
        k = line["step"] + 1
        prior = predict(beliefs[k - 1], planner.kernel, planner.road)
        poses = [np.array(p) for p in lines[k]["poses"]]
        # each solution is its strategy's rounds; every decision is warm-started from the
        # agent's plan in the solution before, with the same generator
        solve = _Solver(planners, prior, poses, k, rng)
        # the independent solution: each agent alone, given as many passes as full
        # cooperation gets (greedy's decision and its rounds)
        ind = solve(make_strategy("independent"), passes=rounds + 2)
        # greedy: agent 0 alone (its independent plan), agent 1 against agent 0's plan
        greedy = solve(make_strategy("greedy", "joint"), alone=ind)
        # full cooperation: rounds of joint re-optimisation against the other's latest plan,
        # from the greedy plans (held as the plans of the step before)
        full = solve(make_strategy("full", "joint", max_rounds=rounds),
                     held={j: dataclasses.replace(p, step=k - 1) for j, p in enumerate(greedy)})
        pp = PredictedPrior.build(planner.grid, prior, planner.kernel, planner.steps,
                                  road=planner.road)
        draws = planner.draws(rng, 1, planner.params.prediction_samples)["team"]
        own_draws = planner.draws(rng, 0, planner.params.prediction_samples)["own"]
        t_ind, t_greedy, t_full = ([planners[j].track(poses[j], ds[j].controls[None])
                                    for j in range(2)] for ds in (ind, greedy, full))
        j_ind, j_greedy, j_full = (float(expected_entropy(pp, tr, draws).sum())
                                   for tr in (t_ind, t_greedy, t_full))
        bound = float(horizon_bound(pp, t_ind[0], t_ind[1].corners)[0] @ w)
        gap, gap_g = j_ind - j_full, j_greedy - j_full
        # the bound needs u_ind to minimise the individual costs; if the full plans have lower
        # ones, the (budgeted, local) optimiser missed the independent optimum
        ind_gain = (sum(float(expected_entropy(pp, [t], own_draws).sum()) for t in t_ind)
                    - sum(float(expected_entropy(pp, [t], own_draws).sum()) for t in t_full))
        rows.append({"step": k, "J_independent": j_ind, "J_greedy": j_greedy, "J_full": j_full,
                     "gap": gap, "gap_greedy": gap_g, "bound": bound,
                     "independent_suboptimal": bool(ind_gain > 1e-9),
                     "individual_gain_of_full": ind_gain,
                     "within": bool(gap <= bound + 1e-9),
                     "within_greedy": bool(gap_g <= bound + 1e-9)})
    within = [r["within"] for r in rows]
    out = {"run": str(run_dir), "steps": len(rows),
           "fraction_within": float(np.mean(within)) if rows else float("nan"),
           "fraction_within_greedy": float(np.mean([r["within_greedy"] for r in rows]))
           if rows else float("nan"),
           "failures": [r for r in rows if not (r["within"] and r["within_greedy"])],
           "rows": rows}
    (run_dir / "bound_check.json").write_text(json.dumps(out, indent=2) + "\n")
    return out
