"""The scaling section of the report (analysis/report_scaling.py, ``study.scaling = true``):
its per-run figures and its gains against independent agents in closed form, the series of
the designs, the study file studies/scaling.toml, the redundancy measure the section reads
against its pairwise definition, and the section and its figures from a tiny real study."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from analysis.launch.study import load_study, run_study
from analysis.report import write_report
from analysis.report_scaling import gains, run_figures, series_of
from analysis.report_search import _rb_stats
from analysis.search import PASS_WINDOW, REDUNDANCY_WINDOW, footprints, search_metrics
from world.scenario import ConfigError, Scenario, dump_scenario, with_overrides

ROOT = Path(__file__).resolve().parents[2]


def _write_run(run_dir: Path, summary: dict, lines: list[dict], timings: list[dict]) -> None:
    run_dir.mkdir(parents=True)
    (run_dir / "summary.json").write_text(json.dumps(summary))
    (run_dir / "steps.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines))
    (run_dir / "timings.jsonl").write_text("".join(json.dumps(x) + "\n" for x in timings))


def test_run_figures_in_closed_form(tmp_path):
    """Four steps of three agents, one down at step 2 (11 agent records): the figures per
    agent-step are the summary's totals over 11; plan time and wall time are the means over
    the steps after the first; the optional records read as given, or NaN when absent."""
    rounds = [1, 3, 2, 2]
    lines = [{"step": k, "poses": [[0.0, 0.0, 0.0]] * 3, "plan_rounds": rounds[k],
              "agents": [{"agent": j} for j in range(3) if not (k == 2 and j == 1)]}
             for k in range(4)]
    plan = [[5.0, 5.0, 5.0], [0.01, 0.02, 0.03], [0.04, 0.05], [0.06, 0.07, 0.08]]
    timings = [{"step": k, "wall_s": [9.0, 1.0, 2.0, 3.0][k],
                "agents": [{"plan_s": s} for s in plan[k]]} for k in range(4)]
    summary = {"agents": 3, "bytes_sent": 6600, "messages_sent": 66, "messages_delivered": 99,
               "delivered_by_kind": {"plan": 33, "likelihood": 66}, "wall_s": 17.5,
               "startup_s": 0.5, "rmse_after_detection": 4.0,
               "peak_memory_mb": {"agent_mean": 150.0, "agent_max": 170.0}}
    _write_run(tmp_path / "a", summary, lines, timings)
    f = run_figures(tmp_path / "a")
    assert f["agents"] == 3 and f["agent_steps"] == 11
    assert f["plan_rounds_mean"] == 2.0 and f["plan_rounds_max"] == 3.0
    assert f["plan_ms"] == pytest.approx(1e3 * 0.36 / 8)
    assert f["wall_step_s"] == pytest.approx(2.0) and f["first_step_s"] == 9.0
    assert f["bytes_per_agent_step"] == pytest.approx(600.0)
    assert f["msgs_per_agent_step"] == pytest.approx(6.0)
    assert f["delivered_per_agent_step"] == pytest.approx(9.0)
    assert f["plan_delivered_per_agent_step"] == pytest.approx(3.0)
    assert f["likelihood_delivered_per_agent_step"] == pytest.approx(6.0)
    assert (f["run_wall_s"], f["startup_s"], f["rmse_after_detection"]) == (17.5, 0.5, 4.0)
    assert (f["peak_agent_mb"], f["peak_agent_max_mb"]) == (150.0, 170.0)
    for key in ("delivered_by_kind", "peak_memory_mb"):
        del summary[key]
    summary["rmse_after_detection"] = None              # never detected
    _write_run(tmp_path / "b", summary, [{k: v for k, v in x.items() if k != "plan_rounds"}
                                         for x in lines], timings)
    f = run_figures(tmp_path / "b")
    for key in ("plan_rounds_mean", "plan_rounds_max", "plan_delivered_per_agent_step",
                "likelihood_delivered_per_agent_step", "rmse_after_detection",
                "peak_agent_mb", "peak_agent_max_mb"):
        assert math.isnan(f[key]), key
    assert f["bytes_per_agent_step"] == pytest.approx(600.0)


def test_gains_against_independent_in_closed_form(tmp_path):
    """Constant per-step hazards h (the same in every run of a strategy): the survival is
    S_k = (1 - h)^(k+1), the restricted mean dt (1 + Σ_{k<K-1} S_k) and P(detected by K dt)
    1 - (1 - h)^K; the gains are their differences and ratios, with no spread to bootstrap."""
    k_steps, runs = 10, {}
    d = tmp_path
    cfg = dump_scenario(with_overrides(Scenario(), {"run.steps": k_steps}))
    by = {"independent": [], "greedy": [], "rsp": []}
    hz = {"independent": 0.1, "greedy": 0.2, "rsp": 0.1}
    for name in by:
        for seed in range(3):
            run = f"{name}{seed}"
            (d / "runs" / run).mkdir(parents=True)
            (d / "runs" / run / "config.toml").write_text(cfg)
            runs[run] = [hz[name]] * k_steps
            by[name].append({"run": run, "seed": str(seed)})
    rb = _rb_stats(d, by, runs, float(k_steps), [])

    def mean(h):
        return 1.0 + sum((1.0 - h) ** (k + 1) for k in range(k_steps - 1))

    def p_end(h):
        return 1.0 - (1.0 - h) ** k_steps

    g = gains(rb)
    assert set(g) == {"greedy", "rsp"}
    delta, ratio, p_ratio = (g["greedy"][k] for k in ("delta", "time_ratio", "p_ratio"))
    assert delta[0] == pytest.approx(mean(0.2) - mean(0.1))
    assert ratio[0] == pytest.approx(mean(0.2) / mean(0.1))
    assert p_ratio[0] == pytest.approx(p_end(0.2) / p_end(0.1))
    for x in (delta, ratio, p_ratio):                  # identical runs: a degenerate interval
        assert x[1] == pytest.approx(x[0]) and x[2] == pytest.approx(x[0])
    assert g["rsp"]["delta"][0] == pytest.approx(0.0)
    assert g["rsp"]["time_ratio"][0] == pytest.approx(1.0)


def test_series_of_the_designs():
    """Designs of one team size each join a series named without their number; a design
    sweeping the team size (or not setting it) is a series of its own."""
    designs = {"density_2": {"team.agents": [2], "grid.width": [1000.0]},
               "density_64": {"team.agents": [64]}, "area_1km2": {"team.agents": [2, 4]},
               "other": {"comms.latency": [0.0]}, "m8": {"team.agents": [8]}}
    assert series_of(designs) == {"density_2": "density", "density_64": "density",
                                  "area_1km2": "area_1km2", "other": "other", "m8": "m"}


@pytest.mark.slow
def test_the_scaling_study_file():
    """studies/scaling.toml: four strategies; about 0.5 km² a UAV for M = 2 .. 64 on squares
    of whole 10 m, and M = 2 .. 32 on 1 km²; the 1 km², M = 2 runs are the same in both
    sweeps (run once); a search study with the scaling section."""
    study = load_study(ROOT / "studies" / "scaling.toml")
    assert study.scaling and study.search
    assert sorted(study.variants) == ["adaptive", "greedy", "independent", "rsp"]
    sides = {}
    for name, f in study.designs.items():
        if name.startswith("density_"):
            (m,), (w,), (h,) = f["team.agents"], f["grid.width"], f["grid.height"]
            assert w == h and w % 10 == 0 and abs(w - math.sqrt(m * 0.5e6)) <= 5.0
            sides[m] = w
    assert sorted(sides) == [2, 4, 8, 16, 32, 64]
    assert study.designs["area_1km2"] == {"team.agents": [2, 4, 8, 16, 32],
                                          "grid.width": [1000.0], "grid.height": [1000.0]}
    runs = study.runs()
    assert len(runs) == 11 * 4 * len(study.seeds)
    from analysis.launch.study import config_hash

    assert len({config_hash(sc) for _, _, sc in runs}) == 10 * 4 * len(study.seeds)
    sc = runs[0][2]
    assert (sc.team.formation, sc.grid.cell, sc.target.start, sc.run.stop_after_detection,
            sc.planner.budget, sc.planner.samples) == ("grid", 10.0, "prior", 20, 16, 8)


def test_a_bad_scaling_flag_is_named(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('[study]\nname = "x"\nscaling = "yes"\n')
    with pytest.raises(ConfigError, match=r"study\.scaling = 'yes': must be true or false"):
        load_study(f)


def test_redundancy_equals_its_pairwise_definition():
    """search_metrics' redundancy (per cell, a count of the UAVs that see it now or lately)
    against the definition written pairwise: of each searching UAV's new ground, the part it
    saw 10 to 60 s before or any teammate sees now or saw in the last 60 s; five UAVs on
    random turning flights over 600 m, one of them down at some steps."""
    from analysis.search import _cells

    m = 5
    sc = with_overrides(Scenario(), {"team.agents": m, "grid.width": 600.0,
                                     "grid.height": 600.0, "grid.cell": 10.0})
    rng = np.random.default_rng(3)
    pos, hd = rng.uniform(0, 600, (m, 2)), rng.uniform(-3, 3, m)
    lines = []
    for k in range(50):
        hd += rng.normal(0, 0.3, m)
        pos += 20 * np.c_[np.cos(hd), np.sin(hd)]
        line = {"step": k, "poses": [[float(x), float(y), float(h)]
                                     for (x, y), h in zip(pos, hd, strict=True)],
                "controls": rng.uniform(-0.2, 0.2, m).tolist(),
                "agents": [{"detected": []} for _ in range(m)]}
        if k % 7 == 3:
            line["down"] = [1]
        lines.append(line)
    g = sc.grid
    xs = g.x0 + (np.arange(g.nx) + 0.5) * g.cell
    ys = g.y0 + (np.arange(g.ny) + 0.5) * g.cell
    last = np.full((m, g.ny, g.nx), -np.inf)
    swept = redundant = 0
    for line, fp in zip(lines, footprints(sc, lines), strict=True):
        k, up = line["step"], [j for j in range(m) if j not in line.get("down", [])]
        masks = [_cells(fp[j], xs, ys, g) if j in up else np.zeros((g.ny, g.nx), bool)
                 for j in range(m)]
        for j in up:
            new = masks[j] & ~(last[j] >= k - PASS_WINDOW)
            seen = last[j] >= k - REDUNDANCY_WINDOW
            for i in range(m):
                if i != j:
                    seen = seen | masks[i] | (last[i] >= k - REDUNDANCY_WINDOW)
            swept += int(new.sum())
            redundant += int((new & seen).sum())
        for j in range(m):
            last[j][masks[j]] = k
    got = search_metrics(sc, lines)["redundancy"]
    assert redundant > 0 and got == redundant / swept


TINY = '''
[study]
name = "tiny_scaling"
seeds = 2
transport = "memory"
search = true
scaling = true

[base]
"run.steps" = 6
"run.stop_after_detection" = 2
"run.predictions" = false
"target.start" = "prior"
"planner.budget" = 4
"planner.samples" = 2
"grid.cell" = 10.0
"team.formation" = "grid"

[variants]
independent = { "team.strategy" = "independent" }
greedy = { "team.strategy" = "greedy" }
rsp = { "team.strategy" = "rsp" }

[[designs]]
name = "density_2"
factors = { "team.agents" = [2], "grid.width" = [300.0], "grid.height" = [300.0] }

[[designs]]
name = "density_4"
factors = { "team.agents" = [4], "grid.width" = [420.0], "grid.height" = [420.0] }

[[designs]]
name = "area"
factors = { "team.agents" = [2, 4], "grid.width" = [300.0], "grid.height" = [300.0] }
'''


@pytest.mark.slow
def test_scaling_section_of_a_tiny_study(tmp_path):
    """A real study (in this process): the section has a detection and a cost table per
    series, every strategy against independent agents at each M, the study's cost, the
    per-run table and both figures; independent agents plan in one round a step, greedy in
    at most M, rsp in at most its four partitions."""
    f = tmp_path / "s.toml"
    f.write_text(TINY)
    rows = run_study(load_study(f), tmp_path / "out", workers=1)
    assert all(r["status"] == "ok" for r in rows)
    out = tmp_path / "out"
    assert json.loads((out / "study.json").read_text())["scaling"] is True
    text = write_report(out).read_text()
    section = text.split("## Scaling: against the team size M", 1)[1]
    for series in ("density", "area"):
        assert f"### Detection and tracking: {series}" in section
        assert f"### Costs: {series}" in section
    gain_rows = [ln.split(" | ") for ln in section.split("### Against independent agents", 1)[1]
                 .split("###", 1)[0].splitlines() if ln.startswith(("| density", "| area"))]
    assert sorted((c[0][2:], c[1], c[2].removesuffix(" †")) for c in gain_rows) == sorted(
        (s, m, strat) for s in ("density", "area") for m in ("2", "4")
        for strat in ("greedy", "rsp"))
    undetected = {}                         # (series, M, strategy) -> runs still searching
    for series in ("density", "area"):
        table = section.split(f"### Detection and tracking: {series}", 1)[1].split("###", 1)[0]
        for ln in table.splitlines():
            c = ln.split(" | ")
            if ln.startswith("| ") and c[0][2:].isdigit():
                undetected[(series, c[0][2:], c[1])] = int(c[3])
    for c in gain_rows:                     # a signed number of seconds, maybe its interval
        assert c[4][0] in "+-" and math.isfinite(float(c[4].split()[0]))
        key = (c[0][2:], c[1])
        biased = min(undetected[(*key, c[2].removesuffix(" †"))],
                     undetected[(*key, "independent")]) == 0
        assert c[2].endswith(" †") == biased
    assert "In all: 18 distinct runs" in section
    for name in ("report_scaling_gain.png", "report_scaling_cost.png"):
        assert (out / name).is_file() and f"![{name}]({name})" in section
    with (out / "scaling.csv").open() as fh:
        table = list(csv.DictReader(fh))
    assert len(table) == len(rows) == 24
    for r in table:
        m, rounds = int(r["agents"]), float(r["plan_rounds_max"])
        assert {"independent": rounds == 1, "greedy": 1 <= rounds <= m,
                "rsp": 1 <= rounds <= 4}[r["variant"]]
        assert float(r["bytes_per_agent_step"]) > 0 and float(r["plan_ms"]) > 0
        assert int(r["agent_steps"]) % m == 0
    # in-process runs count their deliveries by kind, and record no process memory
    assert "(plan / likelihood)" in section and "peak / agent process" not in section
    for f in (out / "runs").glob("*/summary.json"):  # what runs record when they count them
        summary = json.loads(f.read_text())
        summary["delivered_by_kind"] = {"plan": 4, "likelihood": 8}
        summary["peak_memory_mb"] = {"agent_mean": 150.0, "agent_max": 160.0}
        f.write_text(json.dumps(summary))
    section = write_report(out).read_text().split("## Scaling", 1)[1]
    assert "delivered / agent-step (plan / likelihood)" in section
    assert "| peak / agent process [MB] (largest) |" in section and "| 150 ± 0 (160) |" in section
