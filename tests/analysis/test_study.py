"""Studies: a small study end to end, its tidy tables, resumption, failed-run records and the
report."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from analysis.launch.study import config_hash, load_study, run_study
from analysis.report import write_report
from analysis.report_stats import mean_ci
from world.scenario import ConfigError

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "studies" / "smoke.toml"


def _rows(path: Path) -> list[dict]:
    with path.open() as fh:
        return list(csv.DictReader(fh))


@pytest.mark.slow
def test_smoke_study_writes_tidy_tables_and_resumes(tmp_path):
    """Every run gets a row with its factor values and seed, steps.csv a row per run and
    step; a second call resumes: nothing is run again and the tables are the same."""
    study = load_study(SMOKE)
    rows = run_study(study, tmp_path, workers=2)
    assert len(rows) == 4 and all(r["status"] == "ok" for r in rows)
    runs = _rows(tmp_path / "runs.csv")
    assert {(r["team.strategy"], r["seed"]) for r in runs} == {
        (s, str(k)) for s in ("independent", "greedy") for k in (0, 1)}
    steps = _rows(tmp_path / "steps.csv")
    assert len(steps) == 4 * study.base.run.steps
    assert {"run", "team.strategy", "seed", "step", "mean_entropy"} <= set(steps[0])
    logs = {p: p.stat().st_mtime_ns for p in (tmp_path / "runs").glob("*/steps.jsonl")}
    again = run_study(study, tmp_path, workers=2)
    assert all(r["resumed"] == 1 for r in again)
    assert {p: p.stat().st_mtime_ns for p in logs} == logs
    assert _rows(tmp_path / "runs.csv")[0]["mean_entropy"] == runs[0]["mean_entropy"]
    import json

    versions = json.loads((tmp_path / "study.json").read_text())["versions"]
    assert versions["searchtrack"] and versions["numpy"] and versions["python"]
    # a run made by another version of searchtrack is run again; the others are reused
    first = next(iter(logs)).parent / "summary.json"
    doc = json.loads(first.read_text())
    doc["versions"]["searchtrack"] = "0.0.9"
    first.write_text(json.dumps(doc))
    third = run_study(study, tmp_path, workers=2)
    assert sorted(r["resumed"] for r in third) == [0, 1, 1, 1]
    assert json.loads(first.read_text())["versions"]["searchtrack"] != "0.0.9"


@pytest.mark.slow
def test_study_runs_draw_run_png_only_when_asked(tmp_path):
    """A study's runs skip run.png (half a second each) unless the study sets run_plots =
    true; `searchtrack plot RUN` draws it afterwards from the log, up to a cut last line."""
    from analysis.launch.cli import main

    study = load_study(SMOKE)
    run_study(study, tmp_path / "plain", workers=2)
    dirs = sorted((tmp_path / "plain" / "runs").iterdir())
    assert dirs and all((d / "summary.json").exists() for d in dirs)
    assert not any((d / "run.png").exists() for d in dirs)
    text = SMOKE.read_text().replace("[study]", "[study]\nrun_plots = true", 1)
    (tmp_path / "plots.toml").write_text(text.replace('"../', f'"{SMOKE.parent}/../'))
    run_study(load_study(tmp_path / "plots.toml"), tmp_path / "plots", workers=2)
    assert all((d / "run.png").exists() for d in (tmp_path / "plots" / "runs").iterdir())
    run = dirs[0]
    log = run / "steps.jsonl"
    log.write_text(log.read_text()[:-20])            # a killed run: its last line cut short
    assert main(["plot", str(run)]) == 0
    assert (run / "run.png").read_bytes()[:4] == b"\x89PNG"
    assert main(["plot", str(tmp_path)]) == 2        # not a run directory


@pytest.mark.slow
def test_failed_run_is_recorded_and_does_not_stop_the_study(tmp_path):
    """A run that cannot write its log fails alone: its row says failed with the error, its
    directory holds error.txt, and the other runs complete."""
    study = load_study(SMOKE)
    _, _, victim = study.runs()[0]
    bad = tmp_path / "runs" / config_hash(victim) / "steps.jsonl"
    bad.mkdir(parents=True)            # a directory where the log file should go
    rows = run_study(study, tmp_path, workers=2)
    failed = [r for r in rows if r["status"] == "failed"]
    assert len(failed) == 1 and "steps.jsonl" in failed[0]["error"]
    assert (bad.parent / "error.txt").exists()
    assert sum(r["status"] == "ok" for r in rows) == 3
    report = write_report(tmp_path).read_text()
    assert "Failed runs" in report and config_hash(victim) in report
    from analysis.launch.cli import main

    assert main(["study", str(SMOKE), "--out", str(tmp_path), "--workers", "2"]) == 3


@pytest.mark.slow
def test_report_has_means_with_intervals_and_paired_differences(tmp_path):
    """REPORT.md shows a table of means with 95 % intervals and the paired differences."""
    run_study(load_study(SMOKE), tmp_path, workers=1)
    text = write_report(tmp_path).read_text()
    assert "95 % confidence" in text and "±" in text
    assert "Paired differences against `independent`" in text
    assert (tmp_path / "report_entropy.png").read_bytes()[:4] == b"\x89PNG"


def test_mean_ci_matches_student_t():
    """The interval of [1, 2, 3] is t(0.975, 2) * s / sqrt(3)."""
    m, h, n = mean_ci([1.0, 2.0, 3.0])
    assert (m, n) == (2.0, 3)
    assert h == pytest.approx(4.302652729911275 * 1.0 / 3**0.5)


@pytest.mark.parametrize(("text", "needle"), [
    ("[study]\nseeds = 0\n", "study.seeds = 0"),
    ("[study]\ntransport = 'carrier pigeon'\n", "study.transport"),
    ("[factors]\n'team.strategy' = []\n", "factors.team.strategy"),
    ("[factors]\n'team.strategy' = ['telepathy']\n", "team.strategy = 'telepathy'"),
    ("[extra]\n", "unknown table [extra]"),
    ("[study]\nrun_plots = 'yes'\n", "study.run_plots = 'yes'"),
], ids=["seeds", "transport", "empty-factor", "bad-level", "unknown-table", "run-plots"])
def test_bad_study_files_are_named(tmp_path, text, needle):
    """A bad study file raises ConfigError naming the field and the value."""
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=needle.replace("[", r"\[").replace("]", r"\]")):
        load_study(f)


@pytest.mark.processes
@pytest.mark.slow
def test_dask_executor_on_a_local_cluster(tmp_path):
    """The same runs submitted to a Dask cluster on loopback give the local tables."""
    from distributed import LocalCluster

    study = load_study(SMOKE)
    run_study(study, tmp_path / "local", workers=2)
    with LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1",
                      dashboard_address=None, processes=True) as cluster:
        address = cluster.scheduler_address.removeprefix("tcp://")
        rows = run_study(study, tmp_path / "dask", executor=f"dask://{address}")
    assert all(r["status"] == "ok" and r["resumed"] == 0 for r in rows)
    for name in ("runs", "steps"):
        local = _rows(tmp_path / "local" / f"{name}.csv")
        remote = _rows(tmp_path / "dask" / f"{name}.csv")
        drop = {"wall_s", "plan_ms_per_step", "plan_cpu_ms_per_step"}   # timings differ
        assert [{k: v for k, v in r.items() if k not in drop} for r in local] == \
            [{k: v for k, v in r.items() if k not in drop} for r in remote]


def test_unknown_executor_is_rejected(tmp_path):
    """An executor that is not dask://HOST:PORT is refused with the allowed form."""
    with pytest.raises(ConfigError, match="dask://HOST:PORT"):
        run_study(load_study(SMOKE), tmp_path, executor="slurm://x")


