"""Plotting as a library does it: the figure functions build ``matplotlib.figure.Figure``
objects and save them, never switch the caller's backend (``matplotlib.use``) and never
import pyplot (whose global figure registry would grow in a notebook)."""

from __future__ import annotations

import csv
import itertools
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from small_scenarios import small_scenario

from analysis.launch.run import run_team

ROOT = Path(__file__).resolve().parents[2]

HEADLINE = ("mean_entropy", "final_entropy", "rmse", "in_view_fraction", "bytes_sent",
            "plan_ms_per_step")


def _study(d: Path, factors: dict[str, list], bound: bool = False) -> Path:
    """A study directory as analysis/report.py reads it (study.json, runs.csv and, with
    ``bound``, the independent runs' bound_check.json), with made-up metrics: no runs."""
    rng = np.random.default_rng(0)
    rows = []
    for i, combo in enumerate(itertools.product(*factors.values())):
        for seed in range(3):
            r = {"run": f"r{i}_{seed}", "seed": str(seed), "status": "ok", "error": "",
                 **{f: str(v) for f, v in zip(factors, combo, strict=True)},
                 **{m: f"{rng.uniform(1.0, 10.0):.4f}" for m in HEADLINE}}
            rows.append(r)
            if bound and r.get("team.strategy") == "independent":
                run = d / "runs" / r["run"]
                run.mkdir(parents=True)
                checks = [{"step": k, "gap": float(rng.uniform(0, 1)),
                           "bound": float(rng.uniform(0, 1.2)), "within": bool(k % 3),
                           "within_greedy": True, "gap_greedy": float(rng.uniform(0, 1))}
                          for k in range(4)]
                (run / "bound_check.json").write_text(json.dumps({"rows": checks}))
    d.mkdir(parents=True, exist_ok=True)
    with (d / "runs.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    meta = {"name": d.name, "transport": "memory", "seeds": 3, "factors": factors}
    if bound:
        meta["bound_check"] = "independent"
    (d / "study.json").write_text(json.dumps(meta))
    return d


CODE = r"""
import json, sys
from pathlib import Path

import matplotlib

matplotlib.use("svg")           # a backend of the caller's own, as a notebook has
from matplotlib.figure import Figure

import numpy as np

from analysis.coupling_figures import CouplingSetup, coupling_figure, write_coupling_figures
from analysis.planner_figures import fig1, fig3, fig678, fig678_figure, tracking_scenario
from analysis.plots import plot_run
from analysis.replay import replay, replay_figure
from analysis.report import write_report
from analysis.report_figures import build_search_figure, search_figure
from analysis.launch.run import run_team
from world.scenario import load_scenario

d = Path(sys.argv[1])
run = d / "run"
figures = {}
sc = load_scenario(run / "config.toml")
lines = [json.loads(x) for x in (run / "steps.jsonl").read_text().splitlines() if x]
figures["plot_run"] = plot_run(sc, lines, d / "run.png")
assert replay(run, d / "run.gif") == 4
figures["replay_figure"] = replay_figure(run)
written = write_coupling_figures(d / "coupling", CouplingSetup(cells=100, offsets=11))
assert [p.name for p in written] == ["fig4_uniform.png", "fig4_uniform.csv",
                                     "fig5_gaussian.png", "fig5_gaussian.csv"]
figures["coupling_figure"] = coupling_figure(
    {"offset": np.array([0.0, 1.0]), "I": np.ones(2), "I_bound_1": np.ones(2),
     "I_bound_2": np.ones(2), "I_eq20": np.array([np.nan, 1.0])}, "t", CouplingSetup())
assert set(fig1(d, steps=5)) == {"N1", "N4"}
assert set(fig3(d)) == {"left", "right", "straight_cost"}
acc = fig678(d, seeds=1, steps=6)
assert acc["seeds"] == 1
recs = []
run_team(tracking_scenario(**{"team.agents": 2, "planner.horizon": 3, "run.steps": 5,
                              "team.strategy": "greedy", "team.coupling": "bound",
                              "planner.prediction_samples": 8}), None, progress=recs.append)
figures["fig678_figure"] = fig678_figure(recs, acc)
for name in ("A", "B"):
    assert write_report(d / name).name == "REPORT.md"
t = np.arange(0.0, 31.0)
p = 1 - np.exp(-t / 20)
curves = {"a": (t, p, 0.9 * p, np.minimum(1.1 * p, 1), (t[1:], 0.95 * p[1:])),
          "b": (t, 0.8 * p, 0.7 * p, 0.9 * p, None)}
anchor = {"ideal": np.minimum(t / 30, 1), "random": 1 - np.exp(-t / 30)}
assert search_figure(d, 0, "x = 1", curves, anchor) == "report_search_0.png"
figures["search"] = build_search_figure("x = 1", curves, anchor)
print(json.dumps({"backend": matplotlib.get_backend(),
                  "pyplot": "matplotlib.pyplot" in sys.modules,
                  "figures": {k: isinstance(v, Figure) for k, v in figures.items()}}))
"""


@pytest.mark.slow
def test_figures_keep_the_callers_backend_and_never_import_pyplot(tmp_path):
    """In a fresh interpreter with the svg backend selected, the figure functions write
    their files, return Figures where they return one, leave the backend as it was and
    never import pyplot."""
    # a Gaussian prior and lossy, delayed links: every figure has something to draw
    run_team(small_scenario({"planner.prediction_samples": 4, "target.prior": "gaussian",
                             "comms.latency": 1.5, "comms.loss": 0.3, "seed": 2}),
             tmp_path / "run")
    _study(tmp_path / "A", {"team.strategy": ["independent", "greedy"],
                            "comms.latency": [0.0, 2.0]}, bound=True)
    _study(tmp_path / "B", {"comms.latency": [0.0, 2.0], "comms.bandwidth": [0.0, 100.0]})
    proc = subprocess.run([sys.executable, "-c", CODE, str(tmp_path)], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["backend"] == "svg"
    assert out["pyplot"] is False
    assert out["figures"] == dict.fromkeys(
        ("plot_run", "replay_figure", "coupling_figure", "fig678_figure", "search"), True)
    expected = ["run.png", "run.gif", "coupling/fig4_uniform.png", "coupling/fig5_gaussian.png",
                "fig1_horizon.png", "fig3_local_optima.png", "fig678_prediction.png",
                "prediction_accuracy.json", "report_search_0.png",
                "A/REPORT.md", "A/report_entropy.png", "A/report_paired.png",
                "A/report_bound.png", "A/report_sweep.png",
                "B/REPORT.md", "B/report_entropy.png", "B/report_map.png"]
    for name in expected:
        f = tmp_path / name
        assert f.is_file() and f.stat().st_size > 0, name
        if f.suffix == ".png":
            assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    assert (tmp_path / "run.gif").read_bytes()[:6] in (b"GIF87a", b"GIF89a")


_USE = re.compile(r"matplotlib\s*\.\s*use\s*\(")
_PYPLOT = re.compile(r"^\s*(?:import\s+matplotlib\.pyplot\b|from\s+matplotlib\.pyplot\s+import\b"
                     r"|from\s+matplotlib\s+import\s+[^\n]*\bpyplot\b)"
                     r"|import_module\(\s*['\"]matplotlib\.pyplot['\"]", re.MULTILINE)


def test_no_library_module_switches_the_backend_or_imports_pyplot():
    """No module of the library (analysis/, agents/, world/, comms/) calls matplotlib.use
    or imports matplotlib.pyplot: figures are Figure objects the caller saves or shows."""
    files = [f for pkg in ("analysis", "agents", "world", "comms")
             for f in sorted((ROOT / pkg).rglob("*.py"))]
    assert len(files) > 10
    offenders = [f"{f.relative_to(ROOT)}: {what}" for f in files
                 for what, pattern in (("matplotlib.use(", _USE), ("imports pyplot", _PYPLOT))
                 if pattern.search(f.read_text(encoding="utf-8"))]
    assert offenders == []
