"""The cheap documented studies, re-run from scratch, give exactly the tables their pages
quote (docs/provenance.md, "Keeping a table true"): the smoke study's paired table in
docs/python-api.md and the quick strategies study's paired, adaptive-against-greedy and
bound tables in docs/strategies-study.md. A change that alters their decisions fails here
until the study is re-run and its page updated (with its caption's commit)."""

from __future__ import annotations

from pathlib import Path

import pytest

from analysis.launch.api import run_study
from analysis.report import _blocks, check_docs

ROOT = Path(__file__).resolve().parents[2]

DOCUMENTED = [("smoke", "python-api.md", {"smoke:paired"}),
              ("strategies_quick", "strategies-study.md",
               {"strategies_quick:paired", "strategies_quick:paired-vs-greedy",
                "strategies_quick:bound"})]


@pytest.mark.slow
@pytest.mark.parametrize(("study", "page", "blocks"), DOCUMENTED, ids=[d[0] for d in DOCUMENTED])
def test_a_documented_study_rerun_gives_its_pages_tables(tmp_path, study, page, blocks):
    doc = ROOT / "docs" / page
    assert blocks <= set(_blocks(doc.read_text())), f"{page} quotes fewer tables of {study}"
    run_study(ROOT / "studies" / f"{study}.toml", tmp_path / study, workers=1)
    assert check_docs(tmp_path / study, doc) == []
