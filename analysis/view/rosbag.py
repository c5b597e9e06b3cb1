"""A run's frames (:mod:`analysis.view.frames`) as a ROS 2 bag: a rosbag2 directory with MCAP
storage, for ``ros2 bag play BAG --clock`` and RViz 2 (``use_sim_time:=true``, fixed frame
``map``), written with the ``rosbags`` package (optional: ``pip install rosbags``; it is
imported only when a bag is written). Standard message types only (``Stores.ROS2_HUMBLE``,
also read by later distributions); metadata version 8, whose QoS strings Humble reads.

Topics (``{j}`` the agent, 0 .. M - 1), one message each per frame unless stated:

- ``/a{j}/pose`` geometry_msgs/msg/PoseStamped: UAV j's pose (x, y [m], z = 0, its heading
  [rad] as a yaw), also while its agent is down (the world still flies it);
- ``/a{j}/plan`` nav_msgs/msg/Path: its planned poses over the horizon, from its pose on
  (the track (T + 1, 3): T + 1 PoseStamped); agents up only;
- ``/a{j}/estimate`` geometry_msgs/msg/PoseWithCovarianceStamped: its estimate of the
  target, the mean (x, y [m]) and its 2 x 2 covariance [m^2] in the x, y block of the
  6 x 6 (row-major; every other entry 0); agents up only;
- ``/a{j}/belief`` nav_msgs/msg/OccupancyGrid: its belief (ny', nx'), only at the steps it
  is published (the telemetry's rate, :mod:`world.telemetry`), scaled to RViz's 0 .. 100:
  cell value ``round(100 p / max p)`` (int8), 100 at the most likely cell; not a
  probability (see ``belief_exact``);
- ``/a{j}/belief_exact`` std_msgs/msg/Float64MultiArray: the same belief's exact cell
  probabilities (sum 1), row-major, layout dims ``rows`` (size ny', stride ny' nx') and
  ``cols`` (size nx', stride nx');
- ``/target/pose`` geometry_msgs/msg/PoseStamped: the true target position (identity
  orientation);
- ``/footprints`` visualization_msgs/msg/MarkerArray: a DELETEALL, then each UAV's camera
  footprint as a closed LINE_STRIP (ns ``footprint``, id j, 5 points, 2 m wide): red if
  its sensor detected the target, else its agent's colour;
- ``/links`` visualization_msgs/msg/MarkerArray: a DELETEALL, then the team messages in
  flight at mid-step as one LINE_LIST (ns ``links``, a segment sender -> receiver each;
  plan and intent blue, likelihood green, relayed orange) and the messages lost during the
  step as red POINTS at their senders (ns ``lost``); a marker with no point is left out;
- ``/tf`` tf2_msgs/msg/TFMessage: ``map`` -> ``uav{j}`` (translation x, y, 0; the yaw) for
  every UAV;
- ``/team/entropy`` std_msgs/msg/Float64: the mean belief entropy of the agents up
  [nats] (NaN with none up).

Coordinates are the frames': frame ``map``, metres, origin at the area's south-west corner,
x east, y north, z up (every z is 0: the ground plane); headings are yaws about z, the
quaternion (0, 0, sin(psi / 2), cos(psi / 2)). Every header stamp, and every message's bag
time, is its frame's simulated time (step k at ``k dt`` [s]; the bag starts at t = 0, the
epoch, so play it with ``--clock`` and let RViz use simulated time).

A belief grid (ny', nx') is an OccupancyGrid of ``width`` nx' and ``height`` ny' cells of
``resolution`` = the published cell [m], its cell (0, 0) (row 0, the south edge; column 0,
the west edge) at the origin, row-major: exactly the belief's own layout, so no flip. With a
block factor that does not divide the grid the last row and column of blocks hold the rest
of the area (:func:`world.telemetry.coarse_belief`), so the grid may reach past the area's
north and east edges.
"""

from __future__ import annotations

