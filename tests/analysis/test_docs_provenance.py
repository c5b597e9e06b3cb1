"""Every results table and figure of the README and docs/ says where it comes from
(docs/provenance.md): a caption "Measured with `COMMAND` at commit C (searchtrack V)" next
to it, C a commit of this repository, V the package's version at C, the study file the
command names present, and, when C lacks a change listed under "Changes that altered
decisions" (measured before it, or on a branch without it), the caption names that change
(the table is marked stale)."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
CAPTION = re.compile(r"[Mm]easured\s+with\s+`(?P<command>[^`]+)`\s+at\s+commit\s+"
                     r"(?P<commit>[0-9a-f]{7,40})\s+\(searchtrack\s+(?P<version>\d+\.\d+\.\d+)\)")
MARKER = re.compile(r"^\s*<!--.*-->\s*$")     # a report block's markers: part of its table

# Tables that hold no measurement, by page and the start of their header row, each with why.
REFERENCE_TABLES = {
    ("README.md", "| question |"): "the results in one table: each row quotes its page, whose "
                                   "captions date it; its 'measured at' names their commits "
                                   "(test_the_readme_results_name_their_commits)",
    ("README.md", "| package |"): "what each package holds",
    ("README.md", "| page |"): "the map of the docs",
    ("EQUATIONS.md", "| theirs |"): "names in the paper against the code's",
    ("EQUATIONS.md", "| quantity |"): "the paper's parameters against the defaults",
    ("STRATEGIES.md", "| strategy |"): "what each strategy does",
    ("STRATEGIES.md", "| method |"): "the strategy contract's methods",
    ("STRATEGIES.md", "| component |"): "the cost components",
    ("commands.md", "| command |"): "the commands",
    ("live-view.md", "| Foxglove topic |"): "the topics",
    ("live-view.md", "| ROS 2 topic |"): "the topics",
    ("python-api.md", "| package |"): "what each package holds",
    ("two-hosts.md", "| on host A |"): "the files to copy",
    ("provenance.md", "| commit |"): "the changes that altered decisions",
}


def _items(page: Path):
    """Each results table and figure of ``page``: (line number, kind, the text around it: its
    own lines, the paragraph just before and the paragraph just after)."""
    lines = page.read_text().splitlines()

    def paragraph_before(i):          # the non-blank lines just above line i (skipping blanks)
        k = i - 1
        while k >= 0 and not lines[k].strip():
            k -= 1
        start = k
        while start >= 0 and lines[start].strip():
            start -= 1
        return lines[start + 1:k + 1]

    def paragraph_after(j):           # the non-blank lines from line j on (skipping blanks)
        k = j
        while k < len(lines) and not lines[k].strip():
            k += 1
        end = k
        while end < len(lines) and lines[end].strip():
            end += 1
        return lines[k:end]

    i = 0
    while i < len(lines):
        if lines[i].lstrip().startswith("|"):     # a table, also one indented in a list
            j = i
            while j < len(lines) and lines[j].lstrip().startswith("|"):
                j += 1
            header = lines[i].lstrip().split("|")[1].strip()
            if not any((page.name, header) == (name, head.split("|")[1].strip())
                       for name, head in REFERENCE_TABLES):
                top, end = i, j
                while top > 0 and MARKER.match(lines[top - 1]):
                    top -= 1
                while end < len(lines) and MARKER.match(lines[end]):
                    end += 1
                yield i + 1, "table", "\n".join([*paragraph_before(top), *lines[i:j],
                                                 *paragraph_after(end)])
            i = j
            continue
        if re.search(r"\]\([^)]*img/[^)]+\.(?:png|gif|svg)\)", lines[i]):   # shown or linked
            j = i + 1
            while j < len(lines) and lines[j].strip():
                j += 1
            yield i + 1, "figure", "\n".join([*paragraph_before(i), *lines[i:j],
                                              *paragraph_after(j)])
        i += 1


def _captions():
    for page in PAGES:
        for line, kind, text in _items(page):
            yield page, line, kind, text, [
                {k: " ".join(v.split()) for k, v in m.groupdict().items()}
                for m in CAPTION.finditer(text)]


def test_every_results_table_and_figure_has_a_caption():
    missing = [f"{p.relative_to(ROOT)}:{line} ({kind})" for p, line, kind, _, c in _captions()
               if not c]
    assert not missing, ("results without a 'Measured with `COMMAND` at commit C "
                         "(searchtrack V)' caption (docs/provenance.md): " + ", ".join(missing))


def test_the_reference_tables_exist():
    """An exemption whose table is gone is removed, not left to excuse a new one."""
    heads = {(p.name, line.lstrip().split("|")[1].strip()) for p in PAGES
             for line in p.read_text().splitlines() if line.lstrip().startswith("|")}
    stale = [k for k in REFERENCE_TABLES if (k[0], k[1].split("|")[1].strip()) not in heads]
    assert not stale


def test_each_caption_names_a_study_file_that_exists():
    for page, line, _, _, captions in _captions():
        for c in captions:
            for study in re.findall(r"studies/[\w.-]+\.toml|scenarios/[\w.-]+\.toml",
                                    c["command"]):
                assert (ROOT / study).exists(), f"{page.name}:{line}: {study} does not exist"
            assert c["command"].split()[0] in {"searchtrack", "make"}, \
                f"{page.name}:{line}: {c['command']!r} is not a searchtrack or make command"


def _git(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True,
                          check=False)


@pytest.fixture(scope="module")
def history():
    if _git("rev-parse", "--git-dir").returncode != 0:
        pytest.skip("not a git checkout: the captions' commits cannot be looked up")
    if _git("rev-parse", "--is-shallow-repository").stdout.strip() == "true":
        pytest.skip("a shallow clone: the captions' commits may be outside it")
    return _git


def _decisions() -> list[dict]:
    text = (ROOT / "docs" / "provenance.md").read_text()
    block = text.split("<!-- decisions -->")[1].split("<!-- /decisions -->")[0]
    rows = [line for line in block.strip().splitlines()[2:] if line.startswith("|")]
    return [dict(zip(("commit", "date", "what", "runs"),
                     (c.strip() for c in row.strip("|").split("|")), strict=True))
            for row in rows]


def test_each_caption_commit_and_version_are_the_repositorys(history):
    for page, line, _, _, captions in _captions():
        for c in captions:
            where = f"{page.relative_to(ROOT)}:{line}"
            assert history("cat-file", "-e", c["commit"] + "^{commit}").returncode == 0, \
                f"{where}: commit {c['commit']} is not in this repository"
            toml = history("show", f"{c['commit']}:pyproject.toml").stdout
            version = re.search(r'^version = "([^"]+)"', toml, re.M).group(1)
            assert c["version"] == version, \
                f"{where}: searchtrack {c['version']}, but {c['commit']} is {version}"


def test_a_caption_measured_before_a_decision_change_names_it(history):
    changes = _decisions()
    assert changes and all(history("cat-file", "-e", d["commit"] + "^{commit}").returncode
                           == 0 for d in changes)
    stale = []
    for page, line, _, text, captions in _captions():
        for c in captions:
            for d in changes:
                # measured without the change: it is not in C's history (C before it, or
                # on a branch that did not have it)
                without = history("merge-base", "--is-ancestor", d["commit"],
                                  c["commit"]).returncode != 0
                if without and d["commit"] not in text:
                    stale.append(f"{page.relative_to(ROOT)}:{line}: measured at "
                                 f"{c['commit']}, without {d['commit']} ({d['what']})")
    assert not stale, "re-run these studies, or name the change in the caption: " + \
        "; ".join(stale)


def test_the_caption_check_finds_a_table_without_one(tmp_path):
    page = tmp_path / "page.md"
    page.write_text("Text.\n\n| a | b |\n|---|---|\n| 1.0 ± 0.1 | 2 |\n\nMore text.\n\n"
                    "![x](img/x.png)\n\n*Measured with `searchtrack study studies/smoke.toml` "
                    "at commit 0e584dd (searchtrack 0.2.0).*\n")
    found = [(kind, bool(CAPTION.search(text))) for _, kind, text in _items(page)]
    assert found == [("table", False), ("figure", True)]


def test_the_readme_results_name_their_commits(history):
    """Each row of the README's results table names, under "measured at", the commits its
    figures were measured at (or says it is a test), each one a commit of this repository
    that a caption of its page names."""
    lines = [ln for ln in (ROOT / "README.md").read_text().splitlines()
             if ln.startswith("| ")]
    header = next(ln for ln in lines if ln.startswith("| question |"))
    cols = [c.strip() for c in header.strip("|").split("|")]
    assert cols == ["question", "headline figures", "measured at", "page"]
    rows = [ln for ln in lines[lines.index(header) + 1:]
            if ln.count("|") == 5 and "docs/" in ln.split("|")[4]]
    assert len(rows) >= 10
    for row in rows:
        measured, page = (c.strip() for c in row.strip("|").split("|")[2:4])
        commits = re.findall(r"\b[0-9a-f]{7}\b", measured)
        if measured.endswith("(a test)"):
            continue
        assert commits, f"README results row names no commit: {row[:60]}"
        target = ROOT / re.search(r"\((docs/[\w.-]+\.md)", page).group(1)
        named = {m["commit"] for m in CAPTION.finditer(target.read_text())}
        for commit in commits:
            assert history("cat-file", "-e", commit + "^{commit}").returncode == 0, commit
            assert commit in named, f"{target.name} has no caption at {commit}: {row[:60]}"
