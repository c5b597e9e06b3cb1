"""The cost components (agents/costs.py) and the optimiser (agents/optimiser.py): the contract
every component meets, the objective each coupling composes, closed forms of the simple
terms, the decision minimising exactly the composed objective, and a new term added as one
file and one registration (the example of docs/STRATEGIES.md, run from the page)."""

from __future__ import annotations

import importlib.util
import math
import re
import sys
from pathlib import Path

import numpy as np
import pytest

from agents import costs
from agents.bound import coupling_weights
from agents.costs import (
    BoundCoupling,
    Individual,
    JointCoupling,
    OutsidePenalty,
    ReachBeyondHorizon,
    compose,
    pair_bound,
)
from agents.optimiser import CoordinateSearch, minimise
from agents.planner import RecedingHorizonPlanner
from comms.messages import Plan
from world.scenario import Scenario, with_overrides

NORTH = math.pi / 2
DOC = Path(__file__).resolve().parents[2] / "docs" / "STRATEGIES.md"
# a 300 m square searched from its south edge with the value beyond the horizon on
BASE = {"grid.width": 300.0, "grid.height": 300.0, "planner.budget": 12,
        "planner.samples": 4, "team.agents": 2, "planner.terminal": "reach"}


def _planner(**overrides) -> RecedingHorizonPlanner:
    return RecedingHorizonPlanner.from_scenario(with_overrides(Scenario(), {**BASE,
                                                                            **overrides}))


def _uniform(planner) -> np.ndarray:
    g = planner.grid
    return np.full(g.shape, 1.0 / (g.nx * g.ny))


def _mate(planner, pose=(170.0, 60.0, NORTH)) -> Plan:
    controls = np.zeros(planner.steps)
    track = planner.track(np.asarray(pose), controls[None])
    return Plan(step=0, agent=1, round=0, controls=controls, poses=track.poses[0],
                corners=track.corners[0], individual_cost=0.0, sensor=planner.spec)


CANDIDATES = np.array([[0.0, 0.0, 0.0, 0.0], [0.2, 0.2, 0.1, 0.0], [-0.3, 0.0, 0.3, -0.1],
                       [0.5, 0.5, 0.5, 0.5]])


def _components(planner, ctx):
    """Every component, each built as compose builds it, on one decision's context."""
    others = planner.teammate_views([_mate(planner)], 0)
    team = planner.objective(ctx, "joint", [_mate(planner)], 0).terms[0]
    assert isinstance(team, JointCoupling)
    w = coupling_weights(planner.steps, planner.params.coupling_extension)
    kappa = planner.terminal_weight(ctx.prior)
    assert kappa > 0                          # a uniform search belief: the reach is on
    return [Individual(), BoundCoupling(others, w), team,
            ReachBeyondHorizon(kappa, planner.claims(ctx.prior, others)),
            OutsidePenalty(planner.params.outside_cost)]


@pytest.mark.parametrize("which", ["individual", "coupling", "joint", "reach", "outside"])
def test_every_component_meets_the_contract(which):
    """(C,) finite values in nats, and a candidate's value does not depend on the batch it is
    evaluated in (the optimiser and the work done ahead rely on it)."""
    planner = _planner()
    ctx = planner.begin(_uniform(planner), np.array([130.0, 40.0, NORTH]),
                        np.random.default_rng(0))
    term = {t.name: t for t in _components(planner, ctx)}[which]
    whole = term(ctx, costs.Batch(ctx, CANDIDATES))
    assert whole.shape == (len(CANDIDATES),) and np.all(np.isfinite(whole))
    for i in range(len(CANDIDATES)):
        alone = term(ctx, costs.Batch(ctx, CANDIDATES[i:i + 1]))
        np.testing.assert_allclose(alone, whole[i:i + 1], rtol=1e-12, atol=1e-12)
    assert len(set(np.round(whole, 9))) > 1 or which == "outside"   # it sees the plans


def test_each_coupling_composes_its_objective():
    """individual: J_q; bound: J_q + coupling; joint: the team's entropy; the value beyond the
    horizon and the outside penalty while searching; with no teammate every coupling is J_q."""
    planner = _planner()
    ctx = planner.begin(_uniform(planner), np.array([130.0, 40.0, NORTH]),
                        np.random.default_rng(0))
    mate = [_mate(planner)]
    names = {c: planner.objective(ctx, c, mate, 0).names for c in costs.COUPLINGS}
    assert names == {"individual": ("individual", "reach", "outside"),
                     "bound": ("individual", "coupling", "reach", "outside"),
                     "joint": ("joint", "reach", "outside")}
    for c in costs.COUPLINGS:
        assert planner.objective(ctx, c, [], 0).names == ("individual", "reach", "outside")
    none = _planner(**{"planner.terminal": "none"})
    ctx = none.begin(_uniform(none), np.array([130.0, 40.0, NORTH]), np.random.default_rng(0))
    assert none.objective(ctx, "bound", mate, 0).names == ("individual", "coupling")


