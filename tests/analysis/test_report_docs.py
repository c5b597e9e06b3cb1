"""The report's table of each one-factor design against its first level (the communication
study's "what each limit costs"), and ``searchtrack report DIR --docs PAGE``, which checks the
tables a page quotes from a study against the study itself."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from analysis.report import HEADLINE, _blocks, check_docs, write_report

ROOT = Path(__file__).resolve().parents[2]
# what each level adds to the mean entropy [nats], per strategy: a paired difference that is
# exact (every seed's own offset cancels), so its interval is 0 wide
COST = {"greedy": {0.0: 0.0, 1.0: 0.1, 2.5: 0.25}, "full": {0.0: 0.0, 1.0: 0.2, 2.5: 0.0}}


def _study(d: Path) -> Path:
    """A study directory with two designs: latency (3 levels) and, with two factors, a map
    the table leaves out; made-up metrics, no runs."""
    designs = {"latency": {"comms.latency": [0.0, 1.0, 2.5]},
               "map": {"comms.latency": [0.0, 1.0], "comms.bandwidth": [0.0, 500.0]}}
    rows = []
    for strategy, cost in COST.items():
        for level, extra in cost.items():
            for seed in range(4):
                rows.append({"run": f"{strategy}{level}{seed}", "design": "latency",
                             "team.strategy": strategy, "comms.latency": str(level),
                             "comms.bandwidth": "", "seed": str(seed), "status": "ok",
                             "error": "", **dict.fromkeys(HEADLINE, "1.0"),
                             "mean_entropy": repr(7.0 + 0.3 * seed + extra)})
        for seed in range(4):
            rows.append({"run": f"{strategy}map{seed}", "design": "map",
                         "team.strategy": strategy, "comms.latency": "1.0",
                         "comms.bandwidth": "500.0", "seed": str(seed), "status": "ok",
                         "error": "", **dict.fromkeys(HEADLINE, "1.0")})
    d.mkdir(parents=True)
    with (d / "runs.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    meta = {"name": "tiny", "factors": {"team.strategy": ["greedy", "full"]},
            "columns": ["design", "team.strategy", "comms.latency", "comms.bandwidth"],
            "designs": designs, "seeds": [0, 1, 2, 3], "transport": "memory"}
    (d / "study.json").write_text(json.dumps(meta))
    return d


def test_each_level_against_the_first_is_the_paired_difference(tmp_path):
    """Greedy's cells are the costs put in (0.1 and 0.25 nats, exactly: every seed's offset
    cancels in the pair), full's 0.2 and, where it costs nothing, "0"; the two-factor map
    has no row."""
    table = _blocks(write_report(_study(tmp_path / "s")).read_text())["tiny:first_level"]
    lines = table.splitlines()
    assert lines[0] == "| design: factor, levels | level 1 | level 2 |"
    assert lines[2] == ("| latency: `comms.latency` 1, 2.5 (from 0) | **+0.100 ± 0.000** / "
                        "**+0.200 ± 0.000** | **+0.250 ± 0.000** / 0 |")
    assert len(lines) == 3


def test_a_page_quoting_the_table_is_checked_against_the_study(tmp_path):
    """A page that quotes the table as the report writes it agrees; one number changed on
    the page is named, with the line the study gives; a block the report lacks is named."""
    study = _study(tmp_path / "s")
    table = _blocks(write_report(study).read_text())["tiny:first_level"]
    page = tmp_path / "page.md"
    page.write_text(f"# A page\n\n<!-- report: tiny:first_level -->\n{table}\n<!-- /report -->\n")
    assert check_docs(study, page) == []
    page.write_text(page.read_text().replace("+0.250", "+0.240"))
    (problem,) = check_docs(study, page)
    assert "line 3" in problem and "+0.240" in problem and "+0.250" in problem
    page.write_text("<!-- report: tiny:nothing_like_it -->\n| a |\n<!-- /report -->\n")
    (problem,) = check_docs(study, page)
    assert "'tiny:nothing_like_it' is not in" in problem and "tiny:first_level" in problem
    page.write_text("<!-- report: other:first_level -->\n| a |\n<!-- /report -->\n")
    (problem,) = check_docs(study, page)          # another study's table is not this one's
    assert "quotes no table of study 'tiny'" in problem


def test_a_design_of_named_levels_is_tabled_and_one_of_a_single_level_is_not(tmp_path):
    """Levels that are names (a prior) are shown as given; a design of one level (nothing to
    compare with) gets no row, and a study of such designs alone no table."""
    d = _study(tmp_path / "s")
    meta = json.loads((d / "study.json").read_text())
    rows = list(csv.DictReader((d / "runs.csv").open()))
    for r in rows:
        if r["design"] == "latency":
            r["comms.latency"] = {"0.0": "uniform", "1.0": "lkp", "2.5": "hypotheses"}[
                r["comms.latency"]]
    with (d / "runs.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    meta["designs"]["latency"] = {"comms.latency": ["uniform", "lkp", "hypotheses"]}
    meta["designs"]["single"] = {"comms.latency": ["uniform"]}
    (d / "study.json").write_text(json.dumps(meta))
    lines = _blocks(write_report(d).read_text())["tiny:first_level"].splitlines()
    assert lines[2].startswith("| latency: `comms.latency` lkp, hypotheses (from uniform) | "
                               "**+0.100 ± 0.000** / **+0.200 ± 0.000** |")
    assert len(lines) == 3
    meta["designs"] = {"single": {"comms.latency": ["uniform"]}}
    (d / "study.json").write_text(json.dumps(meta))
    assert "tiny:first_level" not in _blocks(write_report(d).read_text())


@pytest.mark.slow
def test_the_report_command_checks_a_page_and_exits_1_when_it_differs(tmp_path):
    """``searchtrack report DIR --docs PAGE``: exit 0 when the page agrees, 1 naming the
    difference when it does not, 2 naming --docs when the page is not a file."""
    study = _study(tmp_path / "s")
    table = _blocks(write_report(study).read_text())["tiny:first_level"]
    page = tmp_path / "page.md"
    page.write_text(f"<!-- report: tiny:first_level -->\n{table}\n<!-- /report -->\n")

    def report(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "analysis.launch.cli", "report",
                               str(study), *args], cwd=ROOT, capture_output=True, text=True)

    assert report("--docs", str(page)).returncode == 0
    page.write_text(page.read_text().replace("+0.100", "+0.101"))
    bad = report("--docs", str(page))
    assert bad.returncode == 1 and "+0.101" in bad.stderr and "differs from" in bad.stdout
    missing = report("--docs", str(tmp_path / "none.md"))
    assert missing.returncode == 2 and "--docs" in missing.stderr


def test_the_comms_page_quotes_the_table_in_the_reports_form():
    """docs/comms.md quotes the communication study's table in the block the report writes
    (checked against a re-run by hand: `searchtrack report results/studies/comms --docs
    docs/comms.md`; the study takes 7 min on 2 cores)."""
    block = _blocks((ROOT / "docs" / "comms.md").read_text())["comms:first_level"]
    rows = block.splitlines()
    assert rows[0].startswith("| design: factor, levels | level 1 |")
    assert [r.split(":")[0] for r in rows[2:]] == ["| latency", "| bandwidth", "| loss",
                                                   "| range"]