import math
import re
import shutil
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from analysis.view.frames import FRAME_ID, AgentView, Belief, Frame, Link, uav_frame

__all__ = ["BAG_VERSION", "ROS_TOPICS", "agent_colour", "occupancy", "topic_type",
           "write_rosbag"]

BAG_VERSION = 8     # rosbag2 metadata version: 9 writes QoS as lists, which Humble cannot read

ROS_TOPICS: dict[str, str] = {
    "/a{j}/pose": "geometry_msgs/msg/PoseStamped",
    "/a{j}/plan": "nav_msgs/msg/Path",
    "/a{j}/estimate": "geometry_msgs/msg/PoseWithCovarianceStamped",
    "/a{j}/belief": "nav_msgs/msg/OccupancyGrid",
    "/a{j}/belief_exact": "std_msgs/msg/Float64MultiArray",
    "/target/pose": "geometry_msgs/msg/PoseStamped",
    "/footprints": "visualization_msgs/msg/MarkerArray",
    "/links": "visualization_msgs/msg/MarkerArray",
    "/tf": "tf2_msgs/msg/TFMessage",
    "/team/entropy": "std_msgs/msg/Float64",
}
"""Topic pattern (``{j}`` the agent index) -> its ROS 2 message type."""

_AGENT_TOPIC = re.compile(r"^/a\d+/")

# colours (r, g, b), each in [0, 1]
RED = (0.84, 0.15, 0.16)
_AGENT_COLOURS = tuple(tuple(int(h[i:i + 2], 16) / 255 for i in (0, 2, 4)) for h in (
    "1f77b4", "ff7f0e", "2ca02c", "9467bd", "8c564b", "e377c2", "7f7f7f", "bcbd22",
    "17becf"))                  # Matplotlib's tab10 without its red (red: a detection)
_LINK_COLOURS = {"plan": (0.12, 0.47, 1.0), "intent": (0.12, 0.47, 1.0),
                 "likelihood": (0.17, 0.75, 0.17), "relayed": (1.0, 0.55, 0.0)}
_OTHER_LINK = (0.6, 0.6, 0.6)   # a kind of message not named above
FOOTPRINT_WIDTH = 2.0           # line width of a footprint [m]
LINK_WIDTH = 1.0                # line width of a link [m]
LOST_SIZE = 8.0                 # side of a lost message's point [m]

# the NumPy type of a ROS base type (arrays and sequences of them are NumPy arrays)
_NUMPY = {"bool": np.bool_, "byte": np.uint8, "char": np.uint8, "int8": np.int8,
          "uint8": np.uint8, "int16": np.int16, "uint16": np.uint16, "int32": np.int32,
          "uint32": np.uint32, "int64": np.int64, "uint64": np.uint64, "float32": np.float32,
          "float64": np.float64}

# visualization_msgs/msg/Marker's constants
_LINE_STRIP, _LINE_LIST, _POINTS, _DELETEALL = 4, 5, 8, 3


def topic_type(topic: str) -> str:
    """The ROS 2 type of ``topic`` (``/a3/plan``: nav_msgs/msg/Path); KeyError if it is none
    of :data:`ROS_TOPICS`."""
    pattern = _AGENT_TOPIC.sub("/a{j}/", topic)
    try:
        return ROS_TOPICS[pattern]
    except KeyError:
        raise KeyError(f"topic {topic!r} is none of the bag's: {', '.join(ROS_TOPICS)}") from None


def agent_colour(agent: int) -> tuple[float, float, float]:
    """Agent ``agent``'s colour (r, g, b) in [0, 1]: never red, which marks a detection."""
    return _AGENT_COLOURS[agent % len(_AGENT_COLOURS)]


