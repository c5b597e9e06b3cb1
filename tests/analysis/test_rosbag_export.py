"""The ROS 2 bag export (:mod:`analysis.view.rosbag`): frames of real short runs, written as
a rosbag2 (MCAP) directory, read back with ``rosbags``' AnyReader, every message
deserialised and compared with the run's ``steps.jsonl`` (the file, not the lines in
memory) and with the beliefs and link records the run reported."""

from __future__ import annotations

import dataclasses
import json
import math
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
import pytest
from small_scenarios import small_scenario

from analysis.launch.run import run_team
from analysis.view.frames import Frame, FrameBuilder
from analysis.view.rosbag import ROS_TOPICS, occupancy, topic_type, write_rosbag
from world.telemetry import TelemetryRates

pytest.importorskip("rosbags")
from rosbags.highlevel import AnyReader

TOL = 1e-9
X0, Y0 = 1000.0, 2000.0       # the offset area's south-west corner [m]

PLAIN = small_scenario({"run.steps": 12})
# the area away from the origin, messages in flight (latency) and lost (loss), agent 1 down
# at steps 4 .. 6
LINKS = small_scenario({"run.steps": 12, "comms.latency": 0.3, "comms.loss": 0.3,
                        "grid.x0": X0, "grid.y0": Y0, "target.start_x": X0 + 150.0,
                        "target.start_y": Y0 + 150.0, "faults.agent": 1, "faults.kill_at": 4,
                        "faults.down": 3})


