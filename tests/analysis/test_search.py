"""The search measures (analysis/search.py) and the run end after a detection
(run.stop_after_detection)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from analysis.launch.run import run_team
from analysis.search import (
    anchors,
    detection_curve,
    detection_hazards,
    hazard_curve,
    restricted_mean,
    search_metrics,
    sweep_rate,
    wilson,
)
from world.scenario import Scenario, with_overrides

NORTH = math.pi / 2


def _lines(poses_by_step, detect_at=None, controls=None):
    """Synthetic log lines: poses (K, M, 3), no roll, a detection at ``detect_at``."""
    out = []
    for k, poses in enumerate(poses_by_step):
        m = len(poses)
        out.append({"step": k, "poses": np.asarray(poses).tolist(),
                    "controls": [0.0] * m if controls is None else controls,
                    "agents": [{"detected": [0] if detect_at is not None and k >= detect_at
                                else []} for _ in range(m)]})
    return out


def test_anchors_wilson_and_curve():
    """The anchors at the issue's numbers (2 UAVs, 1 km², 82.8 m, 20 m/s: 0.66 and 0.49 at
    200 s); Wilson brackets the proportion; the curve counts detections by t."""
    sc = Scenario()
    rate = sweep_rate(sc)
    a = anchors(rate, np.array([200.0]))
    assert a["ideal coverage"][0] == pytest.approx(0.663, abs=1e-3)
    assert a["random search"][0] == pytest.approx(0.485, abs=1e-3)
    lo, hi = wilson(30, 100)
    assert lo < 0.3 < hi and 0.2 < lo and hi < 0.41
    p, lo, hi = detection_curve([10.0, 50.0, None, 120.0], 200.0, np.array([0, 10, 60, 200]))
    np.testing.assert_allclose(p, [0.0, 0.25, 0.5, 0.75])
    assert np.all(lo <= p) and np.all(p <= hi)
    assert restricted_mean([10.0, None], 200.0) == [10.0, 200.0]


def test_straight_flights_have_no_redundancy_and_doubled_tracks_have_all():
    """Two UAVs flying straight north 300 m apart sweep new ground only; two on the same
    line sweep nothing new for each other; time outside counts the UAV-steps beyond the edge;
    the detection time is (first step + 1) dt."""
    sc = Scenario()
    apart = [[(300.0, 100.0 + 20 * k, NORTH), (600.0, 100.0 + 20 * k, NORTH)]
             for k in range(30)]
    m = search_metrics(sc, _lines(apart))
    assert m["redundancy"] == pytest.approx(0.0, abs=1e-9)
    assert m["outside_fraction"] == 0.0 and m["detect_time_s"] is None
    assert m["search_s"] == 30 * sc.world.dt
    same = [[(300.0, 100.0 + 20 * k, NORTH), (300.0, 100.0 + 20 * k, NORTH)]
            for k in range(30)]
    assert search_metrics(sc, _lines(same))["redundancy"] == pytest.approx(1.0)
    out = [[(300.0, -200.0 + 20 * k, NORTH)] for k in range(20)]    # 10 of 20 steps outside
    m = search_metrics(sc, _lines(out, detect_at=15))
    assert m["detect_time_s"] == 16.0
    assert m["outside_fraction"] == pytest.approx(10 / 15)
    # blind while the footprint (41.4 m either side) reaches no cell centre (y = 5 m): k < 9
    assert m["blind_fraction"] == pytest.approx(9 / 15)


def test_circling_is_redundant():
    """A UAV circling in place re-sweeps its own recent ground."""
    sc = Scenario()
    circle = [[(500.0 + 100 * math.cos(0.2 * k), 500.0 + 100 * math.sin(0.2 * k),
                0.2 * k + NORTH)] for k in range(90)]
    assert search_metrics(sc, _lines(circle))["redundancy"] > 0.5


@pytest.mark.slow
@pytest.mark.parametrize("after", [0, 4])
def test_run_ends_after_the_first_detection(tmp_path, after):
    """run.stop_after_detection = n: the log ends n steps after the first detection, the
    summary's steps say so, and the run is otherwise the full run's beginning."""
    base = {"grid.width": 300.0, "grid.height": 300.0, "run.steps": 40, "planner.budget": 6,
            "planner.samples": 2, "team.agents": 2, "target.start": "fixed",
            "target.start_x": 150.0, "target.start_y": 140.0, "team.start_y": 60.0,
            "team.spacing": 60.0, "run.predictions": False}
    full = run_team(with_overrides(Scenario(), base), tmp_path / "full")
    short = run_team(with_overrides(Scenario(), {**base, "run.stop_after_detection": after}),
                     tmp_path / "short")
    first = full["first_detection_step"]
    assert first is not None and first + after + 1 < 40
    assert short["steps"] == first + after + 1
    a = (tmp_path / "full" / "steps.jsonl").read_text().splitlines()
    b = (tmp_path / "short" / "steps.jsonl").read_text().splitlines()
    assert b == a[:len(b)]
    assert json.loads(b[-1])["step"] == first + after


def test_hazards_follow_the_agents_own_belief(tmp_path):
    """Before the first detection the replayed belief is the agents' own (ideal links: every
    likelihood fused at its step): its entropy after each step's update equals the logged one,
    and each hazard is 1 minus that update's normaliser, within [0, 1]."""
    from agents.filter import entropy

    sc = with_overrides(Scenario(), {
        "grid.width": 400.0, "grid.height": 400.0, "run.steps": 30, "planner.budget": 4,
        "planner.samples": 2, "target.start": "prior", "run.predictions": False,
        "team.strategy": "independent", "seed": 2})
    run_team(sc, tmp_path / "run", plot=False)
    lines = [json.loads(x) for x in (tmp_path / "run" / "steps.jsonl").read_text().splitlines()]
    hz = detection_hazards(sc, lines)
    first = next((ln["step"] for ln in lines if any(a["detected"] for a in ln["agents"])),
                 None)
    assert len(hz) == (len(lines) if first is None else first + 1)
    assert np.all((hz >= 0.0) & (hz <= 1.0)) and hz[0] > 0.0
    # the oracle: the same recursion written out with dense likelihoods
    from agents.filter import GridFilter, cell_likelihood
    from agents.grid import Grid
    from world.core import make_sensor
    from world.footprint import footprint_corners
    from world.kinematics import roll_angle
    from world.target import RandomWalk

    grid = Grid.from_params(sc.grid)
    filt = GridFilter(grid, RandomWalk(sc.target.q))
    sensor = make_sensor(sc)
    for k, line in enumerate(lines[:len(hz) - 1]):
        poses = np.array(line["poses"])
        roll = roll_angle(np.array(line["controls"]), sc.uav.speed, sc.world.gravity)
        corners = footprint_corners(poses, roll, sc.uav.altitude, sc.uav.fov)
        lik = np.prod([cell_likelihood(sensor, math.nan, poses[j], corners[j], grid)
                       for j in range(len(poses))], axis=0)
        post = filt.belief * lik
        assert 1.0 - post.sum() == pytest.approx(hz[k], abs=1e-12)
        filt.belief = post / post.sum()
        h = float(entropy(filt.belief, grid.cell_area))
        assert all(a["entropy"] == pytest.approx(h, abs=1e-9) for a in line["agents"])
        filt.predict()


