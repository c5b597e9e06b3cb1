"""Reading the Foxglove topics back, independently of the code that writes them: MCAP files
with the ``mcap`` reader, WebSocket messages as the Foxglove protocol carries them, each
message decoded with ``foxglove-schemas-protobuf`` (protobuf) or ``json``, then checked
against the run's own ``steps.jsonl`` (:func:`check_against_log`).

Imported by the tests as ``from foxglove_read import ...`` (tests/ is on sys.path).
"""

from __future__ import annotations

import importlib
import json
import math
from collections import defaultdict
from pathlib import Path

import numpy as np

from world.core import team_footprints

__all__ = ["check_against_log", "decode", "read_mcap", "steps_log"]


def decode(schema_name: str, encoding: str, data: bytes):
    """One message: a protobuf message of ``foxglove.<Name>`` or a JSON document."""
    if encoding == "json":
        return json.loads(data)
    assert encoding == "protobuf", encoding
    assert schema_name.startswith("foxglove."), schema_name
    name = schema_name.split(".", 1)[1]
    cls = getattr(importlib.import_module(f"foxglove_schemas_protobuf.{name}_pb2"), name)
    msg = cls()
    msg.ParseFromString(data)
    return msg


def read_mcap(path: str | Path) -> dict[str, list[tuple[int, object]]]:
    """topic -> [(log time [ns], decoded message)] of every message of an MCAP file, in
    order."""
    from mcap.reader import make_reader

    out: dict[str, list] = defaultdict(list)
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            out[channel.topic].append((message.log_time, decode(
                schema.name, channel.message_encoding, message.data)))
    return dict(out)


def steps_log(run_dir: str | Path) -> list[dict]:
    """The run's steps.jsonl, read from the file."""
    return [json.loads(x) for x in (Path(run_dir) / "steps.jsonl").read_text().splitlines()]


def _stamp(t) -> float:
    return t.seconds + 1e-9 * t.nanos


def _yaw(q) -> float:
    return 2.0 * math.atan2(q.z, q.w)


def _angle_diff(a: float, b: float) -> float:
    return abs((a - b + math.pi) % (2 * math.pi) - math.pi)


