"""The documentation site (``make docs``: mkdocs.yml, docs/hooks.py): it builds with
``--strict``, its scenario page lists every field of the scenario's dataclasses with their
metadata, its API reference has the docstrings, its home page is the README with its links
rewritten for the site, and MkDocs' link validation as configured fails a broken link."""

from __future__ import annotations

import dataclasses
import fcntl
import html
import importlib.util
import logging
import os
import re
import subprocess
import sys
import typing
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

for _module in ("mkdocs", "mkdocstrings_handlers.python", "pymdownx"):
    pytest.importorskip(_module, reason=f"{_module} is not installed: the docs extra "
                        f"(pip install -e '.[docs]', make docs) builds the site")

import yaml  # noqa: E402 - mkdocs' own dependency, there when it is

from world.scenario import Scenario, field_choices  # noqa: E402


def _hooks():
    spec = importlib.util.spec_from_file_location("searchtrack_docs_hooks",
                                                  ROOT / "docs" / "hooks.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _mkdocs(config: Path, site: Path, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict",
                           "--config-file", str(config), "--site-dir", str(site)],
                          cwd=cwd, capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="session")
def site(tmp_path_factory) -> Path:
    """The site, built once per test session: under pytest-xdist the workers share the
    session's temporary folder, and the first to take the lock builds it for all."""
    base = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        base = base.parent
    out, verdict = base / "docs-site", base / "docs-site.verdict"
    with open(base / "docs-site.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not verdict.exists():
            done = _mkdocs(ROOT / "mkdocs.yml", out, ROOT)
            failed = done.returncode != 0 or "WARNING" in done.stderr
            verdict.write_text(f"mkdocs build --strict failed:\n{done.stdout}{done.stderr}"
                               if failed else "")
    assert not verdict.read_text(), verdict.read_text()
    return out


def _text(fragment: str) -> str:
    """An HTML fragment as plain text, whitespace collapsed."""
    return " ".join(html.unescape(re.sub(r"<[^>]+>", " ", fragment)).split())


def _fields() -> dict[str, dataclasses.Field]:
    """Every leaf field of the scenario by dotted key, read from the dataclasses (a list
    of tables' fields under its key: ``target.streets.x0``)."""
    out: dict[str, dataclasses.Field] = {}

    def walk(cls: type, prefix: str) -> None:
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            key = f"{prefix}.{f.name}" if prefix else f.name
            typ = hints[f.name]
            if dataclasses.is_dataclass(typ):
                walk(typ, key)
                continue
            out[key] = f
            if typing.get_origin(typ) is tuple:
                walk(typing.get_args(typ)[0], key)

    walk(Scenario, "")
    return out


@pytest.mark.slow
def test_the_scenario_page_lists_every_field_with_its_metadata(site):
    page = (site / "scenario" / "index.html").read_text()
    rows = {m[1]: _text(m[0]) for m in re.finditer(
        r'<tr>\s*<td><code id="([^"]+)">.*?</tr>', page, re.DOTALL)}
    fields = _fields()
    assert set(rows) == set(fields)
    assert len(fields) > 100
    for key, f in fields.items():
        row = rows[key]
        assert " ".join(f.metadata.get("doc", "").replace("`", "").split()) in row, key
        assert f.metadata.get("unit", "") in row, key
        for choice in field_choices(f.metadata) or ():
            assert f'"{choice}"' in row, (key, choice)
    assert "[0, 1)" in rows["sensor.p_miss"]
    assert "1.0 s (0, 60]" in rows["world.dt"]
    # the defaults are the built-in scenario's, which a section's instance gives
    assert '"greedy"' in rows["team.strategy"] and "300" in rows["run.steps"]


@pytest.mark.slow
def test_the_api_reference_has_the_docstrings_and_links_their_roles(site):
    from world.scenario import load_scenario

    page = (site / "reference" / "world" / "index.html").read_text()
    assert 'id="world.scenario.load_scenario"' in page
    summary = " ".join(load_scenario.__doc__.split(":class:")[0].split())
    assert summary in _text(page)
    # ":class:`ConfigError`" in that docstring: a link to the class, resolved in its module
    assert re.search(r'<a class="autorefs autorefs-internal"[^>]*href="#world\.scenario\.'
                     r'ConfigError"', page)
    for package in ("agents", "comms", "world", "analysis", "agents.kernels",
                    "analysis.launch"):
        assert (site / "reference" / package / "index.html").exists(), package


@pytest.mark.slow
def test_the_home_page_is_the_readme_with_its_links_rewritten(site):
    page = (site / "index.html").read_text()
    readme = (ROOT / "README.md").read_text()
    title = readme.splitlines()[0].removeprefix("# ").strip()
    assert f">{title}<" in page
    hrefs = set(re.findall(r'(?:href|src)="([^"]+)"', page))
    assert not [h for h in hrefs if h.startswith("docs/")]
    for target in set(re.findall(r"\]\(docs/([^)#\s]+)", readme)):
        site_target = (target.removesuffix(".md") + "/") if target.endswith(".md") else target
        assert any(h == site_target or h.startswith(site_target + "#") for h in hrefs), target
    # every page of docs/ is in the site, and so are the assets
    for path in (ROOT / "docs").glob("*.md"):
        assert (site / path.stem / "index.html").exists(), path.name
    for path in (ROOT / "docs" / "img").iterdir():
        assert (site / "img" / path.name).exists(), path.name
    assert (site / "foxglove" / "searchtrack.json").exists()
    assert not (site / "hooks.py").exists()


def test_links_are_rewritten_for_the_site(caplog):
    hooks = _hooks()
    rewrite = hooks.rewrite_links
    readme = ("See [search](docs/search.md#priors), ![x](docs/img/search_lkp.png "
              '"lkp"), [the top](#quick-start), [web](https://example.org/a.md) and '
              "[`agents/core.py`](agents/core.py).\n\n```sh\n[not](docs/search.md)\n```\n"
              "and `[nor](docs/search.md)`.\n\n<img src=\"docs/img/search_lkp.png\">\n")
    out = rewrite(readme, "README.md", "index.md")
    assert "[search](search.md#priors)" in out
    assert '![x](img/search_lkp.png "lkp")' in out
    assert "[the top](#quick-start)" in out and "(https://example.org/a.md)" in out
    assert "`agents/core.py`." in out and "(agents/core.py)" not in out
    assert "[not](docs/search.md)\n```" in out and "`[nor](docs/search.md)`" in out
    assert '<img src="img/search_lkp.png">' in out
    page = ("[core](../agents/core.py), [arch](ARCHITECTURE.md#layers), "
            "[home](../README.md#quick-start), [pyproject](../pyproject.toml)")
    out = rewrite(page, "docs/search.md", "search.md")
    assert "core (`agents/core.py`)" in out and "`pyproject.toml`" in out
    assert "[arch](ARCHITECTURE.md#layers)" in out
    assert "[home](index.md#quick-start)" in out
    assert not caplog.records
    # a link to nothing outside docs/ is a warning, which fails a --strict build
    with caplog.at_level(logging.WARNING):
        rewrite("[gone](../agents/nothere.py) [also](search.md)", "docs/x.md", "x.md")
        rewrite("[bad](search.md)", "README.md", "index.md")
        # nor can the site show an image that lies outside docs/
        rewrite("![licence](../LICENSE)", "docs/x.md", "x.md")
    messages = [r.getMessage() for r in caplog.records]
    assert any("agents/nothere.py" in m for m in messages)
    assert any("README.md" in m and "search.md" in m for m in messages)
    assert any("LICENSE" in m and "outside docs/" in m for m in messages)
    assert len(messages) == 3                    # docs/search.md exists: MkDocs checks it


def test_the_scenario_sections_follow_the_dataclasses():
    hooks = _hooks()
    names = [name for name, *_ in hooks.scenario_sections()]
    assert names[0] == ""
    assert {"world", "sensor", "target", "target.streets", "team", "team.members",
            "planner", "comms", "run", "faults"} <= set(names)


@pytest.mark.slow
def test_mkdocs_validation_as_configured_fails_a_broken_link_or_anchor(tmp_path):
    class Loader(yaml.SafeLoader):
        pass

    Loader.add_multi_constructor("!", lambda loader, suffix, node: None)
    config = yaml.load((ROOT / "mkdocs.yml").read_text(), Loader=Loader)
    docs = tmp_path / "docs"
    docs.mkdir()
    (docs / "index.md").write_text("# Home\n\n[other](other.md#there)\n")
    (docs / "other.md").write_text("# Other\n\n## There\n\n[gone](gone.md), "
                                   "[nowhere](index.md#nowhere)\n")
    (tmp_path / "mkdocs.yml").write_text(yaml.safe_dump(
        {"site_name": "t", "validation": config["validation"]}))
    bad = _mkdocs(tmp_path / "mkdocs.yml", tmp_path / "site", tmp_path)
    assert bad.returncode != 0
    assert "gone.md" in bad.stderr and "nowhere" in bad.stderr
    (docs / "other.md").write_text("# Other\n\n## There\n")
    assert _mkdocs(tmp_path / "mkdocs.yml", tmp_path / "site", tmp_path).returncode == 0