def test_hazard_curve_is_kaplan_meier_for_outcomes():
    """With 0/1 hazards (1 at a run's detection step, 0 before) the curve is the Kaplan-Meier
    estimate, here the fraction not yet detected; unit bootstrap weights give the same, and
    a run's weight counts it that many times."""
    runs = [np.array([0, 0, 1.0]), np.array([1.0]), np.zeros(5), np.array([0, 0, 0, 1.0])]
    s = hazard_curve(runs, 5)
    np.testing.assert_allclose(s, [0.75, 0.75, 0.5, 0.25, 0.25])
    times = [3.0, 1.0, None, 4.0]
    p, _, _ = detection_curve(times, 5.0, np.arange(1.0, 6.0))
    np.testing.assert_allclose(1.0 - s, p)
    np.testing.assert_allclose(hazard_curve(runs, 5, np.ones((2, 4))), [s, s])
    np.testing.assert_allclose(hazard_curve(runs, 5, [[2.0, 1, 1, 1]])[0],
                               hazard_curve([*runs, runs[0]], 5))
    # a constant hazard h: S_k = (1 - h)^(k + 1), whatever the runs' lengths
    s = hazard_curve([np.full(6, 0.1), np.full(6, 0.1)], 6)
    np.testing.assert_allclose(s, 0.9 ** np.arange(1, 7))