def occupancy(data: NDArray) -> NDArray[np.int8]:
    """A belief (ny, nx) of cell probabilities as OccupancyGrid cells (ny, nx) int8:
    ``round(100 p / max p)``, 0 .. 100, 100 at the most likely cell (all 0 if no cell is
    above 0); -1 (unknown) where p is not finite."""
    p = np.asarray(data, dtype=float)
    finite = np.isfinite(p)
    ok = finite.all()
    top = float(p.max() if ok else p[finite].max(initial=0.0))
    if top > 0:
        q = p if ok else np.where(finite, p, 0.0)
        out = np.clip(np.rint(100.0 * q / top), 0, 100).astype(np.int8)
    else:
        out = np.zeros(p.shape, dtype=np.int8)
    if not ok:
        out[~finite] = -1
    return out


def _stamp_ns(time: float) -> int:
    """Simulated time ``time`` [s] as whole nanoseconds (ValueError before 0 or not finite)."""
    if not (math.isfinite(time) and time >= 0):
        raise ValueError(f"frame time {time!r} s: a rosbag holds times >= 0 s only")
    return round(time * 1e9)


class _Messages:
    """Builds the messages of the bag's types from a ``rosbags`` typestore: every field a
    call leaves out gets its zero (quaternions the identity)."""

    def __init__(self, typestore: Any) -> None:
        from rosbags.interfaces import Nodetype

        self.ts = typestore
        self._node = Nodetype
        self._defaults: dict[str, dict[str, Any]] = {}

    def _zero(self, node: Any, desc: Any) -> Any:
        nt = self._node
        if node == nt.BASE:
            name = desc[0]
            if name in ("string", "wstring"):
                return ""
            if name == "bool":
                return False
            return 0.0 if name.startswith("float") else 0
        if node == nt.NAME:
            return self.new(desc)
        (sub_node, sub_desc), size = desc
        if sub_node == nt.BASE and sub_desc[0] in _NUMPY:
            return np.zeros(size if node == nt.ARRAY else 0, dtype=_NUMPY[sub_desc[0]])
        if node == nt.ARRAY:
            return [self._zero(sub_node, sub_desc) for _ in range(size)]
        return []

    def new(self, msgtype: str, **fields: Any) -> Any:
        """A ``msgtype`` message with ``fields``, the others zero."""
        defaults = self._defaults.get(msgtype)
        if defaults is None:
            defaults = {name: self._zero(node, desc)
                        for name, (node, desc) in self.ts.fielddefs[msgtype][1]}
            if msgtype == "geometry_msgs/msg/Quaternion":
                defaults["w"] = 1.0
            self._defaults[msgtype] = defaults
        return self.ts.types[msgtype](**{**defaults, **fields})

    # --- the bag's pieces ----------------------------------------------------------------

    def header(self, ns: int) -> Any:
        sec, nanosec = divmod(ns, 10**9)
        return self.new("std_msgs/msg/Header", frame_id=FRAME_ID,
                        stamp=self.new("builtin_interfaces/msg/Time", sec=sec, nanosec=nanosec))

    def point(self, x: float, y: float) -> Any:
        return self.new("geometry_msgs/msg/Point", x=float(x), y=float(y), z=0.0)

    def yaw(self, psi: float) -> Any:
        return self.new("geometry_msgs/msg/Quaternion", x=0.0, y=0.0, z=math.sin(psi / 2),
                        w=math.cos(psi / 2))

    def pose(self, x: float, y: float, psi: float = 0.0) -> Any:
        return self.new("geometry_msgs/msg/Pose", position=self.point(x, y),
                        orientation=self.yaw(float(psi)))

    def pose_stamped(self, header: Any, x: float, y: float, psi: float = 0.0) -> Any:
        return self.new("geometry_msgs/msg/PoseStamped", header=header,
                        pose=self.pose(x, y, psi))

    def colour(self, rgb: tuple[float, float, float], alpha: float = 1.0) -> Any:
        return self.new("std_msgs/msg/ColorRGBA", r=rgb[0], g=rgb[1], b=rgb[2], a=alpha)

    def marker(self, header: Any, ns: str, ident: int, kind: int, points: list,
               rgb: tuple[float, float, float], width: float, size: float = 0.0,
               colours: list | None = None) -> Any:
        return self.new("visualization_msgs/msg/Marker", header=header, ns=ns, id=ident,
                        type=kind, action=0, points=points, colors=colours or [],
                        color=self.colour(rgb),
                        scale=self.new("geometry_msgs/msg/Vector3", x=width, y=size, z=0.0))

    def delete_all(self, header: Any) -> Any:
        return self.new("visualization_msgs/msg/Marker", header=header, action=_DELETEALL)


