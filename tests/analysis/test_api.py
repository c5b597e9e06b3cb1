"""The Python API (analysis/launch/api.py): a run in this process, a finished run directory and a
finished study, each as an object with its config, records, summary and tables (lists of
dicts without pandas, DataFrames with it) (issue 12)."""

from __future__ import annotations

import math

import pytest

import analysis
from analysis import Scenario, load_run, load_study, run_study, run_team, with_overrides

QUICK = {"run.steps": 12, "planner.budget": 4, "planner.samples": 2,
         "run.predictions": False, "grid.width": 300.0, "grid.height": 300.0}


def test_a_run_in_this_process_and_its_directory_read_back(tmp_path):
    sc = with_overrides(Scenario(), QUICK)
    kept = run_team(sc, tmp_path / "run")
    loose = run_team(sc)
    assert loose.directory is None and kept.directory == tmp_path / "run"
    again = load_run(tmp_path / "run")
    assert again.config == sc == kept.config
    assert again.records == kept.records == loose.records          # deterministic
    assert again.summary["steps"] == 12 and len(again.records) == 12
    steps, agents = again.steps, again.agents
    rows = steps if isinstance(steps, list) else steps.to_dict("records")
    assert [r["step"] for r in rows] == list(range(12))
    r0, ln0 = rows[0], again.records[0]
    assert r0["entropy"] == pytest.approx(
        sum(a["entropy"] for a in ln0["agents"]) / len(ln0["agents"]))
    assert r0["error_m"] == pytest.approx(sum(math.dist(a["mean"], ln0["target"])
                                              for a in ln0["agents"]) / 2)
    arows = agents if isinstance(agents, list) else agents.to_dict("records")
    assert len(arows) == 24 and {a["agent"] for a in arows} == {0, 1}
    assert isinstance(arows[0]["detected"], bool)
    with pytest.raises(FileNotFoundError, match="not a run directory"):
        load_run(tmp_path)


@pytest.mark.slow
def test_a_study_run_and_read_back(tmp_path):
    from pathlib import Path

    smoke = Path(__file__).resolve().parents[2] / "studies" / "smoke.toml"
    result = run_study(smoke, tmp_path, workers=2)
    runs = result.runs if isinstance(result.runs, list) else result.runs.to_dict("records")
    assert len(runs) == 4 and all(r["status"] == "ok" for r in runs)
    assert isinstance(runs[0]["seed"], int) and isinstance(runs[0]["mean_entropy"], float)
    steps = result.steps if isinstance(result.steps, list) else \
        result.steps.to_dict("records")
    assert len(steps) == 4 * load_study(smoke).base.run.steps
    assert load_study(tmp_path).meta["name"] == result.meta["name"] == "smoke"


def test_tables_are_dataframes_with_pandas(tmp_path):
    pd = pytest.importorskip("pandas")
    run = run_team(with_overrides(Scenario(), QUICK))
    assert isinstance(run.steps, pd.DataFrame) and list(run.steps["step"]) == list(range(12))


def test_the_package_exports_the_api_lazily():
    assert set(analysis.__all__) >= {"Scenario", "run_team", "load_run", "run_study",
                                     "load_study"}
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        analysis.nope  # noqa: B018