@pytest.mark.slow
def test_search_study_report(tmp_path):
    """A study with study.search = true: runs.csv carries the search columns and REPORT.md a
    search section with the curve table, the paired detection times and a figure."""
    import csv

    from analysis.launch.study import load_study, run_study
    from analysis.report import write_report

    f = tmp_path / "s.toml"
    f.write_text('''
[study]
name = "tiny_search"
seeds = 3
transport = "memory"
search = true

[base]
"grid.width" = 300.0
"grid.height" = 300.0
"run.steps" = 25
"run.predictions" = false
"planner.budget" = 4
"planner.samples" = 2
"target.start" = "prior"
"run.stop_after_detection" = 2

[factors]
"team.strategy" = ["lawnmower", "independent"]
''')
    rows = run_study(load_study(f), tmp_path / "out", workers=1)
    assert all(r["status"] == "ok" for r in rows)
    with (tmp_path / "out" / "runs.csv").open() as fh:
        table = list(csv.DictReader(fh))
    assert {"detect_time_s", "outside_fraction", "redundancy", "sweep_rate"} <= set(table[0])
    text = write_report(tmp_path / "out").read_text()
    assert "## Search: time to the first detection" in text
    assert "Paired restricted detection time against `independent`" in text
    assert "Against the parallel sweep (`lawnmower`" in text
    assert "Rao-Blackwellised, on the 3 seeds every strategy has" in text
    assert (tmp_path / "out" / "report_search_0.png").is_file()
    with (tmp_path / "out" / "steps.csv").open() as fh:
        hz = [float(r["hazard"]) for r in csv.DictReader(fh) if r["hazard"] != ""]
    assert hz and all(0.0 <= h <= 1.0 for h in hz)


def test_ratios_to_the_sweep():
    """P(detected by H) and restricted mean ratios on paired seeds: 2 of 4 sweeps found by
    H = 100 (at 50 and 100 s) against 4 of 4 (at 10, 20, 30, 40 s); censored runs count H."""
    from analysis.report_search import _ratios

    sweep = [{"seed": i, "detect_time_s": t} for i, t in enumerate(["50.0", "100.0", "", ""])]
    other = [{"seed": i, "detect_time_s": f"{10.0 * (i + 1)}"} for i in range(4)]
    (p, plo, phi), (t, tlo, thi) = _ratios(sweep, other, 100.0)
    assert p == pytest.approx(2.0)
    assert t == pytest.approx(25.0 / 87.5)
    assert plo <= p <= phi and tlo <= t <= thi


def test_a_down_agent_neither_detects_nor_searches():
    """Steps with agent 1 down ([faults]): the hazards are those of agent 0 alone, and its
    footprints count neither as searched ground nor as time outside."""
    sc = with_overrides(Scenario(), {"team.agents": 2})
    solo = [[(300.0, 100.0 + 20 * k, NORTH)] for k in range(10)]
    pair = [[(300.0, 100.0 + 20 * k, NORTH), (-300.0, 100.0 + 20 * k, NORTH)]
            for k in range(10)]
    lines = _lines(pair)
    for line in lines:
        line["down"] = [1]
        line["agents"] = line["agents"][:1]
    one = with_overrides(Scenario(), {"team.agents": 1})
    np.testing.assert_allclose(detection_hazards(sc, lines), detection_hazards(one, _lines(solo)),
                               atol=1e-15)
    m = search_metrics(sc, lines)
    assert m["outside_fraction"] == 0.0 and m["blind_fraction"] == 0.0