@dataclasses.dataclass
class Run:
    scenario: object
    out: Path
    lines: list[dict]
    beliefs: dict[tuple[int, int], np.ndarray]
    messages: list[dict]

    def file_lines(self) -> list[dict]:
        return [json.loads(s) for s in (self.out / "steps.jsonl").read_text().splitlines()]

    def frames(self, rates: TelemetryRates | None = None) -> tuple[FrameBuilder, list[Frame]]:
        """The run's frames, each agent's belief where it is due (and the agent up)."""
        builder = FrameBuilder(self.scenario, rates)
        dt = self.scenario.world.dt
        by_step: dict[int, list[dict]] = defaultdict(list)
        for m in self.messages:
            by_step[int(m["sent"] // dt)].append(m)
        frames = []
        for line in self.lines:
            k = line["step"]
            due = {a: builder.belief(self.beliefs[(a, k)])
                   for a in range(self.scenario.team.agents)
                   if (a, k) in self.beliefs and builder.belief_due(k, a)}
            frames.append(builder.frame(line, line["_timing"], due, by_step.get(k, [])))
        return builder, frames


def _run(scenario, out: Path) -> Run:
    lines, beliefs, msgs = [], {}, []
    run_team(scenario, out, progress=lines.append, plot=False,
             belief_observer=lambda a, k, b: beliefs.__setitem__((a, k), b.copy()),
             message_observer=msgs.append)
    return Run(scenario, out, lines, beliefs, msgs)


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Run]:
    base = tmp_path_factory.mktemp("rosbag_runs")
    return {"plain": _run(PLAIN, base / "plain"), "links": _run(LINKS, base / "links")}


def _read(path: Path) -> dict[str, list[tuple[int, object]]]:
    """Every message of the bag, deserialised: topic -> [(bag time [ns], message)]."""
    out: dict[str, list[tuple[int, object]]] = defaultdict(list)
    with AnyReader([path]) as reader:
        for conn in reader.connections:
            assert conn.msgtype == topic_type(conn.topic), conn.topic
        for conn, t, raw in reader.messages():
            out[conn.topic].append((t, reader.deserialize(raw, conn.msgtype)))
    return out


def _yaw(q) -> float:
    assert q.x == 0 and q.y == 0
    assert math.isclose(q.z * q.z + q.w * q.w, 1.0, rel_tol=0, abs_tol=1e-12)
    return 2 * math.atan2(q.z, q.w)


def _same_angle(a: float, b: float) -> bool:
    return abs(math.remainder(a - b, 2 * math.pi)) <= TOL


def _stamp_s(header) -> float:
    return header.stamp.sec + 1e-9 * header.stamp.nanosec


def _expected_counts(frames: list[Frame]) -> Counter:
    """What the frames imply: per-agent topics where they apply, the rest every frame."""
    c: Counter = Counter()
    for f in frames:
        for topic in ("/tf", "/target/pose", "/footprints", "/links", "/team/entropy"):
            c[topic] += 1
        for v in f.agents:
            c[f"/a{v.agent}/pose"] += 1
            if v.up:
                c[f"/a{v.agent}/plan"] += 1
                c[f"/a{v.agent}/estimate"] += 1
            if v.belief is not None:
                c[f"/a{v.agent}/belief"] += 1
                c[f"/a{v.agent}/belief_exact"] += 1
    return c


def _check_bag(run: Run, builder: FrameBuilder, frames: list[Frame], bag: Path,
               summary: dict) -> dict[str, list[tuple[int, object]]]:
    sc = run.scenario
    dt, m = sc.world.dt, sc.team.agents
    o = np.array([sc.grid.x0, sc.grid.y0])
    got = _read(bag)
    counts = {topic: len(v) for topic, v in got.items()}
    expected = _expected_counts(frames)
    assert counts == dict(expected) == summary["topics"]
    assert summary["messages"] == sum(expected.values())
    assert {topic_type(t) for t in counts} == set(ROS_TOPICS.values())
    for topic, msgs in got.items():           # bag time == header stamp, time ordered
        times = [t for t, _ in msgs]
        assert times == sorted(times), topic
    index = {topic: {t: msg for t, msg in msgs} for topic, msgs in got.items()}
    lines = run.file_lines()
    assert [f.step for f in frames] == [line["step"] for line in lines]

    for frame, line in zip(frames, lines, strict=True):
        k = line["step"]
        ns = round(k * dt * 1e9)
        records = {r["agent"]: r for r in line["agents"]}

        def at(topic: str, ns: int = ns, k: int = k):
            msg = index[topic][ns]
            header = getattr(msg, "header", None)
            if header is not None:
                assert header.frame_id == "map" and _stamp_s(header) == pytest.approx(k * dt)
            return msg

        # the UAVs: poses (every frame, up or down) and /tf
        tf = at("/tf")
        assert [t.child_frame_id for t in tf.transforms] == [f"uav{j}" for j in range(m)]
        for j, (x, y, psi) in enumerate(line["poses"]):
            p = at(f"/a{j}/pose").pose
            assert abs(p.position.x - (x - o[0])) <= TOL and abs(p.position.y - (y - o[1])) <= TOL
            assert p.position.z == 0 and _same_angle(_yaw(p.orientation), psi)
            t = tf.transforms[j]
            assert t.header.frame_id == "map" and _stamp_s(t.header) == pytest.approx(k * dt)
            assert abs(t.transform.translation.x - (x - o[0])) <= TOL
            assert abs(t.transform.translation.y - (y - o[1])) <= TOL
            assert t.transform.translation.z == 0
            assert _same_angle(_yaw(t.transform.rotation), psi)

        target = at("/target/pose").pose.position
        assert abs(target.x - (line["target"][0] - o[0])) <= TOL
        assert abs(target.y - (line["target"][1] - o[1])) <= TOL

        # the agents up: estimates and plans; none for an agent down
        for j in range(m):
            r = records.get(j)
            if r is None:
                assert ns not in index.get(f"/a{j}/estimate", {})
                assert ns not in index.get(f"/a{j}/plan", {})
                continue
            est = at(f"/a{j}/estimate").pose
            assert abs(est.pose.position.x - (r["mean"][0] - o[0])) <= TOL
            assert abs(est.pose.position.y - (r["mean"][1] - o[1])) <= TOL
            cov = np.array(est.covariance).reshape(6, 6)
            np.testing.assert_allclose(cov[:2, :2], r["cov"], rtol=0, atol=TOL)
            cov[:2, :2] = 0
            assert not cov.any()
            path = at(f"/a{j}/plan")
            assert len(path.poses) == len(r["plan"] or []) + 1
            first = path.poses[0].pose
            x, y, psi = line["poses"][j]
            assert abs(first.position.x - (x - o[0])) <= TOL
            assert abs(first.position.y - (y - o[1])) <= TOL
            assert _same_angle(_yaw(first.orientation), psi)
            view = frame.agents[j]
            for q, want in zip(path.poses, view.track, strict=True):
                assert q.header.frame_id == "map"
                assert (q.pose.position.x, q.pose.position.y) == (want[0], want[1])

        entropies = [r["entropy"] for r in line["agents"]]
        assert at("/team/entropy").data == pytest.approx(np.mean(entropies), abs=TOL)

        # beliefs: where the frame has one (the stated rate), the replayed belief exactly
        for j in range(m):
            view = frame.agents[j]
            if view.belief is None:
                assert ns not in index.get(f"/a{j}/belief", {})
                assert ns not in index.get(f"/a{j}/belief_exact", {})
                continue
            assert builder.belief_due(k, j) and j in records
            want = builder.belief(run.beliefs[(j, k)]).data
            grid = at(f"/a{j}/belief")
            ny, nx = want.shape
            assert (grid.info.width, grid.info.height) == (nx, ny)
            assert grid.info.resolution == pytest.approx(sc.grid.cell * builder.factor,
                                                         rel=1e-7)
            pos, q = grid.info.origin.position, grid.info.origin.orientation
            assert (pos.x, pos.y, pos.z, q.x, q.y, q.z, q.w) == (0, 0, 0, 0, 0, 0, 1)
            occ = np.asarray(grid.data)
            assert occ.dtype == np.int8 and occ.shape == (ny * nx,)
            assert occ.max() == 100 and occ.min() >= 0
            np.testing.assert_array_equal(
                occ.reshape(ny, nx), np.rint(100 * want / want.max()).astype(np.int8))
            exact = at(f"/a{j}/belief_exact")
            dims = [(d.label, d.size, d.stride) for d in exact.layout.dim]
            assert dims == [("rows", ny, ny * nx), ("cols", nx, nx)]
            assert exact.layout.data_offset == 0
            data = np.asarray(exact.data).reshape(ny, nx)
            assert abs(data.sum() - 1.0) <= TOL
            np.testing.assert_array_equal(data, want)

        # markers: footprints and links
        feet = at("/footprints").markers
        assert feet[0].action == 3 and [f.action for f in feet[1:]] == [0] * m
        for j, mk in enumerate(feet[1:]):
            assert (mk.ns, mk.id, mk.type, mk.scale.x, mk.color.a) == ("footprint", j, 4, 2.0,
                                                                       1.0)
            pts = np.array([(p.x, p.y) for p in mk.points])
            assert pts.shape == (5, 2) and (pts[0] == pts[-1]).all()
            np.testing.assert_allclose(pts[:4], frame.agents[j].footprint, rtol=0, atol=TOL)
            red = (mk.color.r, mk.color.g, mk.color.b) == pytest.approx((0.84, 0.15, 0.16))
            assert red == frame.agents[j].detected
        links = at("/links").markers
        assert links[0].action == 3
        by_ns = {mk.ns: mk for mk in links[1:]}
        assert len(by_ns) == len(links) - 1
        segments = [lk for lk in frame.flying if lk.end is not None]
        if segments:
            mk = by_ns.pop("links")
            assert mk.type == 5 and len(mk.points) == len(mk.colors) == 2 * len(segments)
            for i, lk in enumerate(segments):
                a, b = mk.points[2 * i], mk.points[2 * i + 1]
                assert (a.x, a.y, b.x, b.y) == (*lk.start, *lk.end)
                c = mk.colors[2 * i]
                rgb = {"plan": (0.12, 0.47, 1.0), "intent": (0.12, 0.47, 1.0),
                       "likelihood": (0.17, 0.75, 0.17), "relayed": (1.0, 0.55, 0.0)}[lk.kind]
                assert (c.r, c.g, c.b, c.a) == pytest.approx((*rgb, 1.0))
        if frame.lost:
            mk = by_ns.pop("lost")
            assert mk.type == 8 and mk.color.r > 0.8 and mk.color.g < 0.2
            assert [(p.x, p.y) for p in mk.points] == [lk.start for lk in frame.lost]
        assert by_ns == {}
    return got


def test_a_run_as_a_bag(runs, tmp_path):
    """Every message of a plain run's bag (2 agents, 12 steps, every belief)."""
    run = runs["plain"]
    builder, frames = run.frames(TelemetryRates(every=1))
    summary = write_rosbag(frames, tmp_path / "bag", agents=2)
    got = _check_bag(run, builder, frames, tmp_path / "bag", summary)
    assert len(got["/a0/belief"]) == len(got["/a1/belief"]) == 12
    assert (tmp_path / "bag" / "metadata.yaml").is_file()
    assert [p.suffix for p in (tmp_path / "bag").iterdir() if p.suffix != ".yaml"] == [".mcap"]


def test_messages_in_flight_lost_an_agent_down_and_an_offset_area(runs, tmp_path):
    """Latency puts messages in flight at mid-step, loss loses some, agent 1 is down at
    steps 4 .. 6 (pose, no plan nor estimate nor belief), the area's corner is not the
    origin; beliefs at a slower, staggered rate, in blocks that do not divide the grid."""
    run = runs["links"]
    rates = TelemetryRates(grid_max=7, every=2)          # 60 x 60 cells in 9 x 9 blocks
    builder, frames = run.frames(rates)
    assert builder.factor == 9
    assert any(f.flying for f in frames) and any(f.lost for f in frames)
    assert any(not v.up for f in frames for v in f.agents)
    summary = write_rosbag((f for f in frames), tmp_path / "bag", agents=2)   # a generator
    got = _check_bag(run, builder, frames, tmp_path / "bag", summary)
    grid = got["/a0/belief"][0][1]
    assert (grid.info.width, grid.info.height) == (7, 7)
    assert len(got["/a1/pose"]) == 12 and len(got["/a1/plan"]) == 9
    assert [t // 10**9 for t, _ in got["/a0/belief"]] == [0, 2, 4, 6, 8, 10]
    assert [t // 10**9 for t, _ in got["/a1/belief"]] == [1, 3, 7, 9, 11]


def test_an_existing_path_is_refused(runs, tmp_path):
    """A bag is never written over a directory or a file, which are left as they were."""
    _, frames = runs["plain"].frames()
    (tmp_path / "bag").mkdir()
    (tmp_path / "bag" / "keep.txt").write_text("mine")
    with pytest.raises(FileExistsError, match=r"rosbag '.*bag' exists already"):
        write_rosbag(frames, tmp_path / "bag", agents=2)
    assert [p.name for p in (tmp_path / "bag").iterdir()] == ["keep.txt"]
    (tmp_path / "file").write_text("mine")
    with pytest.raises(FileExistsError, match=str(tmp_path / "file")):
        write_rosbag(frames, str(tmp_path / "file"), agents=2)
    assert (tmp_path / "file").read_text() == "mine"


def test_a_failed_export_leaves_no_bag(runs, tmp_path):
    """A frame of an agent outside the team stops the export, naming it; the partial bag
    is removed, so the same path can be written again."""
    _, frames = runs["plain"].frames()
    f = frames[3]
    bad = [*frames[:3], dataclasses.replace(f, agents=[
        f.agents[0], dataclasses.replace(f.agents[1], agent=2)])]
    with pytest.raises(ValueError, match="step 3: agent 2 is not one of the team's 2"):
        write_rosbag(bad, tmp_path / "bag", agents=2)
    assert not (tmp_path / "bag").exists()
    assert write_rosbag(frames[:1], tmp_path / "bag", agents=2)["messages"] > 0


def test_occupancy_scales_to_rviz_0_to_100():
    """round(100 p / max p), row 0 first; all zero when no cell is above 0; -1 where p is
    not finite."""
    p = np.array([[0.1, 0.2], [0.005, 0.695]])
    np.testing.assert_array_equal(occupancy(p), [[14, 29], [1, 100]])
    assert occupancy(p).dtype == np.int8
    assert not occupancy(np.zeros((2, 3))).any()
    np.testing.assert_array_equal(occupancy(np.array([[np.nan, 0.5], [0.25, 0.25]])),
                                  [[-1, 100], [50, 50]])


def test_topic_types():
    assert topic_type("/a12/belief") == "nav_msgs/msg/OccupancyGrid"
    assert topic_type("/tf") == "tf2_msgs/msg/TFMessage"
    with pytest.raises(KeyError, match="/a1/nothing"):
        topic_type("/a1/nothing")


@pytest.mark.slow
def test_a_long_run_exports_quickly(runs, tmp_path):
    """300 frames of 2 agents with 100 x 100 beliefs every step (the default area's) read
    back whole (how long it takes is `searchtrack bench view`'s to measure)."""
    _, frames = runs["links"].frames()
    rng = np.random.default_rng(0)
    long = []
    for k in range(300):
        f = frames[k % len(frames)]
        agents = []
        for v in f.agents:
            b = rng.random((100, 100))
            agents.append(dataclasses.replace(v, belief=dataclasses.replace(
                frames[0].agents[0].belief, data=b / b.sum(), cell=10.0)))
        long.append(dataclasses.replace(f, step=k, time=float(k), agents=agents))
    summary = write_rosbag(long, tmp_path / "bag", agents=2)
    assert summary["topics"]["/a0/belief"] == summary["topics"]["/a1/belief_exact"] == 300
    got = _read(tmp_path / "bag")
    assert sum(len(v) for v in got.values()) == summary["messages"]