def _frame_messages(m: _Messages, frame: Frame, agents: int,
                    ns: int) -> Iterable[tuple[str, Any]]:
    """The (topic, message) pairs of ``frame`` (stamped ``ns`` [ns]), in the order they are
    written."""
    header = m.header(ns)
    views: list[AgentView] = list(frame.agents)
    for v in views:
        if not 0 <= v.agent < agents:
            raise ValueError(f"step {frame.step}: agent {v.agent} is not one of the team's "
                             f"{agents} (0 .. {agents - 1})")
    yield "/tf", m.new("tf2_msgs/msg/TFMessage", transforms=[
        m.new("geometry_msgs/msg/TransformStamped", header=header,
              child_frame_id=uav_frame(v.agent),
              transform=m.new("geometry_msgs/msg/Transform",
                              translation=m.new("geometry_msgs/msg/Vector3",
                                                x=float(v.pose[0]), y=float(v.pose[1]), z=0.0),
                              rotation=m.yaw(float(v.pose[2]))))
        for v in views])
    for v in views:
        j = v.agent
        x, y, psi = (float(c) for c in v.pose[:3])
        yield f"/a{j}/pose", m.pose_stamped(header, x, y, psi)
        if v.up and v.track is not None:
            yield f"/a{j}/plan", m.new("nav_msgs/msg/Path", header=header, poses=[
                m.pose_stamped(header, p[0], p[1], p[2]) for p in np.asarray(v.track)])
        if v.up and v.mean is not None and v.cov is not None:
            cov = np.zeros((6, 6))
            cov[:2, :2] = np.asarray(v.cov, dtype=float)
            yield f"/a{j}/estimate", m.new(
                "geometry_msgs/msg/PoseWithCovarianceStamped", header=header,
                pose=m.new("geometry_msgs/msg/PoseWithCovariance",
                           pose=m.pose(v.mean[0], v.mean[1]), covariance=cov.ravel()))
        if v.belief is not None:
            yield from _belief_messages(m, header, j, v.belief, frame.step)
    yield "/target/pose", m.pose_stamped(header, frame.target[0], frame.target[1])
    yield "/footprints", m.new("visualization_msgs/msg/MarkerArray", markers=[
        m.delete_all(header),
        *(m.marker(header, "footprint", v.agent, _LINE_STRIP,
                   [m.point(*c) for c in (*v.footprint, v.footprint[0])],
                   RED if v.detected else agent_colour(v.agent), FOOTPRINT_WIDTH)
          for v in views)])
    yield "/links", m.new("visualization_msgs/msg/MarkerArray",
                          markers=[m.delete_all(header), *_link_markers(m, header, frame)])
    yield "/team/entropy", m.new("std_msgs/msg/Float64", data=frame.team_entropy)


def _belief_messages(m: _Messages, header: Any, j: int, belief: Belief,
                     step: int) -> Iterable[tuple[str, Any]]:
    p = np.ascontiguousarray(belief.data, dtype=np.float64)
    if p.ndim != 2:
        raise ValueError(f"step {step}: agent {j}'s belief has shape {p.shape}: (ny, nx) "
                         f"is allowed")
    ny, nx = p.shape
    yield f"/a{j}/belief", m.new(
        "nav_msgs/msg/OccupancyGrid", header=header,
        info=m.new("nav_msgs/msg/MapMetaData", map_load_time=header.stamp,
                   resolution=float(belief.cell), width=nx, height=ny, origin=m.pose(0, 0)),
        data=occupancy(p).ravel())
    dim = "std_msgs/msg/MultiArrayDimension"
    yield f"/a{j}/belief_exact", m.new(
        "std_msgs/msg/Float64MultiArray",
        layout=m.new("std_msgs/msg/MultiArrayLayout", data_offset=0, dim=[
            m.new(dim, label="rows", size=ny, stride=ny * nx),
            m.new(dim, label="cols", size=nx, stride=nx)]),
        data=p.ravel())


