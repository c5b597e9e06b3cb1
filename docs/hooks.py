"""The documentation site's build hooks (``mkdocs.yml``: ``hooks`` and the mkdocstrings
``extensions``); ``make docs`` runs them.

Four pages are generated at build time, so that none can go stale:

- the home page, ``index.md``, is ``README.md`` with its links rewritten for the site
  (``docs/search.md`` -> ``search.md``, ``docs/img/x.png`` -> ``img/x.png``);
- ``scenario.md`` lists every scenario field from the metadata of the dataclasses in
  ``world/scenario.py`` (its unit, meaning and allowed range or values) with its default;
- ``reference/<package>.md``, one page per package of the project, has a mkdocstrings
  ``::: module`` directive for each of its public modules;
- the nav lists the pages of ``NAV`` that exist, then any other page of ``docs/``.

Links from a page to a file of the repository outside ``docs/`` (``../agents/core.py``;
from the README, ``agents/core.py``) cannot work on the site, which has only ``docs/``: a
link to an existing file becomes a code span naming it (``agents/core.py``; the build says so
at INFO), while an image or a raw HTML ``src``/``href`` there, and a link to a file that does
not exist, are warnings, which fail ``mkdocs build --strict``. Links within ``docs/`` are left
to MkDocs' own validation (``validation:`` in ``mkdocs.yml``), which checks their anchors too.

:class:`SphinxRoles`, a Griffe extension, turns the docstrings' Sphinx roles
(``:func:`load_scenario```, ``:mod:`~agents.kernels.filter```) into cross-references to the
API reference (optional ones: a name that is not documented stays code, as before).
"""

from __future__ import annotations

import dataclasses
import logging
import posixpath
import re
import typing
from pathlib import Path
from typing import Any
from urllib.parse import unquote

import griffe
from mkdocs.structure.files import File, Files

log = logging.getLogger("mkdocs.hooks.searchtrack")

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("agents", "comms", "world", "analysis")

# The pages of docs/, in the nav's order; a page not there yet is left out (the pages are
# written alongside), and a page of docs/ not listed here goes last, under "More".
NAV: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("Using searchtrack", ("commands.md", "configuration.md", "python-api.md", "live-view.md",
                           "two-hosts.md", "cluster.md", "security.md", "comms.md", "faults.md",
                           "scaling.md", "speed.md")),
    ("Results and studies", ("provenance.md", "search.md", "coupling.md", "planner.md",
                             "strategies-study.md", "mcts.md", "mixed-teams.md",
                             "streets-study.md")),
    ("Design", ("ARCHITECTURE.md", "EQUATIONS.md", "STRATEGIES.md", "STREETS.md")),
)
GENERATED = ("index.md", "scenario.md")
# Modules whose docstrings Griffe may not warn about (SphinxRoles quietens them), each with
# why: fix the docstring and remove its entry; keep this empty where you can.
QUIET_DOCSTRINGS = {
    "analysis.street_filters": "compare_filters: its NumPy Returns section has no type line "
                               "('dict', with the description indented under it), so Griffe "
                               "reads the description as badly indented continuation lines",
}


# --- the scenario page --------------------------------------------------------------------

def _md_escape(text: str) -> str:
    """``text`` for a Markdown table cell: code spans (```x``` and ````x````) kept,
    Markdown's specials and the cell separator escaped elsewhere."""
    def escape(m: re.Match[str]) -> str:
        return m[0] if m["code"] else re.sub(r"([\\*_\[\]|<>])", r"\\\1", m[0])

    return re.sub(r"(?P<code>(?P<ticks>`+).+?(?P=ticks))|[^`]+|`+", escape,
                  text).replace("\n", " ")


