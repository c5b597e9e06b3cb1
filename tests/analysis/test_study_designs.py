"""Study files with variants, several designs and the bound check: the runs they expand to,
shared runs done once, and the report's bound section and sweep figures."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from analysis.launch.study import load_study, run_study
from analysis.report import write_report
from world.scenario import ConfigError

ROOT = Path(__file__).resolve().parents[2]

STUDY = """
[study]
name = "designs"
base = "{base}"
seeds = 2
bound_check = "independent"
bound_check_every = 2

[base]
"run.steps" = 4
"grid.width" = 300.0
"grid.height" = 300.0
"planner.budget" = 6
"planner.samples" = 2
"planner.prediction_samples" = 4
"target.start" = "fixed"
"target.start_x" = 150.0
"target.start_y" = 150.0
"target.prior" = "gaussian"
"team.start_y" = 60.0
"team.spacing" = 80.0
"run.predictions" = false

[variants]
independent = {{ "team.strategy" = "independent" }}
surfing = {{ "team.strategy" = "independent", "planner.horizon" = 1 }}

[[designs]]
name = "latency"
factors = {{ "comms.latency" = [0.0, 2.0] }}

[[designs]]
name = "map"
factors = {{ "comms.latency" = [0.0, 2.0], "comms.loss" = [0.0, 0.5] }}
"""


def _rows(path: Path) -> list[dict]:
    with path.open() as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def study_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("designs")
    f = d / "designs.toml"
    f.write_text(STUDY.format(base=(ROOT / "scenarios" / "default.toml").as_posix()))
    study = load_study(f)
    rows = run_study(study, d / "out", workers=2)
    return study, rows, d / "out"


def test_designs_and_variants_expand_and_share_runs(study_dir):
    """2 variants x (2 + 4 design points) x 2 seeds = 24 rows; the latency design's points
    are also points of the map design, so only 16 distinct runs exist, each run once."""
    study, rows, out = study_dir
    assert study.columns == ["design", "variant", "comms.latency", "comms.loss"]
    assert len(rows) == 24 and all(r["status"] == "ok" for r in rows)
    assert len({r["run"] for r in rows}) == 16
    assert len(list((out / "runs").glob("*/summary.json"))) == 16
    table = _rows(out / "runs.csv")
    assert {r["design"] for r in table} == {"latency", "map"}
    assert {r["variant"] for r in table} == {"independent", "surfing"}
    shared = next(r for r in table if r["design"] == "latency" and r["comms.latency"] == "2.0"
              and r["variant"] == "surfing" and r["seed"] == "1")
    twin = next(r for r in table if r["design"] == "map" and r["comms.latency"] == "2.0"
            and r["comms.loss"] == "0.0" and r["variant"] == "surfing" and r["seed"] == "1")
    assert shared["run"] == twin["run"] and shared["mean_entropy"] == twin["mean_entropy"]
    assert shared["comms.loss"] == ""            # not a factor of that design
    steps = _rows(out / "steps.csv")
    assert len(steps) == 24 * 4


def test_a_design_can_run_a_subset_of_the_variants(tmp_path):
    """designs.<name>.variants restricts that design to the named variants; the others run
    every variant."""
    f = tmp_path / "subset.toml"
    f.write_text(STUDY.format(base=(ROOT / "scenarios" / "default.toml").as_posix())
                 + 'variants = ["surfing"]\n')
    runs = load_study(f).runs()
    assert {c["variant"] for c, _, _ in runs if c["design"] == "map"} == {"surfing"}
    assert {c["variant"] for c, _, _ in runs if c["design"] == "latency"} == {
        "independent", "surfing"}
    assert len(runs) == 2 * 2 * 2 + 1 * 4 * 2


def test_bound_check_runs_on_the_named_variant_only(study_dir):
    """Every independent (horizon 3) run has its bound check; surfing runs have none."""
    _, rows, out = study_dir
    for r in rows:
        has = (out / "runs" / r["run"] / "bound_check.json").exists()
        assert has == (r["variant"] == "independent")


@pytest.mark.slow
def test_report_has_the_bound_check_and_a_figure_per_design(study_dir):
    """REPORT.md: paired differences between variants, the bound section with its fraction,
    a line figure for the one-factor design and a map for the two-factor one."""
    _, _, out = study_dir
    text = write_report(out).read_text()
    assert "Paired differences against `independent`" in text
    assert "The coupling bound, step by step" in text and "gap ≤ bound" in text
    for name in ("report_latency.png", "report_map.png", "report_bound.png"):
        assert f"]({name})" in text
        assert (out / name).read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize(("text", "needle"), [
    ("[variants]\nx = 3\n", "variants.x = 3"),
    ("[variants]\nx = {}\n", "variants.x"),
    ("[variants]\nx = { 'team.agents' = 0 }\n", "variant 'x'"),
    ("[[designs]]\nfactors = {}\n", "designs[0]: needs a name"),
    ("[[designs]]\nname = 'a'\nfactors = { 'comms.loss' = 0.1 }\n", "designs.a.factors"),
    ("[[designs]]\nname = 'a'\n[[designs]]\nname = 'a'\n", "used twice"),
    ("[variants]\nv = { 'team.agents' = 2 }\n[[designs]]\nname = 'a'\nvariants = ['w']\n",
     "designs.a.variants = ['w']"),
    ("[study]\nbound_check = 'telepathy'\n", "study.bound_check = 'telepathy'"),
    ("[study]\nbound_check_every = 0\n", "study.bound_check_every = 0"),
], ids=["variant-not-table", "variant-empty", "variant-bad-value", "design-no-name",
        "design-bad-levels", "design-twice", "design-variants",
        "bound-check-name", "bound-check-every"])
def test_bad_variants_and_designs_are_named(tmp_path, text, needle):
    """A bad variant, design or bound-check field raises ConfigError naming it."""
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=needle.replace("[", r"\[").replace("]", r"\]")):
        load_study(f)


@pytest.mark.slow
@pytest.mark.parametrize("path", sorted((ROOT / "studies").glob("*.toml")),
                         ids=lambda p: p.stem)
def test_every_shipped_study_file_loads(path):
    """Every study file in studies/ parses, and every one of its runs is a valid scenario."""
    study = load_study(path)
    assert study.runs()


@pytest.mark.slow
def test_bench_study_reports_runs_per_hour(tmp_path):
    """`searchtrack bench study` times whole seeds of a study and writes runs per hour (the
    figure itself is the benchmark's business, not a test's)."""
    import json
    import subprocess
    import sys

    out = tmp_path / "bench.json"
    res = subprocess.run([sys.executable, "-m", "analysis.launch.cli", "bench", "study", "--study",
                          str(ROOT / "studies" / "smoke.toml"), "--runs", "2", "--workers",
                          "1", "--transports", "memory", "--json", str(out)],
                         capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert res.returncode == 0, res.stderr
    assert "runs/hour" in res.stdout
    row = json.loads(out.read_text())["rows"][0]
    assert row["runs"] == 2 and row["failed"] == 0 and row["runs_per_hour"] > 0


@pytest.mark.slow
def test_bound_check_may_name_a_strategy_of_variants():
    """With variants (e.g. sensor mixes), ``bound_check`` may name a strategy factor level:
    the two-agent runs of that strategy are checked, in every variant."""
    study = load_study(ROOT / "studies" / "mixed_teams.toml")
    checked = {(c["variant"], c["team.strategy"]) for c, _, sc in study.runs()
               if study.checks_bound(c, sc)}
    assert checked == {(v, "independent") for v in ("bearing-2", "range-2", "mixed-2")}