@pytest.mark.processes
@pytest.mark.slow
def test_smoke_study_over_zenoh_gives_the_memory_tables(tmp_path):
    """`--transport zenoh`: every run is a real distributed run (world + agent processes,
    Zenoh on loopback), and the tables equal the in-memory study's (wall-clock columns
    apart), bound checks included."""
    study = load_study(SMOKE)
    run_study(study, tmp_path / "memory", workers=1, transport="memory")
    rows = run_study(study, tmp_path / "zenoh", workers=1, transport="zenoh")
    assert all(r["status"] == "ok" for r in rows), [r["error"] for r in rows]
    assert all((tmp_path / "zenoh" / "runs" / r["run"] / "logs").is_dir() for r in rows)
    drop = {"wall_s", "plan_ms_per_step", "plan_cpu_ms_per_step"}
    for name in ("runs", "steps"):
        mem = _rows(tmp_path / "memory" / f"{name}.csv")
        zen = _rows(tmp_path / "zenoh" / f"{name}.csv")
        assert [{k: v for k, v in r.items() if k not in drop} for r in mem] == \
            [{k: v for k, v in r.items() if k not in drop} for r in zen]
    for r in rows:
        if r["team.strategy"] == "independent":
            a = (tmp_path / "memory" / "runs" / r["run"] / "bound_check.json").read_text()
            b = (tmp_path / "zenoh" / "runs" / r["run"] / "bound_check.json").read_text()
            assert a.replace(str(tmp_path / "memory"), "") == b.replace(str(tmp_path / "zenoh"),
                                                                         "")