def _finite(xy: tuple[float, float] | None) -> bool:
    return xy is not None and math.isfinite(xy[0]) and math.isfinite(xy[1])


def _link_markers(m: _Messages, header: Any, frame: Frame) -> list:
    """The links in flight (one LINE_LIST, a segment each: those whose both ends are known)
    and the lost messages (red POINTS at their senders); a marker with no point is left
    out."""
    out = []
    flying: list[Link] = [k for k in frame.flying if _finite(k.start) and _finite(k.end)]
    if flying:
        points, colours = [], []
        for k in flying:
            assert k.end is not None
            c = m.colour(_LINK_COLOURS.get(k.kind, _OTHER_LINK))
            points += [m.point(*k.start), m.point(*k.end)]
            colours += [c, c]
        out.append(m.marker(header, "links", 0, _LINE_LIST, points,
                            _LINK_COLOURS["plan"], LINK_WIDTH, colours=colours))
    lost = [m.point(*k.start) for k in frame.lost if _finite(k.start)]
    if lost:
        out.append(m.marker(header, "lost", 0, _POINTS, lost, RED, LOST_SIZE, LOST_SIZE))
    return out


def write_rosbag(frames: Iterable[Frame], path: str | Path, agents: int) -> dict:
    """Write ``frames`` (in order; a generator is read once) of a team of ``agents`` UAVs to
    a new rosbag2 directory ``path`` with MCAP storage (the topics of this module's
    docstring; a topic is in the bag only if it gets a message). Returns ``{"messages": n,
    "topics": {topic: count}}``.

    FileExistsError naming ``path`` if it exists (a bag is never overwritten); ImportError
    without ``rosbags``; ValueError for a frame of an agent outside 0 .. agents - 1, a time
    before 0 or a belief that is not 2-D. On any error the partly written bag is removed."""
    path = Path(path)
    if not (isinstance(agents, int) and agents >= 1):
        raise ValueError(f"agents = {agents!r}: a team of at least 1 UAV is allowed")
    if path.exists() or path.is_symlink():
        raise FileExistsError(f"rosbag {str(path)!r} exists already: a bag is written to a "
                              f"new directory; remove it or name another")
    try:
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.typesys import Stores, get_typestore
    except ImportError as exc:
        raise ImportError("writing a ROS 2 bag needs the rosbags package "
                          "(pip install rosbags)") from exc

    typestore = get_typestore(Stores.ROS2_HUMBLE)
    m = _Messages(typestore)
    writer = Writer(path, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
    writer.set_custom_data("searchtrack.agents", str(agents))
    writer.open()                # FileExistsError's race: WriterError, nothing to remove
    connections: dict[str, Any] = {}
    counts: dict[str, int] = {}
    try:
        for frame in frames:
            ns = _stamp_ns(frame.time)
            for topic, msg in _frame_messages(m, frame, agents, ns):
                msgtype = msg.__msgtype__
                conn = connections.get(topic)
                if conn is None:
                    conn = connections[topic] = writer.add_connection(
                        topic, msgtype, typestore=typestore)
                writer.write(conn, ns, typestore.serialize_cdr(msg, msgtype))
                counts[topic] = counts.get(topic, 0) + 1
        writer.close()
    except BaseException:
        writer.abort()
        shutil.rmtree(path, ignore_errors=True)
        raise
    return {"messages": sum(counts.values()), "topics": counts}
