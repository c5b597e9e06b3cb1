"""The command line: the coupling figures it writes, and its handling of bad input."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from analysis.launch.cli import main

ROOT = Path(__file__).resolve().parents[2]


def _read_csv(path: Path) -> dict[str, np.ndarray]:
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


@pytest.fixture(scope="module")
def coupling_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("coupling")
    assert main(["figures", "coupling", "--out", str(out), "--cells", "200"]) == 0
    return out


@pytest.mark.parametrize("stem", ["fig4_uniform", "fig5_gaussian"])
def test_coupling_figures_written(coupling_dir: Path, stem: str) -> None:
    """`figures coupling` writes a non-empty PNG and a CSV for each figure."""
    png = coupling_dir / f"{stem}.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert png.stat().st_size > 10_000
    assert (coupling_dir / f"{stem}.csv").exists()


@pytest.mark.parametrize("stem", ["fig4_uniform", "fig5_gaussian"])
def test_coupling_curves_are_the_papers(coupling_dir: Path, stem: str) -> None:
    """The bound lies above I everywhere, strictly where the ranges overlap, and the two meet
    at the Eq. 20 value once the ranges are disjoint (P_miss = 0)."""
    c = _read_csv(coupling_dir / f"{stem}.csv")
    assert np.all(c["I"] >= -1e-12)
    for bound in ("I_bound_1", "I_bound_2"):
        assert np.all(c[bound] >= c["I"] - 1e-8)
    overlap = c["overlap"] > 0.5
    assert np.all(c["I_bound_1"][overlap] > c["I"][overlap] + 1e-3)
    disjoint = np.isfinite(c["I_eq20"])
    assert disjoint.sum() >= 10
    np.testing.assert_allclose(c["I"][disjoint], c["I_eq20"][disjoint], atol=1e-8)
    np.testing.assert_allclose(c["I_bound_1"][disjoint], c["I_eq20"][disjoint], atol=1e-8)
    # information falls as the ranges slide apart
    assert c["I"][0] > c["I"][-1] > 0


@pytest.mark.parametrize(("argv", "needle"), [
    (["figures", "coupling", "--p-miss", "1.5"], "--p-miss = 1.5"),
    (["figures", "coupling", "--sigma", "-1"], "--sigma = -1.0"),
    (["config", "--scenario", "does-not-exist.toml"], "does-not-exist.toml"),
    (["sim", "--steps", "1", "--set", "planner.terminal=fast"],
     "planner.terminal = 'fast': must be one of 'none', 'reach'"),
    (["sim", "--steps", "1", "--set", "planner.terminl=reach"], "unknown field 'planner.terminl'"),
    (["sim", "--steps", "1", "--set", "reach"], "--set 'reach': must be section.field=value"),
], ids=["p-miss", "sigma", "missing-scenario", "set-bad-value", "set-unknown", "set-no-equals"])
def test_bad_values_are_named(argv: list[str], needle: str, capsys) -> None:
    """A bad CLI value exits 2 with a message naming the option and the value."""
    assert main(argv) == 2
    assert needle in capsys.readouterr().err


def test_bad_scenario_value(tmp_path: Path, capsys) -> None:
    """A bad scenario value is reported with its dotted field, value and allowed range."""
    bad = tmp_path / "bad.toml"
    bad.write_text("[sensor]\np_miss = 1.5\n")
    assert main(["config", "--scenario", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "sensor.p_miss = 1.5" in err and "[0, 1)" in err


def test_console_script_runs() -> None:
    """The installed entry point answers --help (the package is importable as installed)."""
    out = subprocess.run([sys.executable, "-m", "analysis.launch.cli", "--help"], cwd=ROOT,
                         capture_output=True, text=True, check=True)
    assert "figures" in out.stdout and "bench" in out.stdout


def test_default_scenario_round_trips() -> None:
    """scenarios/default.toml holds the built-in defaults."""
    from world.scenario import Scenario, load_scenario

    assert load_scenario(ROOT / "scenarios" / "default.toml") == Scenario()


def test_version_and_the_records_of_what_a_result_was_made_with(tmp_path, capsys):
    """``--version`` prints the package's version; a run's summary.json records it with the
    git commit (in a checkout) and the versions of Python and the libraries (issue 12)."""
    import json
    from importlib import metadata

    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"searchtrack {metadata.version('searchtrack')}"
    assert main(["sim", "--steps", "2", "--set", "planner.budget=4", "--out",
                 str(tmp_path / "run")]) == 0
    v = json.loads((tmp_path / "run" / "summary.json").read_text())["versions"]
    assert v["searchtrack"] == metadata.version("searchtrack")
    assert v["numpy"] == np.__version__ and v["eclipse-zenoh"] and v["msgpack"] and v["python"]
    assert v["git_commit"] is None or len(v["git_commit"].split("+")[0]) == 40


@pytest.mark.slow
def test_a_run_is_never_overwritten_silently(tmp_path, monkeypatch, capsys):
    """The default output is a new results/runs/<time>-s<seed> each time (results/latest
    points to the newest), so two runs keep both; --out onto an earlier run is refused
    naming it (exit 2) unless --overwrite, which clears it first (no stale logs); a folder
    that is not a run's is never cleared (issue 12)."""
    monkeypatch.chdir(tmp_path)
    quick = ["--steps", "2", "--set", "planner.budget=4"]
    assert main(["sim", *quick]) == 0
    assert main(["sim", *quick]) == 0
    runs = sorted((tmp_path / "results" / "runs").iterdir())
    assert len(runs) == 2 and all((r / "steps.jsonl").exists() for r in runs)
    latest = tmp_path / "results" / "latest"
    assert latest.is_symlink() and latest.resolve() == runs[-1].resolve()
    out = tmp_path / "mine"
    assert main(["sim", *quick, "--out", str(out)]) == 0
    (out / "logs").mkdir()
    (out / "logs" / "stale.log").write_text("from before")
    capsys.readouterr()
    assert main(["sim", *quick, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"--out {out}: holds an earlier run" in err and "--overwrite" in err
    assert main(["sim", *quick, "--out", str(out), "--overwrite"]) == 0
    assert not (out / "logs" / "stale.log").exists()
    other = tmp_path / "notes"
    other.mkdir()
    (other / "thesis.tex").write_text("keep me")
    assert main(["sim", *quick, "--out", str(other), "--overwrite"]) == 2
    assert (other / "thesis.tex").read_text() == "keep me"


def test_help_shows_defaults_allowed_values_and_examples(capsys):
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    out = " ".join(capsys.readouterr().out.split())       # as if unwrapped
    assert "built in: 2" in out and "{independent,greedy,full" in out
    assert "examples:" in out and "searchtrack run --resume" in out
    assert "(default 3; 0: a dead agent fails the run)" in out


@pytest.mark.slow
def test_sim_timeout_stops_the_run_with_exit_4_and_keeps_its_log(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["sim", "--steps", "100000", "--set", "planner.budget=4", "--timeout", "2",
                 "--out", str(out)]) == 4
    assert "timeout at step" in capsys.readouterr().err
    lines = (out / "steps.jsonl").read_text().splitlines()
    assert lines and not (out / "summary.json").exists()


@pytest.mark.slow
def test_study_set_changes_the_base_and_refuses_a_factor(tmp_path, capsys):
    import json

    smoke = ROOT / "studies" / "smoke.toml"
    assert main(["study", str(smoke), "--out", str(tmp_path), "--workers", "2",
                 "--set", "run.steps=3"]) == 0
    runs = list((tmp_path / "runs").glob("*/config.toml"))
    assert runs and all("steps = 3" in r.read_text() for r in runs)
    assert json.loads((tmp_path / "study.json").read_text())["rows"] == 4
    capsys.readouterr()
    assert main(["study", str(smoke), "--out", str(tmp_path), "--set",
                 "team.strategy=full"]) == 2
    assert "--set team.strategy: a factor of this study" in capsys.readouterr().err


def test_set_gives_a_team_of_different_members(tmp_path, capsys):
    """``--set team.members=[...]`` (a TOML list of inline tables) makes a mixed team, the
    run's config.toml lists its members; a bad member is refused by index and field."""
    from world.scenario import load_scenario

    out = tmp_path / "mixed"
    assert main(["sim", "--steps", "2", "--out", str(out), "--set",
                 'team.members=[{kind = "range", sigma = 4.0}, {speed = 25.0}]']) == 0
    members = load_scenario(out / "config.toml").team.members
    assert [(m.kind, m.sigma, m.speed) for m in members] == [("range", 4.0, 20.0),
                                                             ("bearing", 0.05, 25.0)]
    assert main(["sim", "--steps", "2", "--out", str(tmp_path / "bad"), "--set",
                 'team.members=[{kind = "sonar"}, {}]']) == 2
    assert "team.members[0].kind = 'sonar'" in capsys.readouterr().err