@pytest.mark.slow
def test_search_report_pairs_the_strategies_within_each_variant(tmp_path):
    """With variants (here: sensor kinds) and the strategy as a factor, the report adds each
    strategy's Rao-Blackwellised detection time against independent agents of the same
    variant, paired on the seeds."""
    from analysis.launch.study import load_study, run_study
    from analysis.report import write_report

    f = tmp_path / "s.toml"
    f.write_text('''
[study]
name = "tiny_mixed_search"
seeds = 2
transport = "memory"
search = true

[base]
"grid.width" = 300.0
"grid.height" = 300.0
"run.steps" = 20
"run.predictions" = false
"planner.budget" = 4
"planner.samples" = 2
"target.start" = "prior"

[variants]
bearing = { "sensor.kind" = "bearing" }
mixed = { "team.members" = [{ kind = "bearing" }, { kind = "range" }] }

[factors]
"team.strategy" = ["independent", "greedy"]
''')
    rows = run_study(load_study(f), tmp_path / "out", workers=1)
    assert all(r["status"] == "ok" for r in rows)
    text = write_report(tmp_path / "out").read_text()
    assert "### Cooperation within each variant" in text
    section = text.split("### Cooperation within each variant", 1)[1].split("\n\n#", 1)[0]
    table = [ln.split(" | ") for ln in section.splitlines() if ln.startswith("| - |")]
    assert sorted((c[1], c[2], c[3]) for c in table) == [("bearing", "greedy", "2"),
                                                         ("mixed", "greedy", "2")]
    for c in table:                      # a signed number of seconds, maybe its interval
        assert c[4][0] in "+-" and math.isfinite(float(c[4].split()[0]))


@pytest.mark.slow
def test_hazards_of_a_vehicle_on_streets_simulate_the_true_model():
    """On streets the hazards come from simulated vehicles of the truth's model: a footprint
    over the whole area with P_miss = 0 sees every vehicle (h = 1), footprints off the area
    none (h = 0); with real footprints, 1000 and 4000 vehicles agree within their noise, and
    the hazards are a function of the run's seed."""
    from analysis.launch.api import run_team as run_in_memory
    from analysis.search import vehicle_hazards

    sc = with_overrides(Scenario(), {"target.model": "streets", "target.start": "prior",
                                     "sensor.p_miss": 0.0, "seed": 5})
    whole = np.array([[-10.0, -10.0], [1010.0, -10.0], [1010.0, 1010.0], [-10.0, 1010.0]])
    far = whole + 5000.0
    lines = [{"poses": [[0.0, 0.0, 0.0]] * 2, "controls": [0.0, 0.0],
              "agents": [{"detected": []}, {"detected": []}]} for _ in range(5)]
    assert vehicle_hazards(sc, lines[:1], [np.stack([whole, far])]).tolist() == [1.0]
    np.testing.assert_array_equal(vehicle_hazards(sc, lines, [np.stack([far, far])] * 5),
                                  np.zeros(5))
    sc = with_overrides(sc, {"run.steps": 40, "planner.budget": 4, "planner.samples": 2,
                             "run.predictions": False, "sensor.p_miss": 0.1})
    run = run_in_memory(sc)
    a = vehicle_hazards(sc, run.records)
    b = vehicle_hazards(sc, run.records, vehicles=4000)
    assert len(a) == len(b) and np.all((a >= 0) & (a <= 1))
    k = len(a)
    assert abs(a.sum() - b.sum()) < 4 * math.sqrt(max(b.sum(), 0.01) / 1000) + 0.01
    np.testing.assert_array_equal(a, vehicle_hazards(sc, run.records))
    if run.summary["first_detection_step"] is not None:
        assert k == run.summary["first_detection_step"] + 1
