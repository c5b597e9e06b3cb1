"""The shipped Foxglove layout (docs/foxglove/searchtrack.json, :mod:`analysis.view.layout`):
it is what the code generates, it names only topics a run publishes and shows all of them,
and it is plain JSON in the form of a layout file Foxglove and Lichtblick import."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from analysis.view.layout import PANEL_TYPES, REGENERATE, SHIPPED, belief_max
from analysis.view.topics import SCENE_TOPICS, topic_names

ROOT = Path(__file__).resolve().parents[2]
PANEL_KINDS = set(PANEL_TYPES.values())


def _no_constant(name: str):
    raise ValueError(f"{name} in the layout: JSON has no NaN or infinity")


def _shipped_text() -> str:
    assert SHIPPED == ROOT / "docs" / "foxglove" / "searchtrack.json"
    assert SHIPPED.is_file(), f"{SHIPPED} is missing; make it with: {REGENERATE}"
    return SHIPPED.read_text(encoding="utf-8")


@pytest.fixture(scope="module")
def shipped() -> dict:
    return json.loads(_shipped_text(), parse_constant=_no_constant)


def _strings(node):
    """Every string in a JSON value, keys included."""
    if isinstance(node, str):
        yield node
    elif isinstance(node, dict):
        for key, value in node.items():
            yield key
            yield from _strings(value)
    elif isinstance(node, list):
        for value in node:
            yield from _strings(value)


def _topics(doc: dict) -> set[str]:
    """The topics the layout names: each string starting with "/", before any "." path."""
    return {s.split(".", 1)[0] for s in _strings(doc) if s.startswith("/")}


def _leaves(node) -> list[str]:
    if isinstance(node, str):
        return [node]
    assert set(node) == {"first", "second", "direction", "splitPercentage"}, node
    assert node["direction"] in ("row", "column")
    assert 0 < node["splitPercentage"] < 100
    return _leaves(node["first"]) + _leaves(node["second"])


def _panel(doc: dict, kind: str, title: str) -> dict:
    found = [c for pid, c in doc["configById"].items()
             if pid.split("!")[0] == kind and c.get("foxglovePanelTitle") == title]
    assert len(found) == 1, f"no single {kind} panel {title!r}"
    return found[0]


def _check_topics(doc: dict, agents: int) -> None:
    named = _topics(doc)
    published = set(topic_names(agents))
    assert named <= published, f"topics no run publishes: {sorted(named - published)}"
    missing = published - {"/tf"} - named
    assert not missing, f"topics no panel shows: {sorted(missing)}"


def test_the_shipped_layout_is_the_generated_one(shipped):
    pytest.importorskip("foxglove.layouts")   # layout() builds its panels with foxglove-sdk
    from analysis.view.layout import layout, layout_json

    assert shipped == layout(2), f"{SHIPPED} is stale; regenerate it with: {REGENERATE}"
    assert _shipped_text() == layout_json(2), f"regenerate {SHIPPED} with: {REGENERATE}"


def test_it_is_plain_json_ending_in_a_newline():
    text = _shipped_text()
    assert text.endswith("}\n")
    json.loads(text, parse_constant=_no_constant)    # raises on NaN and infinities
    assert "NaN" not in text and "Infinity" not in text


def test_it_names_only_published_topics_and_shows_them_all(shipped):
    _check_topics(shipped, 2)


@pytest.mark.parametrize("agents", [1, 3, 5])
def test_every_team_size_names_its_topics(agents):
    pytest.importorskip("foxglove.layouts")
    from analysis.view.layout import layout

    doc = layout(agents)
    _check_topics(doc, agents)
    json.dumps(doc, allow_nan=False)


def test_the_layout_file_has_the_exported_layout_form(shipped):
    assert {"configById", "globalVariables", "userNodes", "layout"} <= set(shipped)
    leaves = _leaves(shipped["layout"])
    assert len(leaves) == len(set(leaves)) and set(leaves) == set(shipped["configById"])
    assert {pid.split("!")[0] for pid in leaves} <= PANEL_KINDS
    # the 3D panel on the left, 60 %; the log at the bottom right
    root = shipped["layout"]
    assert root["direction"] == "row" and root["splitPercentage"] == 60
    assert isinstance(root["first"], str) and root["first"].startswith("3D!")
    right = _leaves(root["second"])
    assert right[-2].startswith("RosOut!") and right[-1].startswith("RawMessages!")


def test_the_3d_panel_looks_down_on_the_area(shipped):
    three_d = _panel(shipped, "3D", "area")
    assert three_d["followTf"] == three_d["fixedFrame"] == "map"
    cam = three_d["cameraState"]
    assert cam["targetOffset"] == [500.0, 500.0, 0.0]
    assert cam["distance"] == pytest.approx(1400.0) and cam["phi"] == 0.0
    assert cam["perspective"] is False
    topics = three_d["topics"]
    for topic in SCENE_TOPICS:
        assert topics[topic]["visible"] is True, topic
    a0, a1 = topics["/a0/belief"], topics["/a1/belief"]
    assert a0["visible"] is True and a1["visible"] is False
    for grid in (a0, a1):
        assert grid["colorMode"] == "colormap" and grid["colorMap"] == "turbo"
        assert grid["colorField"] == "probability"
        assert grid["minValue"] == 0.0 and grid["maxValue"] == pytest.approx(belief_max())
    assert {"frame:map", "frame:uav0", "frame:uav1"} <= set(three_d["transforms"])


def test_the_plots_and_the_log(shipped):
    def series(title):
        plot = _panel(shipped, "Plot", title)
        assert plot["xAxisVal"] == "timestamp"
        return [p["value"] for p in plot["paths"]]

    agents = ("/a0/stats", "/a1/stats")
    assert series("entropy [nats]") == ["/team/stats.entropy",
                                        *(f"{a}.entropy" for a in agents)]
    assert series("error [m]") == ["/team/stats.error_m", *(f"{a}.error_m" for a in agents)]
    assert series("plan time [ms]") == [f"{a}.plan_ms" for a in agents]
    assert series("bytes per step") == ["/team/stats.bytes", *(f"{a}.bytes" for a in agents)]
    assert _panel(shipped, "RosOut", "events")["topicToRender"] == "/events"
    assert _panel(shipped, "RawMessages", "team stats")["topicPath"] == "/team/stats"


def test_write_layout_writes_the_file(tmp_path):
    pytest.importorskip("foxglove.layouts")
    from analysis.view.layout import layout, write_layout

    path = tmp_path / "sub" / "three.json"
    write_layout(path, agents=3)
    assert json.loads(path.read_text(encoding="utf-8")) == layout(3)
    assert path.read_text(encoding="utf-8").endswith("\n")
