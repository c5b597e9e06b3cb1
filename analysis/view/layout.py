"""The Foxglove layout of a run: ``docs/foxglove/searchtrack.json``, generated here from the
topics of :mod:`analysis.view.topics` so that it names only topics a run publishes.

Open it in Foxglove (or its open-source fork Lichtblick): *Layouts -> Import from file...*,
choose ``docs/foxglove/searchtrack.json``; then *Open connection* -> Foxglove WebSocket
``ws://127.0.0.1:8765`` to watch a live run (``searchtrack run --live``, ``searchtrack
watch``), or *Open local file* with an exported ``.mcap`` (``run --record``, ``searchtrack
export RUN --mcap``).

The panels (``{j}`` an agent's index):

* **area** (3D, left, 60 % of the width): the fixed frame ``map`` seen from straight above
  (2-D view, 1.4 x the area's side away, centred on the area's centre, north up) with every
  ``/scene/*`` topic (UAV arrows and names, planned tracks, camera footprints, the true
  target, the estimates and their 95 % ellipses, this step's detections, the team messages
  in flight and those lost), agent 0's belief ``/a0/belief`` as a grid coloured by its
  ``probability`` field (turbo colour map from 0 to :func:`belief_max`, 4 x a uniform
  belief's cell: the area not yet searched light blue, the searched dark, a peak red), the
  other agents' beliefs listed but hidden (tick them in the panel's settings), the ``/tf``
  frames ``map`` -> ``uav{j}`` and a 100 m grid over the area;
* **entropy [nats]** (Plot): ``/team/stats.entropy`` (the team's mean) and
  ``/a{j}/stats.entropy`` against time (the messages' log time: simulated ``k dt``);
* **error [m]** (Plot): ``/team/stats.error_m`` and ``/a{j}/stats.error_m``, the distance
  from each estimate to the truth;
* **plan time [ms]** (Plot): ``/a{j}/stats.plan_ms``, each agent's planning wall time;
* **bytes per step** (Plot): ``/team/stats.bytes`` and ``/a{j}/stats.bytes``, sent per step;
* **events** (Log): ``/events``: detections, outages and rejoins;
* **team stats** (Raw Messages): the latest ``/team/stats`` message (messages in flight, lost,
  detections).

The 3D panel takes the left part; on the right, from top to bottom: entropy, error, plan
time beside bytes, and the log beside the raw messages.

The panels are built with ``foxglove.layouts`` (foxglove-sdk, the ``viz`` extra; imported in
:func:`sdk_layout` only), whose typed configs reject a misspelt setting.
:func:`sdk_layout` returns that SDK :class:`~foxglove.layouts.Layout` (its ``to_json()`` is the
SDK's own ``"version": 1`` document, which the Foxglove notebook widget takes); :func:`layout`
re-arranges the same panels as the layout file that Foxglove exports and imports and that
Lichtblick reads, the only one the latter knows: ``configById`` (panel id
``"<type>!<name>"`` -> its config, the title under ``foxglovePanelTitle``),
``globalVariables``, ``userNodes``, ``playbackConfig`` and ``layout``, a binary tree of
``{"first", "second", "direction", "splitPercentage"}`` whose leaves are panel ids.

Regenerate the shipped file after changing the topics or this module::

    python -c "from analysis.view.layout import write_layout; \\
write_layout('docs/foxglove/searchtrack.json')"
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

from analysis.view.frames import FRAME_ID, uav_frame
from analysis.view.topics import PALETTE, SCENE_TOPICS
from world.scenario import GridParams
from world.telemetry import GRID_MAX, block_factor

__all__ = ["PANEL_TYPES", "REGENERATE", "SHIPPED", "belief_max", "layout", "layout_json",
           "sdk_layout", "write_layout"]

SHIPPED = Path(__file__).resolve().parents[2] / "docs" / "foxglove" / "searchtrack.json"
REGENERATE = ("python -c \"from analysis.view.layout import write_layout; "
              "write_layout('docs/foxglove/searchtrack.json')\"")
# the SDK's panel type -> the type in an exported layout's panel ids
PANEL_TYPES = {"ThreeDee": "3D", "Plot": "Plot", "Log": "RosOut", "RawMessages": "RawMessages"}
PANEL_TITLE_KEY = "foxglovePanelTitle"
TEAM_COLOUR = "#d62728"           # the team's series (the agents' are PALETTE's, as in 3D)
CAMERA_DISTANCE = 1.4             # x the area's larger side: the whole area in view
GRID_SPACING = 100.0              # [m] between the lines of the area's grid layer
BELIEF_SPAN = 4.0                 # the colour map's top: x a uniform belief's cell probability


def _hex(rgb) -> str:
    return "#" + "".join(f"{round(255 * c):02x}" for c in rgb)


def _area(width: float | None, height: float | None) -> tuple[float, float]:
    grid = GridParams()
    return (grid.width if width is None else float(width),
            grid.height if height is None else float(height))


def belief_max(width: float | None = None, height: float | None = None,
               grid_max: int = GRID_MAX) -> float:
    """The top of the beliefs' colour map: :data:`BELIEF_SPAN` x the probability of a cell of
    a uniform belief as published (the scenario's cells summed in blocks so that a side has
    at most ``grid_max`` cells, :mod:`world.telemetry`); higher cells show dark red. (Without
    it Foxglove maps [0, 1], and a belief spread over thousands of cells is all dark blue.)"""
    w, h = _area(width, height)
    cell = GridParams().cell
    nx, ny = max(1, round(w / cell)), max(1, round(h / cell))
    factor = block_factor((ny, nx), grid_max)
    return BELIEF_SPAN / (math.ceil(nx / factor) * math.ceil(ny / factor))


def sdk_layout(agents: int = 2, width: float | None = None, height: float | None = None):
    """The layout of a team of ``agents`` over an area ``width`` x ``height`` [m] (default:
    the scenario's) as a ``foxglove.layouts.Layout`` (needs foxglove-sdk)."""
    import foxglove.layouts as fl

    if agents < 1:
        raise ValueError(f"agents = {agents}: a team has at least one agent")
    w, h = _area(width, height)
    side = max(w, h)
    colours = [_hex(PALETTE[j % len(PALETTE)]) for j in range(agents)]
    top = belief_max(w, h)

    def belief(j: int):
        return fl.BaseRendererGridTopicSettings(
            visible=j == 0, color_mode="colormap", color_map="turbo",
            color_field="probability", min_value=0.0, max_value=top, draw_behind=True)

    three_d = fl.ThreeDeePanel(title="area", config=fl.ThreeDeeConfig(
        follow_tf=FRAME_ID, fixed_frame=FRAME_ID, follow_mode="follow-pose",
        camera_state=fl.ThreeDeeCameraState(
            perspective=False, distance=CAMERA_DISTANCE * side, phi=0.0, theta_offset=0.0,
            target=(0.0, 0.0, 0.0), target_offset=(w / 2, h / 2, 0.0),
            target_orientation=(0.0, 0.0, 0.0, 1.0), fovy=45.0, near=0.5, far=5000.0),
        scene=fl.BaseRendererSceneSettings(
            transforms=fl.BaseRendererTransforms(visible=True, show_label=True)),
        transforms={f"frame:{f}": fl.BaseRendererLayerSettingsTransform(visible=True)
                    for f in (FRAME_ID, *(uav_frame(j) for j in range(agents)))},
        topics={**{t: fl.BaseRendererSceneUpdateTopicSettings(visible=True)
                   for t in SCENE_TOPICS},
                **{f"/a{j}/belief": belief(j) for j in range(agents)}},
        layers={"area-grid": fl.BaseRendererGridLayerSettings(
            visible=True, instance_id="area-grid", label=f"{GRID_SPACING:g} m grid",
            frame_id=FRAME_ID, size=side, divisions=round(side / GRID_SPACING),
            line_width=1.0, color="#248eff80", position=(w / 2, h / 2, 0.0),
            rotation=(0.0, 0.0, 0.0), order=1)}))

    def plot(title: str, unit: str, field: str, team: str | None):
        series = [] if team is None else [(f"/team/stats.{field}", team, TEAM_COLOUR, 2.0)]
        series += [(f"/a{j}/stats.{field}", f"a{j}", colours[j], 1.0) for j in range(agents)]
        return fl.PlotPanel(title=title, config=fl.PlotConfig(
            paths=[fl.PlotSeries(value=value, label=label, color=colour, line_size=size,
                                 enabled=True, timestamp_method="receiveTime")
                   for value, label, colour, size in series],
            x_axis_val="timestamp", y_axis_label=unit, show_legend=True,
            legend_display="floating", show_plot_values_in_legend=True,
            show_x_axis_labels=True, show_y_axis_labels=True, is_synced=True,
            sidebar_dimension=240.0))

    log = fl.LogPanel(title="events", config=fl.LogConfig(
        topic_to_render="/events", min_log_level=1, search_terms=[]))
    raw = fl.RawMessagesPanel(title="team stats", config=fl.RawMessagesConfig(
        topic_path="/team/stats", diff_enabled=False, diff_method="custom",
        diff_topic_path="", show_full_message_for_diff=False, expansion="all"))

    def split(direction: str, *items):
        return fl.SplitContainer(direction=direction, items=[
            fl.SplitItem(proportion=p, content=c) for p, c in items])

    right = split("column",
                  (1, plot("entropy [nats]", "nats", "entropy", "team (mean)")),
                  (1, plot("error [m]", "m", "error_m", "team (mean)")),
                  (1, split("row", (1, plot("plan time [ms]", "ms", "plan_ms", None)),
                            (1, plot("bytes per step", "bytes", "bytes", "team")))),
                  (1, split("row", (3, log), (2, raw))))
    return fl.Layout(content=split("row", (3, three_d), (2, right)))


def _slug(title: str) -> str:
    return re.sub(r"[^0-9a-z]+", "-", title.lower()).strip("-")


def _mosaic(node: dict[str, Any], config_by_id: dict[str, dict]) -> str | dict[str, Any]:
    """The exported-layout tree of one node of the SDK's document; fills ``config_by_id``."""
    if node["type"] == "panel":
        panel_id = f"{PANEL_TYPES[node['panelType']]}!{_slug(node['title'])}"
        if panel_id in config_by_id:
            raise ValueError(f"two panels {panel_id!r}: give them different titles")
        config_by_id[panel_id] = {**node.get("config", {}), PANEL_TITLE_KEY: node["title"]}
        return panel_id
    if node["type"] != "split":
        raise ValueError(f"a {node['type']!r} container has no exported-layout form here")
    return _split(node["items"], node["direction"], config_by_id)


def _split(items: list[dict], direction: str, config_by_id: dict[str, dict]):
    first, *rest = items
    if not rest:
        return _mosaic(first["content"], config_by_id)
    total = sum(item["proportion"] for item in items)
    return {"direction": direction, "first": _mosaic(first["content"], config_by_id),
            "second": _split(rest, direction, config_by_id),
            "splitPercentage": round(100.0 * first["proportion"] / total, 2)}


def layout(agents: int = 2, width: float | None = None,
           height: float | None = None) -> dict[str, Any]:
    """The layout of a team of ``agents`` (over an area ``width`` x ``height`` [m], default
    the scenario's) as the JSON-able dict of a layout file Foxglove and Lichtblick import."""
    document = json.loads(sdk_layout(agents, width, height).to_json())
    config_by_id: dict[str, dict] = {}
    tree = _mosaic(document["content"], config_by_id)
    return {"configById": config_by_id, "globalVariables": document.get("variables", {}),
            "userNodes": document.get("userScripts", {}), "playbackConfig": {"speed": 1.0},
            "layout": tree}


def layout_json(agents: int = 2, width: float | None = None,
                height: float | None = None) -> str:
    """:func:`layout` as the text of the file: indented, keys sorted, a final newline."""
    return json.dumps(layout(agents, width, height), indent=2, sort_keys=True,
                      allow_nan=False) + "\n"


def write_layout(path: str | Path, agents: int = 2, width: float | None = None,
                 height: float | None = None) -> None:
    """Write :func:`layout_json` to ``path`` (making its folder), replacing the file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(layout_json(agents, width, height), encoding="utf-8")
