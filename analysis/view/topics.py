"""The Foxglove topics of a run: the same channels for the live view (a Foxglove WebSocket
server, ``searchtrack run --live``, ``searchtrack watch``) and for MCAP files (``run
--record``, ``searchtrack export RUN --mcap``), written with ``foxglove-sdk`` (the ``viz``
extra; imported only here).

Every message is stamped with the step's simulated time ``k dt`` (its log time and its
``timestamp``), in the frame ``map`` (metres, origin at the area's south-west corner; see
:mod:`analysis.view.frames`). Topics (``{j}`` an agent's index):

==========================  =======================  =========================================
topic                       schema                   what it shows
==========================  =======================  =========================================
``/a{j}/belief``            ``foxglove.Grid``        agent j's belief P(x_k | z_{1:k}) after
                                                     fusing step k (Eq. 27, 29): one float32
                                                     field ``probability`` per cell, summing to
                                                     1; at the stated resolution and rate
                                                     (:mod:`world.telemetry`)
``/a{j}/stats``             JSON                     agent j's scalars: ``entropy`` [nats],
                                                     ``error_m`` (estimate to truth [m]),
                                                     ``plan_ms`` [ms], ``bytes`` (sent this
                                                     step), ``detected``, ``up``
``/team/stats``             JSON                     the team's: mean ``entropy`` and
                                                     ``error_m``, ``bytes``, ``in_flight``,
                                                     ``lost``, ``detections`` (this step)
``/scene/uavs``             ``foxglove.SceneUpdate`` each UAV: an arrow along its heading and
                                                     its name (grey while its agent is down)
``/scene/plans``            ``foxglove.SceneUpdate`` each agent's planned track over the
                                                     horizon (its plan's turn rates flown)
``/scene/footprints``       ``foxglove.SceneUpdate`` each camera footprint (red: a detection)
``/scene/target``           ``foxglove.SceneUpdate`` the target's true position
``/scene/estimates``        ``foxglove.SceneUpdate`` each agent's estimate: its mean and the
                                                     95 % ellipse of its covariance
``/scene/detections``       ``foxglove.SceneUpdate`` the footprints that detected this step
``/scene/links``            ``foxglove.SceneUpdate`` team messages in flight at mid-step (a
                                                     line from where the sender was to where
                                                     the receiver was: plans blue, likelihoods
                                                     green, relayed copies orange) and those
                                                     lost (a red cross at the sender)
``/events``                 ``foxglove.Log``         detections, outages and rejoins, as text
``/tf``                     ``foxglove.FrameTransforms``  ``map`` -> ``uav{j}``: each UAV's pose
==========================  =======================  =========================================

Each scene message first deletes every entity of its topic, then draws the step's: a
message is the whole picture of its step.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from analysis.view.frames import FRAME_ID, Frame, Link, uav_frame

__all__ = ["SCENE_TOPICS", "FoxgloveTopics", "topic_names", "write_mcap"]

SCENE_TOPICS = ("/scene/uavs", "/scene/plans", "/scene/footprints", "/scene/target",
                "/scene/estimates", "/scene/detections", "/scene/links")
ELLIPSE_SCALE = math.sqrt(5.991464547107979)   # the 95 % ellipse of a 2-D Gaussian (chi2_2)
ELLIPSE_POINTS = 48
PALETTE = [(0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.58, 0.4, 0.74),
           (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.5, 0.5, 0.5), (0.74, 0.74, 0.13),
           (0.09, 0.75, 0.81)]
KIND_COLOUR = {"plan": (0.2, 0.4, 1.0), "intent": (0.2, 0.4, 1.0),
               "likelihood": (0.1, 0.8, 0.2), "relayed": (1.0, 0.6, 0.1)}

_AGENT_STATS = {"type": "object", "properties": {
    "step": {"type": "integer"}, "time": {"type": "number", "description": "[s]"},
    "entropy": {"type": ["number", "null"], "description": "[nats]"},
    "error_m": {"type": ["number", "null"], "description": "estimate to truth [m]"},
    "plan_ms": {"type": ["number", "null"], "description": "plan wall time [ms]"},
    "bytes": {"type": "integer", "description": "sent this step [bytes]"},
    "detected": {"type": "boolean"}, "up": {"type": "boolean"}}}
_TEAM_STATS = {"type": "object", "properties": {
    "step": {"type": "integer"}, "time": {"type": "number", "description": "[s]"},
    "entropy": {"type": ["number", "null"], "description": "mean over the agents [nats]"},
    "error_m": {"type": ["number", "null"], "description": "mean over the agents [m]"},
    "bytes": {"type": "integer", "description": "the team's, this step [bytes]"},
    "in_flight": {"type": "integer"}, "lost": {"type": "integer"},
    "detections": {"type": "integer"}}}


def topic_names(agents: int) -> list[str]:
    """Every topic of a team of ``agents``, in the order the channels are made."""
    per = [t for j in range(agents) for t in (f"/a{j}/belief", f"/a{j}/stats")]
    return [*per, "/team/stats", *SCENE_TOPICS, "/events", "/tf"]


def _num(x: float) -> float | None:
    """JSON has no NaN: None for a value not known."""
    return None if x is None or not math.isfinite(x) else float(x)


class FoxgloveTopics:
    """The channels of a team of ``agents`` in a Foxglove ``context`` (a server and/or an
    MCAP writer attached to it receive what :meth:`publish` logs)."""

    def __init__(self, agents: int, context) -> None:
        import foxglove
        from foxglove import channels as ch
        from foxglove import messages as fm

        self.fm = fm
        self.agents = agents
        self.beliefs = [ch.GridChannel(f"/a{j}/belief", context=context) for j in range(agents)]
        self.stats = [foxglove.Channel(f"/a{j}/stats", schema=_AGENT_STATS, context=context)
                      for j in range(agents)]
        self.team = foxglove.Channel("/team/stats", schema=_TEAM_STATS, context=context)
        self.scene = {t: ch.SceneUpdateChannel(t, context=context) for t in SCENE_TOPICS}
        self.events = ch.LogChannel("/events", context=context)
        self.tf = ch.FrameTransformsChannel("/tf", context=context)
        self.logged = 0

    # --- primitives ------------------------------------------------------------------------

    def _colour(self, rgb, a: float = 1.0):
        return self.fm.Color(r=rgb[0], g=rgb[1], b=rgb[2], a=a)

    def _pose(self, x: float = 0.0, y: float = 0.0, z: float = 0.0, yaw: float = 0.0):
        fm = self.fm
        return fm.Pose(position=fm.Vector3(x=float(x), y=float(y), z=float(z)),
                       orientation=fm.Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2),
                                                 w=math.cos(yaw / 2)))

    def _line(self, pts, rgb, kind="strip", thickness: float = 2.0, a: float = 1.0):
        fm = self.fm
        t = {"strip": fm.LinePrimitiveLineType.LineStrip,
             "loop": fm.LinePrimitiveLineType.LineLoop,
             "list": fm.LinePrimitiveLineType.LineList}[kind]
        return fm.LinePrimitive(type=t, pose=self._pose(), thickness=thickness,
                                points=[fm.Point3(x=float(p[0]), y=float(p[1]), z=0.0)
                                        for p in pts], color=self._colour(rgb, a))

    def _text(self, x, y, text, rgb=(1.0, 1.0, 1.0)):
        return self.fm.TextPrimitive(pose=self._pose(x, y, 5.0), billboard=True, font_size=14.0,
                                     scale_invariant=True, color=self._colour(rgb), text=text)

    def _entity(self, stamp, eid: str, **prims):
        return self.fm.SceneEntity(timestamp=stamp, frame_id=FRAME_ID, id=eid, **prims)

    def _update(self, topic: str, stamp, entities: list, log_time: int) -> None:
        fm = self.fm
        msg = fm.SceneUpdate(
            deletions=[fm.SceneEntityDeletion(timestamp=stamp,
                                              type=fm.SceneEntityDeletionType.All)],
            entities=entities)
        self.scene[topic].log(msg, log_time=log_time)
        self.logged += 1

    # --- a frame ---------------------------------------------------------------------------

    def publish(self, frame: Frame) -> int:
        """Log every topic's message of ``frame``; returns how many were logged."""
        fm = self.fm
        before = self.logged
        t_ns = round(frame.time * 1e9)
        stamp = fm.Timestamp(sec=t_ns // 10**9, nsec=t_ns % 10**9)
        palette = [PALETTE[j % len(PALETTE)] for j in range(self.agents)]
        for a in frame.agents:
            if a.belief is not None:
                b = a.belief
                # float32 on the wire: half the bytes of a view's largest messages, 7
                # significant digits of each cell (the exact beliefs: the ROS 2 bag's
                # belief_exact, or the run's replay)
                data = np.ascontiguousarray(b.data, dtype="<f4")
                self.beliefs[a.agent].log(fm.Grid(
                    timestamp=stamp, frame_id=FRAME_ID, pose=self._pose(),
                    column_count=data.shape[1], cell_size=fm.Vector2(x=b.cell, y=b.cell),
                    row_stride=4 * data.shape[1], cell_stride=4,
                    fields=[fm.PackedElementField(
                        name="probability", offset=0,
                        type=fm.PackedElementFieldNumericType.Float32)],
                    data=data.tobytes()), log_time=t_ns)
                self.logged += 1
            self.stats[a.agent].log({
                "step": frame.step, "time": frame.time, "entropy": _num(a.entropy),
                "error_m": _num(a.error_m), "plan_ms": _num(a.plan_ms),
                "bytes": int(a.step_bytes), "detected": bool(a.detected), "up": bool(a.up)},
                log_time=t_ns)
            self.logged += 1
        self.team.log({
            "step": frame.step, "time": frame.time, "entropy": _num(frame.team_entropy),
            "error_m": _num(frame.team_error_m),
            "bytes": int(sum(a.step_bytes for a in frame.agents)),
            "in_flight": len(frame.flying), "lost": len(frame.lost),
            "detections": sum(a.detected for a in frame.agents)}, log_time=t_ns)
        self.logged += 1

        uavs, plans, feet, ests, dets = [], [], [], [], []
        for a in frame.agents:
            rgb = palette[a.agent] if a.up else (0.6, 0.6, 0.6)
            x, y, psi = (float(v) for v in a.pose)
            uavs.append(self._entity(stamp, uav_frame(a.agent), arrows=[fm.ArrowPrimitive(
                pose=self._pose(x, y, 0.0, psi), shaft_length=30.0, shaft_diameter=6.0,
                head_length=15.0, head_diameter=14.0, color=self._colour(rgb))],
                texts=[self._text(x, y, f"a{a.agent}" + ("" if a.up else " (down)"))]))
            red = (1.0, 0.1, 0.1)
            feet.append(self._entity(stamp, f"footprint{a.agent}", lines=[self._line(
                a.footprint, red if a.detected else rgb, "loop")]))
            if a.detected:
                dets.append(self._entity(stamp, f"detection{a.agent}", lines=[self._line(
                    a.footprint, red, "loop", thickness=6.0)], texts=[self._text(
                        *a.footprint.mean(axis=0), f"a{a.agent} detected", red)]))
            if not a.up:
                continue
            if a.track is not None:
                plans.append(self._entity(stamp, f"plan{a.agent}", lines=[self._line(
                    a.track[:, :2], rgb, "strip")]))
            if a.mean is not None and a.cov is not None:
                ests.append(self._entity(stamp, f"estimate{a.agent}", spheres=[
                    fm.SpherePrimitive(pose=self._pose(*a.mean), size=fm.Vector3(
                        x=8.0, y=8.0, z=8.0), color=self._colour(rgb))],
                    lines=[self._line(_ellipse(a.mean, a.cov), rgb, "loop", a=0.8)]))
        target = self._entity(stamp, "target", spheres=[fm.SpherePrimitive(
            pose=self._pose(*frame.target), size=fm.Vector3(x=15.0, y=15.0, z=15.0),
            color=self._colour((1.0, 0.0, 0.0)))])
        links = [self._link_entity(stamp, n, m) for n, m in enumerate(frame.flying)
                 if m.end is not None]
        links += [self._lost_entity(stamp, n, m) for n, m in enumerate(frame.lost)
                  if math.isfinite(m.start[0])]
        for topic, ents in zip(SCENE_TOPICS, (uavs, plans, feet, [target], ests, dets, links),
                               strict=True):
            self._update(topic, stamp, ents, t_ns)
        for text in frame.events:
            self.events.log(fm.Log(timestamp=stamp, level=fm.LogLevel.Info, message=text,
                                   name="searchtrack"), log_time=t_ns)
            self.logged += 1
        self.tf.log(fm.FrameTransforms(transforms=[fm.FrameTransform(
            timestamp=stamp, parent_frame_id=FRAME_ID, child_frame_id=uav_frame(a.agent),
            translation=fm.Vector3(x=float(a.pose[0]), y=float(a.pose[1]), z=0.0),
            rotation=fm.Quaternion(x=0.0, y=0.0, z=math.sin(a.pose[2] / 2),
                                   w=math.cos(a.pose[2] / 2))) for a in frame.agents]),
            log_time=t_ns)
        self.logged += 1
        return self.logged - before

    def _link_entity(self, stamp, n: int, m: Link):
        return self._entity(stamp, f"{m.kind}:{m.src}->{m.dst}:{n}", lines=[self._line(
            [m.start, m.end], KIND_COLOUR.get(m.kind, (1.0, 1.0, 1.0)), "strip",
            thickness=1.5, a=0.8)])

    def _lost_entity(self, stamp, n: int, m: Link):
        x, y = m.start
        d = 12.0
        return self._entity(stamp, f"lost:{m.kind}:{m.src}->{m.dst}:{n}", lines=[self._line(
            [(x - d, y - d), (x + d, y + d), (x - d, y + d), (x + d, y - d)], (1.0, 0.0, 0.0),
            "list", thickness=3.0)])


def _ellipse(mean, cov) -> np.ndarray:
    """(ELLIPSE_POINTS, 2) points of the 95 % ellipse of N(mean, cov) [m]."""
    cov = np.asarray(cov, dtype=float)
    w, v = np.linalg.eigh(0.5 * (cov + cov.T))
    ang = np.linspace(0.0, 2 * np.pi, ELLIPSE_POINTS, endpoint=False)
    circle = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    return np.asarray(mean, dtype=float) + ELLIPSE_SCALE * (circle * np.sqrt(
        np.maximum(w, 0.0))) @ v.T


def write_mcap(frames: Iterable[Frame], path: str | Path, agents: int,
               metadata: dict[str, str] | None = None) -> int:
    """Write ``frames`` to a new MCAP file ``path`` (FileExistsError if it exists) with the
    topics of :class:`FoxgloveTopics`; returns the number of messages."""
    import foxglove

    path = Path(path)
    if path.exists():
        raise FileExistsError(f"{path} exists: an export does not overwrite a file")
    ctx = foxglove.Context()
    writer = foxglove.open_mcap(path, context=ctx)
    try:
        topics = FoxgloveTopics(agents, ctx)
        if metadata:
            writer.write_metadata("searchtrack", metadata)
        for frame in frames:
            topics.publish(frame)
    finally:
        writer.close()
    return topics.logged