def _toml(value: Any) -> str:
    """A default as TOML writes it."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, tuple | list):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return repr(value)


def _allowed(meta: typing.Mapping[str, Any]) -> str:
    """The allowed values of a field, from its metadata: the strings, or the interval."""
    from world.scenario import field_choices

    choices = field_choices(meta)
    if choices:
        return ", ".join(f"`{_toml(c)}`" for c in choices)
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is None and hi is None:
        return ""
    left = "(" if lo is None or meta.get("lo_open") else "["
    right = ")" if hi is None or meta.get("hi_open") else "]"
    return (f"{left}{'-inf' if lo is None else f'{lo:g}'}, "
            f"{'inf' if hi is None else f'{hi:g}'}{right}")


_TYPES = {bool: "boolean", int: "integer", float: "number", str: "string"}


def _first_paragraph(cls: type) -> str:
    doc = (cls.__doc__ or "").strip()
    return " ".join(doc.split("\n\n")[0].split())


def _table(cls: type, default: Any, prefix: str) -> list[str]:
    """The rows of one section: every field of ``cls`` that is not itself a section."""
    hints = typing.get_type_hints(cls)
    rows = ["| key | type | default | unit | allowed | meaning |",
            "| --- | --- | --- | --- | --- | --- |"]
    for f in dataclasses.fields(cls):
        typ = hints[f.name]
        if dataclasses.is_dataclass(typ):
            continue                                   # a section: its own table
        key = f"{prefix}.{f.name}" if prefix else f.name
        meta = f.metadata
        if typing.get_origin(typ) is tuple:
            kind = f"list of tables ([`[[{key}]]`](#{key.replace('.', '-')}))"
        else:
            kind = _TYPES[typ]
        value = f.default if default is None else getattr(default, f.name)
        rows.append(f"| <code id=\"{key}\">{key}</code> | {kind} | `{_toml(value)}` | "
                    f"{_md_escape(meta.get('unit', ''))} | {_allowed(meta)} | "
                    f"{_md_escape(meta.get('doc', ''))} |")
    return rows


def scenario_sections() -> list[tuple[str, type, Any, bool]]:
    """The scenario's sections in TOML order: (dotted name, dataclass, default instance or
    None for a list of tables' item, whether it is a list of tables); the first, named
    ``""``, is the top level."""
    from world.scenario import Scenario

    out: list[tuple[str, type, Any, bool]] = []

    def walk(cls: type, default: Any, prefix: str, is_list: bool) -> None:
        out.append((prefix, cls, default, is_list))
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            typ = hints[f.name]
            key = f"{prefix}.{f.name}" if prefix else f.name
            if dataclasses.is_dataclass(typ):
                walk(typ, getattr(default, f.name), key, False)
            elif typing.get_origin(typ) is tuple:
                item = typing.get_args(typ)[0]
                walk(item, None, key, True)   # an item's defaults: its fields'

    walk(Scenario, Scenario(), "", False)
    return out


def scenario_page() -> str:
    """The Markdown of ``scenario.md``: a table per section of every field, from the
    dataclasses' own metadata."""
    lines = [
        "# Scenario fields",
        "",
        "Every field of a scenario, generated from `world/scenario.py` when the site is built:",
        "each field's unit, meaning and allowed range or values are its dataclass metadata,",
        "which also validate a scenario when it is loaded. The defaults are the built-in",
        "scenario's (`searchtrack config` prints it as TOML), which `scenarios/default.toml`",
        "spells out. A key is written in TOML under its section: `sensor.p_miss` is",
        "`p_miss = ...` under `[sensor]`. `searchtrack run --set sensor.p_miss=0.2` (and",
        "`sim`, `study`, `config`) overrides one. An interval is closed at `[` `]` and open at",
        "`(` `)`.",
        "",
    ]
    for name, cls, default, is_list in scenario_sections():
        if not name:
            lines += ["## Top level", ""]
        else:
            table = f"[[{name}]]" if is_list else f"[{name}]"
            lines += [f"## `{table}` {{#{name.replace('.', '-')}}}", ""]
        lines += [_md_escape(_first_paragraph(cls)), ""]
        if is_list:
            lines += [f"One `{table}` table per item; each key below is written in it.", ""]
        lines += [*_table(cls, default, name), ""]
    return "\n".join(lines)


# --- the API reference --------------------------------------------------------------------

def _public_modules(package_dir: Path, dotted: str) -> tuple[list[str], list[tuple[str, Path]]]:
    """The public modules of one package (not its subpackages), and its public subpackages."""
    modules, subpackages = [], []
    for path in sorted(package_dir.iterdir()):
        if path.name.startswith("_"):
            continue
        if path.is_dir() and (path / "__init__.py").exists():
            subpackages.append((f"{dotted}.{path.name}", path))
        elif path.suffix == ".py":
            modules.append(f"{dotted}.{path.stem}")
    return modules, subpackages


