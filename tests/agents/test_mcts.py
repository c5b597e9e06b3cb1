"""The tree-search optimiser (agents.mcts): exhaustive optimum, budget, determinism, reuse."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
from small_scenarios import small_scenario

from agents.mcts import MCTS
from agents.optimiser import minimise
from agents.planner import RecedingHorizonPlanner, make_optimiser
from analysis.launch.api import run_team
from world.core import start_poses
from world.target import initial_belief


class Ctx:
    """The least of a decision an optimiser needs: the candidate set (its length T)."""

    def __init__(self, steps: int, seed: int = 7) -> None:
        self.cands = np.zeros((1, steps))
        self.search_seed = seed
        self.tree = None


def table_cost(levels: np.ndarray, seed: int):
    """A cost with no structure to exploit: an independent draw per sequence of levels."""
    rng = np.random.default_rng(seed)
    table: dict[tuple, float] = {}

    def value(controls: np.ndarray) -> np.ndarray:
        out = []
        for row in controls:
            key = tuple(int(np.flatnonzero(np.isclose(levels, u))[0]) for u in row)
            if key not in table:
                table[key] = float(rng.normal())
            out.append(table[key])
        return np.array(out)
    return value


@pytest.mark.parametrize("steps, n_levels, hold", [(3, 3, 1), (2, 5, 1), (4, 3, 2), (3, 4, 1)])
def test_exhaustive_budget_finds_the_exhaustive_optimum(steps, n_levels, hold):
    mcts = MCTS(budget=10_000, umax=0.2, levels=n_levels, hold=hold, batch=4)
    levels = np.linspace(-0.2, 0.2, n_levels)
    value = table_cost(levels, seed=steps * 10 + n_levels)
    depth = -(-steps // hold)
    every = np.array([np.repeat(levels[list(a)], hold)[:steps]
                      for a in itertools.product(range(n_levels), repeat=depth)])
    truth = value(every)
    result = minimise(mcts, Ctx(steps), value)
    assert result.used == n_levels ** depth            # every sequence once, then closed
    assert result.value == pytest.approx(truth.min())
    np.testing.assert_array_equal(result.best, every[np.argmin(truth)])


@pytest.fixture(scope="module")
def decision_setup():
    scenario = small_scenario({"planner.horizon": 1, "planner.optimiser": "mcts",
                               "planner.budget": 25})
    planner = RecedingHorizonPlanner.from_scenario(scenario)
    belief = initial_belief(scenario.target, planner.grid.xs, planner.grid.ys)
    pose = start_poses(scenario)[0]
    return scenario, planner, belief, pose


def test_exhaustive_budget_on_the_real_objective(decision_setup):
    """T = 2, 5 levels: a budget of 25 evaluates every plan of the action set; the decision
    is the minimum of the objective over all of them, evaluated apart."""
    _, planner, belief, pose = decision_setup
    ctx = planner.begin(belief, pose, np.random.default_rng(3))
    objective = planner.objective(ctx, "individual")
    decision = planner.plan(belief, pose, 0, "individual", [], np.random.default_rng(3),
                            context=ctx)
    levels = np.linspace(-0.2, 0.2, 5)
    every = np.array(list(itertools.product(levels, repeat=2)))
    values = objective(ctx, every)
    assert decision.evaluations == 25
    assert decision.objective == pytest.approx(values.min(), rel=1e-12)
    assert any(np.array_equal(decision.controls, every[i])
               for i in np.flatnonzero(values <= values.min() + 1e-12))


def test_budget_is_respected_and_search_is_deterministic():
    levels = np.linspace(-0.2, 0.2, 5)
    for budget in (1, 7, 32):
        runs = [minimise(MCTS(budget, 0.2, batch=8), Ctx(7, seed=11), table_cost(levels, 1))
                for _ in range(2)]
        assert runs[0].used == runs[1].used == budget
        np.testing.assert_array_equal(runs[0].best, runs[1].best)
    other = minimise(MCTS(32, 0.2), Ctx(7, seed=12), table_cost(levels, 1))
    assert other.used == 32          # another seed: another search, the same budget


def test_tree_is_reused_after_the_executed_action():
    mcts = MCTS(40, 0.2, levels=5)
    ctx = Ctx(4)
    levels = np.linspace(-0.2, 0.2, 5)
    first = minimise(mcts, ctx, table_cost(levels, 2))
    tree = ctx.tree
    executed = float(first.best[0])
    child = tree.root.children[int(np.flatnonzero(levels == executed)[0])]
    visits, costs = child.n, child.w
    tree.advance(executed)
    assert tree.root is child and tree.reuses == 1 and tree.advances == 1
    assert (tree.root.n, tree.root.w) == (visits, costs)    # kept as they were
    tree.discount(mcts.discount)                             # what the next search does first
    assert tree.root.n == mcts.discount * visits and tree.root.w == mcts.discount * costs
    tree.discount(1.0 / mcts.discount)
    # the best plans, shifted by a step, are evaluated first in the next search
    assert any(np.array_equal(c, np.r_[first.best[1:], first.best[-1:]]) for c in tree.carry)
    nxt = Ctx(4)
    nxt.tree = tree
    minimise(mcts, nxt, table_cost(levels, 3))
    assert child.n >= mcts.discount * visits     # the statistics carried, discounted
    tree.advance(0.123)                          # not an action: a fresh root
    assert tree.reuses == 1 and tree.advances == 2 and not tree.root.children


def test_hold_longer_than_one_does_not_reuse():
    mcts = MCTS(20, 0.2, levels=3, hold=2)
    ctx = Ctx(4)
    best = minimise(mcts, ctx, table_cost(np.linspace(-0.2, 0.2, 3), 4)).best
    ctx.tree.advance(float(best[0]))
    assert ctx.tree.reuses == 0


def test_make_optimiser_names_the_choice():
    scenario = small_scenario()
    assert type(make_optimiser(scenario.planner, 0.2)).__name__ == "CoordinateSearch"
    m = make_optimiser(scenario.planner, 0.2, "mcts", rounds=4)
    assert isinstance(m, MCTS) and m.budget == scenario.planner.budget // 4
    with pytest.raises(ValueError, match=r"planner\.optimiser"):
        make_optimiser(scenario.planner, 0.2, "anneal")


def test_mcts_team_runs_are_repeatable_and_keep_their_tree(tmp_path):
    scenario = small_scenario({"planner.optimiser": "mcts", "planner.budget": 16,
                               "run.steps": 6})
    a = run_team(scenario, tmp_path / "a")
    b = run_team(scenario, tmp_path / "b")
    assert (tmp_path / "a" / "steps.jsonl").read_bytes() == \
        (tmp_path / "b" / "steps.jsonl").read_bytes()
    lines = [json.loads(x) for x in (tmp_path / "a" / "steps.jsonl").read_text().splitlines()]
    for line in lines:
        for rec in line["agents"]:
            assert rec["evaluations"] <= 16 * line["plan_rounds"]
    assert len(a.records) == len(b.records) == 6


def test_a_cost_that_is_not_finite_counts_as_the_worst():
    """An objective may return inf for some sequence (a numerical edge of a cost term): the
    search goes on, never picks it, and the tree's top sequences are the finite ones."""
    levels = np.linspace(-0.2, 0.2, 3)
    base = table_cost(levels, 5)

    def value(controls):
        v = base(controls)
        v[controls[:, 0] > 0] = np.inf          # every sequence that starts turning left
        return v
    ctx = Ctx(3)
    result = minimise(MCTS(27, 0.2, levels=3), ctx, value)
    assert result.used == 27 and np.isfinite(result.value) and result.best[0] <= 0
    assert all(np.isfinite(v) for _, v in ctx.tree.top(27)) and len(ctx.tree.top(27)) == 18
    every = np.array(list(itertools.product(levels, repeat=3)))
    assert result.value == pytest.approx(np.min(value(every)))