def check_against_log(msgs: dict, lines: list[dict], scenario, steps=None) -> dict:
    """Assert every message of ``msgs`` (topic -> [(log time, message)]) at the steps
    ``steps`` (default: all of ``lines``) shows what ``lines`` logged; returns counts of
    what was checked. Every message of a checked step is checked; a message of another step
    is an error."""
    dt = scenario.world.dt
    o = np.array([scenario.grid.x0, scenario.grid.y0])
    by_step = {line["step"]: line for line in lines}
    steps = set(by_step) if steps is None else set(steps)
    checked: dict[str, int] = defaultdict(int)

    def step_of(t_ns: int) -> int:
        k = round(t_ns * 1e-9 / dt)
        assert abs(k * dt - t_ns * 1e-9) < 1e-6, t_ns
        assert k in by_step, f"a message at {t_ns} ns, step {k}, which the log does not hold"
        return k

    for topic, items in msgs.items():
        for t_ns, m in items:
            k = step_of(t_ns)
            if k not in steps:
                continue
            line = by_step[k]
            recs = {r["agent"]: r for r in line["agents"]}
            poses = np.asarray(line["poses"])
            checked[topic] += 1
            if topic == "/tf":
                kids = {tf.child_frame_id: tf for tf in m.transforms}
                assert set(kids) == {f"uav{j}" for j in range(len(poses))}
                for j, pose in enumerate(poses):
                    tf = kids[f"uav{j}"]
                    assert tf.parent_frame_id == "map" and _stamp(tf.timestamp) == k * dt
                    np.testing.assert_allclose([tf.translation.x, tf.translation.y],
                                               pose[:2] - o, atol=1e-9)
                    assert _angle_diff(_yaw(tf.rotation), pose[2]) < 1e-9
            elif topic == "/scene/target":
                (ent,) = m.entities
                p = ent.spheres[0].pose.position
                np.testing.assert_allclose([p.x, p.y], np.asarray(line["target"]) - o,
                                           atol=1e-9)
            elif topic == "/scene/uavs":
                assert {e.id for e in m.entities} == {f"uav{j}" for j in range(len(poses))}
                for e in m.entities:
                    j = int(e.id[3:])
                    p = e.arrows[0].pose
                    np.testing.assert_allclose([p.position.x, p.position.y],
                                               poses[j][:2] - o, atol=1e-9)
                    assert _angle_diff(_yaw(p.orientation), poses[j][2]) < 1e-9
                    assert e.texts[0].text.endswith("(down)") == (j not in recs)
            elif topic == "/scene/footprints":
                _, corners = team_footprints(scenario, poses, np.asarray(line["controls"]))
                assert len(m.entities) == len(poses)
                for e in m.entities:
                    j = int(e.id[len("footprint"):])
                    pts = np.array([[q.x, q.y] for q in e.lines[0].points])
                    np.testing.assert_allclose(pts, corners[j] - o, atol=1e-9)
            elif topic == "/scene/estimates":
                assert {e.id for e in m.entities} == {f"estimate{j}" for j in recs}
                for e in m.entities:
                    r = recs[int(e.id[len("estimate"):])]
                    p = e.spheres[0].pose.position
                    np.testing.assert_allclose([p.x, p.y], np.asarray(r["mean"]) - o,
                                               atol=1e-9)
                    # the ellipse: every point at Mahalanobis distance sqrt(chi2_2(0.95))
                    pts = np.array([[q.x, q.y] for q in e.lines[0].points]) + o - r["mean"]
                    d2 = np.einsum("ni,ij,nj->n", pts, np.linalg.inv(r["cov"]), pts)
                    np.testing.assert_allclose(d2, 5.991464547107979, rtol=1e-6)
            elif topic == "/scene/plans":
                assert {e.id for e in m.entities} == {f"plan{j}" for j in recs
                                                      if recs[j].get("plan")}
                for e in m.entities:
                    j = int(e.id[4:])
                    pts = e.lines[0].points
                    assert len(pts) == len(recs[j]["plan"]) + 1
                    np.testing.assert_allclose([pts[0].x, pts[0].y], poses[j][:2] - o,
                                               atol=1e-9)
            elif topic == "/scene/detections":
                want = {j for j, r in recs.items() if j in r["detected"]}
                assert {int(e.id[len("detection"):]) for e in m.entities} == want
            elif topic == "/events":
                assert m.message.startswith(f"step {k}: ")
            elif topic.endswith("/belief"):
                j = int(topic[2:].split("/")[0])
                assert j in recs
                n = m.column_count
                p = np.frombuffer(m.data, "<f4").astype(float)     # float32 cells
                assert m.frame_id == "map" and m.cell_stride == 4 and m.row_stride == 4 * n
                assert [(f.name, f.offset, f.type) for f in m.fields] == [("probability", 0, 7)]
                assert p.size % n == 0 and n * m.cell_size.x >= scenario.grid.width - 1e-9
                assert abs(p.sum() - 1.0) < 1e-6 and p.min() >= 0.0
                mean = (np.array([(np.arange(n) + 0.5) @ p.reshape(-1, n).sum(axis=0),
                                  (np.arange(p.size // n) + 0.5) @ p.reshape(-1, n).sum(
                                      axis=1)]) * m.cell_size.x)
                # the block-summed grid's mean is the belief's to within half a block
                assert np.abs(mean + o - recs[j]["mean"]).max() <= m.cell_size.x / 2 + 1e-6
            elif topic.endswith("/stats") and topic.startswith("/a"):
                j = int(topic[2:].split("/")[0])
                assert m["step"] == k and m["up"] == (j in recs)
                if j in recs:
                    r = recs[j]
                    assert m["entropy"] == r["entropy"]
                    assert m["detected"] == (j in r["detected"])
                    assert abs(m["error_m"] - math.dist(r["mean"], line["target"])) < 1e-9
            elif topic == "/team/stats":
                assert m["step"] == k
                ent = [r["entropy"] for r in line["agents"]]
                assert abs(m["entropy"] - float(np.mean(ent))) < 1e-12
                assert m["detections"] == sum(j in r["detected"] for j, r in recs.items())
            elif topic == "/scene/links":
                for e in m.entities:
                    assert e.id.split(":")[0] in ("plan", "intent", "likelihood", "relayed",
                                                  "lost"), e.id
            else:
                raise AssertionError(f"a topic nobody checks: {topic}")
    return dict(checked)