def reference_pages() -> dict[str, str]:
    """``reference/<package>.md`` -> its Markdown, for every package and subpackage."""
    pages: dict[str, str] = {}

    def page(dotted: str, package_dir: Path) -> None:
        modules, subpackages = _public_modules(package_dir, dotted)
        lines = [f"# `{dotted}`", "", f"::: {dotted}", "    options:",
                 "      members: false", "      show_root_heading: false", ""]
        if subpackages:
            lines += ["Subpackages: " + ", ".join(
                f"[`{sub}`]({sub}.md)" for sub, _ in subpackages) + ".", ""]
        for module in modules:
            lines += [f"::: {module}", ""]
        pages[f"reference/{dotted}.md"] = "\n".join(lines)
        for sub, sub_dir in subpackages:
            page(sub, sub_dir)

    for package in PACKAGES:
        page(package, ROOT / package)
    return pages


# --- links --------------------------------------------------------------------------------

_TOKENS = re.compile(
    r"(?P<fence>^[ \t]*(?P<marks>`{3,}|~{3,})[^\n]*\n.*?^[ \t]*(?P=marks)[ \t]*$)"
    r"|(?P<code>(?P<ticks>`+)[^`].*?(?P=ticks))"
    r"|(?P<link>(?P<bang>!?)\[(?P<text>(?:[^\[\]\n]|\[[^\[\]\n]*\])*)\]"
    r"\((?P<target><[^>\n]*>|[^()\s]+)(?P<title>\s+\"[^\"\n]*\")?\))"
    r"|(?P<ref>^[ \t]{0,3}\[(?P<label>[^\]\n]+)\]:[ \t]*(?P<reftarget>\S+))"
    r"|(?P<attr>\b(?:src|href)=\"(?P<attrtarget>[^\"]+)\")",
    re.MULTILINE | re.DOTALL)
_EXTERNAL = re.compile(r"^[a-zA-Z][a-zA-Z0-9+.-]*:|^#|^/")


def _site_target(target: str, source: str, page_uri: str) -> tuple[str, str]:
    """Where a link of a page goes on the site: ``(kind, value)``.

    ``source`` is the page's file relative to the repository (``README.md``,
    ``docs/search.md``), ``page_uri`` its path on the site (``index.md``, ``search.md``).
    The kinds: ``"site"``, the link rewritten relative to ``page_uri`` (it points into
    ``docs/`` or to the README; MkDocs validates it); ``"repo"``, the path of an existing
    file or folder of the repository outside ``docs/``; ``"missing"``, a path outside
    ``docs/`` with nothing there; ``"leave"``, an external link, an anchor of the page or an
    absolute path (MkDocs validates those it can).
    """
    if _EXTERNAL.match(target):
        return "leave", target
    path, hash_, fragment = target.partition("#")
    repo_path = posixpath.normpath(posixpath.join(posixpath.dirname(source), unquote(path)))
    if repo_path == "README.md":
        site_path = "index.md"
    elif repo_path.startswith("docs/"):
        site_path = posixpath.normpath(posixpath.join(posixpath.dirname(source), path))
        site_path = site_path.removeprefix("docs/")
    elif not repo_path.startswith("../") and (ROOT / repo_path).exists():
        return "repo", repo_path
    else:
        return "missing", target
    rel = posixpath.relpath(site_path, posixpath.dirname(page_uri) or ".")
    return "site", rel + hash_ + fragment


def rewrite_links(markdown: str, source: str, page_uri: str) -> str:
    """The links of one page rewritten for the site (the module docstring says how); code
    is left alone. A link that cannot work on the site is a warning."""

    def replace(m: re.Match[str]) -> str:
        if m["fence"] or m["code"]:
            return m[0]
        raw = m["target"] or m["reftarget"] or m["attrtarget"]
        kind, value = _site_target(raw.strip("<>"), source, page_uri)
        if kind == "site":
            return m[0].replace(raw, value, 1) if m["ref"] or m["attr"] else (
                f"{m['bang']}[{m['text']}]({value}{m['title'] or ''})")
        if kind == "missing":
            log.warning("%s: a link to %r, which does not exist", source, raw)
        elif kind == "repo" and (m["bang"] or m["ref"] or m["attr"]):
            log.warning("%s: %r lies outside docs/, so the site has no copy of it: move it "
                        "under docs/, or name it as code", source, raw)
        elif kind == "repo":
            log.info("%s: the link to %r (outside docs/) is shown as code", source, raw)
            text = m["text"].strip()
            if text.strip("`") in (value, posixpath.basename(value)):
                return f"`{value}`"
            return f"{text} (`{value}`)"
        return m[0]

    return _TOKENS.sub(replace, markdown)