def test_the_parts_add_up_and_the_simple_terms_have_their_closed_forms():
    """value = the sum of the parts in order; the coupling part is the sum of the pairwise
    bounds; the reach part is -kappa times the reach; a straight flight north from 40 m
    below the north edge leaves the area after its first pose: (T - 1) x outside_cost."""
    planner = _planner()
    pose = np.array([150.0, 290.0, NORTH])
    ctx = planner.begin(_uniform(planner), pose, np.random.default_rng(1))
    obj = planner.objective(ctx, "bound", [_mate(planner, (170.0, 250.0, NORTH))], 0)
    parts = obj.parts(ctx, CANDIDATES[:1])
    total = parts["individual"] + parts["coupling"] + parts["reach"] + parts["outside"]
    np.testing.assert_array_equal(parts["value"], total)
    bound, reach = obj.terms[1], obj.terms[2]
    track = planner.track(pose, CANDIDATES[:1])
    np.testing.assert_array_equal(parts["coupling"], pair_bound(ctx.prior, track,
                                                                bound.others[0][1],
                                                                bound.weights))
    np.testing.assert_array_equal(parts["reach"], -reach.kappa * ctx.reach(CANDIDATES[:1],
                                                                           reach.claim))
    assert parts["outside"][0] == (planner.steps - 1) * planner.params.outside_cost
    assert parts["outside"][0] == pytest.approx(0.6)


def test_the_decision_minimises_the_composed_objective():
    """plan()'s objective value is the composed objective of its controls on a context made
    the same way, and no candidate the search saw is lower."""
    planner = _planner()
    belief, pose = _uniform(planner), np.array([130.0, 40.0, NORTH])
    mate = [_mate(planner)]
    d = planner.plan(belief, pose, 0, "bound", mate, np.random.default_rng(5))
    rng = np.random.default_rng(5)
    ctx = planner.begin(belief, pose, rng)
    obj = planner.objective(ctx, "bound", mate, 0, rng)
    assert obj(ctx, d.controls[None])[0] == d.objective
    assert np.all(obj(ctx, ctx.cands) >= d.objective - 1e-9)
    assert d.evaluations <= planner.params.budget


def test_coordinate_search_refines_to_a_quadratic_minimum():
    """The optimiser alone, on a known bowl: from a candidate set of zeros it walks each turn
    rate toward the minimum at u* = (0.1, -0.2, 0.05) within the budget."""
    target = np.array([0.1, -0.2, 0.05])

    class Ctx:
        cands = np.zeros((1, 3))

    opt = CoordinateSearch(budget=400, umax=0.5)
    best = minimise(opt, Ctx(), lambda c: ((c - target) ** 2).sum(axis=1))
    np.testing.assert_allclose(best.best, target, atol=2e-3)
    assert best.used <= 400


# --- a new term: one file and one registration --------------------------------------------------

def _example() -> str:
    section = DOC.read_text().split("### Adding a cost term", 1)[1]
    return re.findall(r"```python\n(.*?)```", section, flags=re.S)[0]


@pytest.fixture
def effort(monkeypatch, tmp_path):
    """The page's file written as a module of its own and imported (which registers it),
    in a private copy of the registry."""
    monkeypatch.setattr(costs, "_EXTRA", dict(costs._EXTRA))
    path = tmp_path / "effort_term.py"
    path.write_text(_example())
    spec = importlib.util.spec_from_file_location("effort_term", path)
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "effort_term", module)
    spec.loader.exec_module(module)
    return module.Effort


def test_a_registered_term_enters_the_objective_and_changes_the_decision(effort):
    """With the page's effort term the objective gains weight * sum u^2 (closed form) and the
    decision turns less than without it; an unknown name is refused naming the known ones."""
    assert "effort" in costs.cost_names()
    plain = _planner()
    heavy = RecedingHorizonPlanner.from_scenario(
        with_overrides(Scenario(), BASE), extra_costs=("effort",))
    belief, pose = _uniform(plain), np.array([60.0, 40.0, 0.0])
    ctx = heavy.begin(belief, pose, np.random.default_rng(2))
    parts = heavy.objective(ctx, "individual").parts(ctx, CANDIDATES)
    np.testing.assert_allclose(parts["effort"], 200.0 * (CANDIDATES ** 2).sum(axis=1))
    assert heavy.objective(ctx, "individual").names[-1] == "effort"
    free = plain.plan(belief, pose, 0, "individual", [], np.random.default_rng(2))
    tied = heavy.plan(belief, pose, 0, "individual", [], np.random.default_rng(2))
    assert (tied.controls ** 2).sum() < (free.controls ** 2).sum()
    with pytest.raises(ValueError, match="registered cost terms are"):
        RecedingHorizonPlanner.from_scenario(Scenario(), extra_costs=("telepathy",))


def test_compose_refuses_an_unknown_coupling():
    planner = _planner()
    ctx = planner.begin(_uniform(planner), np.array([130.0, 40.0, NORTH]),
                        np.random.default_rng(0))
    with pytest.raises(ValueError, match="coupling must be one of"):
        compose(ctx, "telepathy", [])