# --- MkDocs events ------------------------------------------------------------------------

def _title(path: Path) -> str:
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.startswith("# "):
            return line[2:].strip()
    return path.stem


def on_files(files: Files, config: Any) -> Files:
    """Add the generated pages and build the nav from the pages that exist."""
    for uri in GENERATED:
        if files.get_file_from_path(uri) is not None:
            log.warning("docs/%s exists, but the site generates it (docs/hooks.py): "
                        "remove it", uri)
            files.remove(files.get_file_from_path(uri))
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    files.append(File.generated(config, "index.md", content=readme))
    files.append(File.generated(config, "scenario.md", content=scenario_page()))
    reference = reference_pages()
    for uri, content in reference.items():
        files.append(File.generated(config, uri, content=content))

    docs = Path(config["docs_dir"])
    listed: set[str] = set(GENERATED) | set(reference)
    nav: list[Any] = [{"Home": "index.md"}]
    for section, pages in NAV:
        present = [p for p in pages if (docs / p).exists()]
        listed.update(pages)
        if present:
            nav.append({section: present})
    others = sorted(f.src_uri for f in files.documentation_pages()
                    if f.src_uri not in listed)
    if others:
        nav.append({"More": [{_title(docs / uri): uri} for uri in others]})
    nav.append({"Reference": ["scenario.md", {"API": [
        {uri.removeprefix("reference/").removesuffix(".md"): uri} for uri in reference]}]})
    config["nav"] = nav
    return files


def on_page_markdown(markdown: str, page: Any, config: Any, files: Files) -> str:
    """Rewrite a page's links for the site (the module docstring says how)."""
    uri = page.file.src_uri
    if uri.startswith("reference/") or uri == "scenario.md":
        return markdown
    source = "README.md" if uri == "index.md" else f"docs/{uri}"
    return rewrite_links(markdown, source, uri)


# --- the docstrings' Sphinx roles ---------------------------------------------------------

_ROLE = re.compile(r":(?:py:)?(?P<role>mod|func|class|meth|attr|data|exc|obj|const):"
                   r"`(?P<name>[^`\s]+)`")


class SphinxRoles(griffe.Extension):
    """Turn ``:func:`name``` and its kin into optional mkdocstrings cross-references,
    resolved from the object the docstring belongs to (``~`` shows the last part, a leading
    ``.`` is relative to the package)."""

    def on_package(self, *, pkg: griffe.Module, **kwargs: Any) -> None:
        if pkg.name in PACKAGES:
            self._walk(pkg, set())

    def _walk(self, obj: griffe.Object, seen: set[str]) -> None:
        if obj.path in seen:
            return
        seen.add(obj.path)
        if obj.docstring is not None:
            obj.docstring.value = _ROLE.sub(lambda m: self._ref(obj, m["name"]),
                                            obj.docstring.value)
            if obj.module.path in QUIET_DOCSTRINGS:
                obj.docstring.parser_options = {**obj.docstring.parser_options,
                                                "warnings": False}
        for member in obj.members.values():
            if not member.is_alias:
                self._walk(member, seen)

    @staticmethod
    def _ref(obj: griffe.Object, name: str) -> str:
        short = name.startswith("~")
        name = name.lstrip("~").removesuffix("()")
        shown = name.rpartition(".")[2] if short else name.lstrip(".")
        identifier = _resolve(obj, name)
        code = f"<code>{shown}</code>"
        if identifier is None:
            return code
        return f'<autoref identifier="{identifier}" optional>{code}</autoref>'


def _resolve(obj: griffe.Object, name: str) -> str | None:
    """The full path of ``name`` as a docstring of ``obj`` means it, or None."""
    if name.startswith("."):
        package = obj.module if obj.module.is_package else obj.module.parent
        return f"{package.path}{name}" if package is not None else None
    if name.partition(".")[0] in PACKAGES:
        return name
    head, dot, rest = name.partition(".")
    try:
        return obj.resolve(head) + dot + rest
    except griffe.NameResolutionError:
        return None
