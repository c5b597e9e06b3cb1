"""The street-network truth model of a ground target.

A :class:`StreetNetwork` is an undirected graph of straight street centre lines (nodes at
intersections and street ends, one edge per street piece between two nodes) with a common
street width. A :class:`StreetTarget` is a vehicle driving along those centre lines: a noisy
speed, random stops, and a turn choice at every node (straight / left / right / back).

Everything random draws from the ``numpy.random.Generator`` passed in, so a seed fixes the
trajectory exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["TURNS", "StreetNetwork", "StreetTarget", "street_mask", "street_network",
           "street_target"]

TURNS = ("straight", "left", "right", "back")
"""The turn classes at a node, in the order of :class:`StreetTarget`'s ``turn``."""

_STRAIGHT_MAX = 0.25 * math.pi   # |turn angle| <= pi/4 is "straight" [rad]


def _cross(a: NDArray, b: NDArray) -> NDArray:
    """z component of the cross product of (..., 2) vectors."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _segment_dist2(px: NDArray, py: NDArray, a: NDArray, d: NDArray) -> NDArray:
    """Squared distance [m^2] of points (px, py) (broadcastable arrays [m]) from the segment
    ``a`` .. ``a + d`` (a, d: (2,) [m], d non-zero)."""
    ex, ey = px - a[0], py - a[1]
    t = np.clip((ex * d[0] + ey * d[1]) / float(d @ d), 0.0, 1.0)
    return (ex - t * d[0]) ** 2 + (ey - t * d[1]) ** 2


def _components(pts: NDArray, tol: float) -> NDArray[np.int64]:
    """Connected components of the points (m, 2) [m] under "closer than or at ``tol``":
    (m,) label of each point, the smallest point index in its component."""
    m = len(pts)
    labels = np.arange(m)
    if m < 2:
        return labels
    order = np.argsort(pts[:, 0], kind="stable")
    xs = pts[order]
    links = []
    k = 1
    while k < m:
        near_x = xs[k:, 0] - xs[:-k, 0] <= tol
        if not near_x.any():
            break                              # x sorted: farther offsets are farther apart
        i = np.flatnonzero(near_x)
        close = np.hypot(*(xs[i + k] - xs[i]).T) <= tol
        links.append(np.stack([order[i[close]], order[i[close] + k]], axis=1))
        k += 1
    if not links:
        return labels
    pair = np.concatenate(links)
    if len(pair) == 0:
        return labels
    a, b = pair[:, 0], pair[:, 1]
    while True:                                # min-label propagation with pointer jumping
        old = labels.copy()
        low = np.minimum(labels[a], labels[b])
        np.minimum.at(labels, a, low)
        np.minimum.at(labels, b, low)
        labels = labels[labels]
        if np.array_equal(labels, old):
            return labels


@dataclass(frozen=True, eq=False)
class StreetNetwork:
    """Straight streets as an undirected graph.

    Attributes
    ----------
    nodes : (n, 2) float64 [m]
        Intersections and street ends.
    edges : (e, 2) int64
        Node indices of each street piece; undirected, no duplicates, no self-loops, no
        zero-length edges, at least one edge.
    width : float
        Street width [m].

    The arrays are copied and made read-only on construction.
    """

    nodes: NDArray
    edges: NDArray
    width: float

    def __post_init__(self) -> None:
        nodes = np.array(self.nodes, dtype=float)
        if nodes.size == 0:
            nodes = nodes.reshape(0, 2)
        edges_in = np.asarray(self.edges)
        if nodes.ndim != 2 or nodes.shape[1] != 2:
            raise ValueError(f"nodes must have shape (n, 2), got {nodes.shape}")
        if not np.all(np.isfinite(nodes)):
            raise ValueError("nodes must be finite")
        if edges_in.size and not np.issubdtype(edges_in.dtype, np.integer):
            if not np.all(np.asarray(edges_in, dtype=float) % 1 == 0):
                raise ValueError("edges must hold integer node indices")
        edges = np.array(edges_in, dtype=np.int64)
        if edges.size == 0:
            edges = edges.reshape(0, 2)
        if edges.ndim != 2 or edges.shape[1] != 2:
            raise ValueError(f"edges must have shape (e, 2), got {edges.shape}")
        if len(edges) == 0:
            raise ValueError("a street network needs at least one edge")
        if edges.min() < 0 or edges.max() >= len(nodes):
            raise ValueError(f"edges must index nodes 0 .. {len(nodes) - 1}")
        loops = np.flatnonzero(edges[:, 0] == edges[:, 1])
        if len(loops):
            raise ValueError(f"edge {loops[0]} joins node {edges[loops[0], 0]} to itself")
        canon = np.sort(edges, axis=1)
        _, first, count = np.unique(canon, axis=0, return_index=True, return_counts=True)
        if np.any(count > 1):
            row = canon[first[np.argmax(count > 1)]]
            raise ValueError(f"duplicate edge between nodes {row[0]} and {row[1]}")
        vec = nodes[edges[:, 1]] - nodes[edges[:, 0]]
        lengths = np.hypot(vec[:, 0], vec[:, 1])
        zero = np.flatnonzero(lengths <= 0.0)
        if len(zero):
            raise ValueError(f"edge {zero[0]} has zero length")
        width = float(self.width)
        if not (math.isfinite(width) and width > 0.0):
            raise ValueError(f"width must be a positive finite number of metres, got {width}")
        # Incident edges per node, CSR: edges _inc[_ptr[v]:_ptr[v + 1]], ascending.
        ends = np.concatenate([edges[:, 0], edges[:, 1]])
        eidx = np.concatenate([np.arange(len(edges)), np.arange(len(edges))])
        inc = eidx[np.lexsort((eidx, ends))]
        ptr = np.concatenate([[0], np.cumsum(np.bincount(ends, minlength=len(nodes)))])
        for arr in (nodes, edges, vec, lengths, inc, ptr):
            arr.setflags(write=False)
        object.__setattr__(self, "nodes", nodes)
        object.__setattr__(self, "edges", edges)
        object.__setattr__(self, "width", width)
        object.__setattr__(self, "_vec", vec)
        object.__setattr__(self, "_len", lengths)
        object.__setattr__(self, "_cum", np.cumsum(lengths))
        object.__setattr__(self, "_inc", inc)
        object.__setattr__(self, "_ptr", ptr)
        object.__setattr__(self, "_turn_cache", {})

    # ---------------------------------------------------------------- construction
    @classmethod
    def grid(cls, lo: ArrayLike, hi: ArrayLike, spacing: float, width: float) -> StreetNetwork:
        """A Manhattan grid of streets in the box ``[lo, hi]``.

        Streets along x and along y every ``spacing`` [m], the first ``spacing/2`` in from the
        west / south edge (streets strictly inside the box), each running the full extent of
        the box. Nodes at every crossing and at the street ends on the box's edge; an edge
        between neighbouring nodes along each street.

        Parameters
        ----------
        lo, hi : (2,) [m]
            South-west and north-east corners, ``lo < hi``.
        spacing : float
            Distance between parallel streets [m], > 0.
        width : float
            Street width [m].
        """
        lo = np.asarray(lo, dtype=float).reshape(2)
        hi = np.asarray(hi, dtype=float).reshape(2)
        spacing = float(spacing)
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
            raise ValueError(f"grid box needs finite lo < hi, got lo={lo}, hi={hi}")
        if not (math.isfinite(spacing) and spacing > 0.0):
            raise ValueError(f"spacing must be positive, got {spacing}")
        streets = []                           # street positions per axis [m]
        for ax in range(2):
            n = math.floor((hi[ax] - lo[ax]) / spacing + 0.5)   # candidates lo + (k + 1/2) s
            pos = lo[ax] + (np.arange(n + 1) + 0.5) * spacing
            streets.append(pos[pos < hi[ax] - 1e-9 * spacing])
        sx, sy = streets                       # x of streets along y, y of streets along x
        if len(sx) == 0 and len(sy) == 0:
            raise ValueError(f"no street fits a box of {hi - lo} m at spacing {spacing} m")
        gx = np.concatenate([[lo[0]], sx, [hi[0]]])
        gy = np.concatenate([[lo[1]], sy, [hi[1]]])
        on_x = np.zeros(len(gx), bool)         # column a is a street along y
        on_x[1:-1] = True
        on_y = np.zeros(len(gy), bool)
        on_y[1:-1] = True
        keep = on_y[:, None] | on_x[None, :]   # (len(gy), len(gx)) lattice points on a street
        ids = np.full(keep.shape, -1, dtype=np.int64)
        ids[keep] = np.arange(int(keep.sum()))
        yy, xx = np.meshgrid(gy, gx, indexing="ij")
        nodes = np.stack([xx[keep], yy[keep]], axis=1)
        along_x = np.stack([ids[on_y, :-1].ravel(), ids[on_y, 1:].ravel()], axis=1)
        along_y = np.stack([ids[:-1, on_x].ravel(), ids[1:, on_x].ravel()], axis=1)
        return cls(nodes, np.concatenate([along_x, along_y]), width)

    @classmethod
    def from_segments(cls, segments: ArrayLike, width: float, tol: float = 1e-6
                      ) -> StreetNetwork:
        """A network from any set of straight street segments.

        Each segment is split at every point where another crosses or touches it (crossings,
        T-junctions where an end lies within ``tol`` of another segment, collinear overlaps);
        points closer than ``tol`` are merged into one node (at a segment end where the merged
        points include one); repeated street pieces are kept once.

        Parameters
        ----------
        segments : (S, 4) [m]
            ``[x0, y0, x1, y1]`` per segment.
        width : float
            Street width [m].
        tol : float
            Merge distance [m], > 0.

        Raises
        ------
        ValueError
            Naming the segment index, for a non-finite coordinate or a zero-length segment
            (ends within ``tol``).
        """
        seg = np.asarray(segments, dtype=float)
        if seg.ndim != 2 or seg.shape[1] != 4 or len(seg) == 0:
            raise ValueError(f"segments must have shape (S, 4) with S >= 1, got {seg.shape}")
        tol = float(tol)
        if not (math.isfinite(tol) and tol > 0.0):
            raise ValueError(f"tol must be a positive distance, got {tol}")
        bad = np.flatnonzero(~np.all(np.isfinite(seg), axis=1))
        if len(bad):
            raise ValueError(f"segment {bad[0]} has a non-finite coordinate: {seg[bad[0]]}")
        p, q = seg[:, :2], seg[:, 2:]
        r = q - p
        rlen = np.hypot(r[:, 0], r[:, 1])
        short = np.flatnonzero(rlen <= tol)
        if len(short):
            raise ValueError(f"segment {short[0]} has zero length (its ends are within "
                             f"tol = {tol:g} m): {seg[short[0]]}")
        S = len(seg)
        idx = np.arange(S)
        # Split points: (segment, t in [0, 1], x, y); the segment ends first.
        sid = [idx, idx]
        st = [np.zeros(S), np.ones(S)]
        sxy = [p, q]
        # Proper crossings of non-parallel pairs, one shared point for both segments.
        i, j = np.triu_indices(S, 1)
        if len(i):
            den = _cross(r[i], r[j])
            ok = np.abs(den) > 1e-12 * rlen[i] * rlen[j]
            i, j, den = i[ok], j[ok], den[ok]
            qp = p[j] - p[i]
            t = _cross(qp, r[j]) / den
            u = _cross(qp, r[i]) / den
            slack_i, slack_j = tol / rlen[i], tol / rlen[j]
            hit = (t >= -slack_i) & (t <= 1 + slack_i) & (u >= -slack_j) & (u <= 1 + slack_j)
            i, j, t, u = i[hit], j[hit], np.clip(t[hit], 0, 1), np.clip(u[hit], 0, 1)
            xy = p[i] + t[:, None] * r[i]
            sid += [i, j]
            st += [t, u]
            sxy += [xy, xy]
        # Ends of segment j lying within tol of segment i (T-junctions, collinear overlaps).
        i, j = np.nonzero(~np.eye(S, dtype=bool))
        for end in (p, q):
            e = end[j]
            t = np.clip(np.einsum("ij,ij->i", e - p[i], r[i]) / rlen[i] ** 2, 0.0, 1.0)
            near = np.hypot(*(p[i] + t[:, None] * r[i] - e).T) <= tol
            sid.append(i[near])
            st.append(t[near])
            sxy.append(e[near])
        sid, st, sxy = np.concatenate(sid), np.concatenate(st), np.concatenate(sxy)
        # Merge: exact duplicates first, then chains of points within tol.
        uniq, inv = np.unique(sxy, axis=0, return_inverse=True)
        inv = inv.ravel()
        prio = np.full(len(uniq), len(sxy))
        np.minimum.at(prio, inv, np.arange(len(sxy)))       # earliest occurrence (ends first)
        comp = _components(uniq, tol)
        _, comp_id = np.unique(comp, return_inverse=True)
        order = np.lexsort((prio, comp_id))                  # per group, earliest first
        first = order[np.r_[True, comp_id[order][1:] != comp_id[order][:-1]]]
        nodes = uniq[first]                                  # group k's node at its earliest
        node_of = comp_id.ravel()[inv]
        # Consecutive split points along each segment give the edges.
        o = np.lexsort((st, sid))
        a, b = node_of[o[:-1]], node_of[o[1:]]
        same = (sid[o[:-1]] == sid[o[1:]]) & (a != b)
        edges = np.unique(np.sort(np.stack([a[same], b[same]], axis=1), axis=1), axis=0)
        used = np.unique(edges)
        remap = np.full(len(nodes), -1, dtype=np.int64)
        remap[used] = np.arange(len(used))
        return cls(nodes[used], remap[edges], width)

    # ---------------------------------------------------------------- geometry
    @property
    def length(self) -> float:
        """Total street (centre-line) length [m]."""
        return float(self._cum[-1])

    @property
    def edge_lengths(self) -> NDArray[np.float64]:
        """(e,) length of each edge [m] (read-only)."""
        return self._len

    def edge_vectors(self) -> NDArray[np.float64]:
        """(e, 2) vector from node ``edges[:, 0]`` to node ``edges[:, 1]`` of each edge [m]."""
        return self._vec.copy()

    def degree(self) -> NDArray[np.int64]:
        """(n,) number of edges at each node."""
        return np.diff(self._ptr)

    def mask(self, xs: ArrayLike, ys: ArrayLike, sub: int = 4, cell: float | None = None
             ) -> NDArray[np.float64]:
        """Fraction of each grid cell that lies on a street.

        A point is on a street when it lies within ``width/2`` of an edge's centre-line
        segment (so street ends are rounded). The fraction is estimated on ``sub x sub``
        evenly spaced points per cell (cell-centred sub-cells).

        Parameters
        ----------
        xs : (nx,) [m], ys : (ny,) [m]
            Ascending, evenly spaced cell centres of square cells.
        sub : int
            Sample points per cell side, >= 1.
        cell : float, optional
            Cell side [m]; by default ``xs[1] - xs[0]``, or ``ys[1] - ys[0]`` when nx == 1.

        Returns
        -------
        (ny, nx) float64 in [0, 1].
        """
        xs = np.asarray(xs, dtype=float).ravel()
        ys = np.asarray(ys, dtype=float).ravel()
        sub = int(sub)
        if sub < 1:
            raise ValueError(f"sub must be >= 1, got {sub}")
        if len(xs) == 0 or len(ys) == 0:
            raise ValueError("mask needs at least one cell centre along each axis")
        if cell is None:
            if len(xs) > 1:
                cell = xs[1] - xs[0]
            elif len(ys) > 1:
                cell = ys[1] - ys[0]
            else:
                raise ValueError("a single cell needs cell= (its side [m])")
        cell = float(cell)
        if not (math.isfinite(cell) and cell > 0.0):
            raise ValueError(f"cell side must be positive, got {cell}")
        off = ((np.arange(sub) + 0.5) / sub - 0.5) * cell
        px = (xs[:, None] + off).ravel()       # (nx * sub,) sample x, ascending
        py = (ys[:, None] + off).ravel()       # (ny * sub,)
        inside = np.zeros((len(py), len(px)), dtype=bool)
        half = 0.5 * self.width
        r2 = half * half
        a_all = self.nodes[self.edges[:, 0]]
        b_all = self.nodes[self.edges[:, 1]]
        lo = np.minimum(a_all, b_all) - half
        hi = np.maximum(a_all, b_all) + half
        ix0 = np.searchsorted(px, lo[:, 0], side="left")
        ix1 = np.searchsorted(px, hi[:, 0], side="right")
        iy0 = np.searchsorted(py, lo[:, 1], side="left")
        iy1 = np.searchsorted(py, hi[:, 1], side="right")
        for k in np.flatnonzero((ix1 > ix0) & (iy1 > iy0)):
            d2 = _segment_dist2(px[None, ix0[k]:ix1[k]], py[iy0[k]:iy1[k], None],
                                a_all[k], self._vec[k])
            inside[iy0[k]:iy1[k], ix0[k]:ix1[k]] |= d2 <= r2
        return inside.reshape(len(ys), sub, len(xs), sub).mean(axis=(1, 3))

    def nearest(self, xy: ArrayLike) -> tuple[int, float]:
        """The point of the network closest to ``xy`` (2,) [m].

        Returns
        -------
        (edge, s) : the edge index (the lowest on a tie) and the distance [m] along it from its
        node ``edges[edge, 0]``, in ``[0, edge length]``.
        """
        xy = np.asarray(xy, dtype=float).reshape(2)
        if not np.all(np.isfinite(xy)):
            raise ValueError(f"nearest needs a finite point, got {xy}")
        a = self.nodes[self.edges[:, 0]]
        t = np.clip(((xy - a) * self._vec).sum(axis=1) / self._len**2, 0.0, 1.0)
        d2 = ((a + t[:, None] * self._vec - xy) ** 2).sum(axis=1)
        e = int(np.argmin(d2))
        return e, float(t[e] * self._len[e])

    def point(self, edge: int, s: float) -> NDArray[np.float64]:
        """(2,) position [m] at distance ``s`` [m] (in ``[0, edge length]``) along ``edge``
        from its node ``edges[edge, 0]``."""
        a = self.nodes[self.edges[edge, 0]]
        return a + (s / self._len[edge]) * self._vec[edge]

    def sample(self, rng: np.random.Generator) -> tuple[int, float]:
        """A point uniform over the network's length: ``(edge, s)``, s [m] from the edge's
        node 0 (one ``rng.random()`` draw)."""
        u = rng.random() * self._cum[-1]
        e = min(int(np.searchsorted(self._cum, u, side="right")), len(self._cum) - 1)
        s = u - (self._cum[e - 1] if e > 0 else 0.0)
        return e, float(min(max(s, 0.0), self._len[e]))

    # ---------------------------------------------------------------- turns
    def turn_options(self, edge: int, forward: bool
                     ) -> tuple[tuple[tuple[int, bool], ...], ...]:
        """The onward choices at the end of a directed edge, by turn class.

        ``edge`` travelled from node 0 to node 1 (``forward``) or back. Every other edge at the
        arrival node is classed by its signed turn angle ``a`` in (-pi, pi] from the arrival
        heading: ``|a| <= pi/4`` straight, ``a > pi/4`` left, ``a < -pi/4`` right; "back" is
        the U-turn onto ``edge``.

        Returns
        -------
        4 tuples in :data:`TURNS` order, each of ``(edge, forward)`` directed onward edges
        (ascending edge index); "back" always holds the one U-turn.
        """
        key = (int(edge), bool(forward))
        hit = self._turn_cache.get(key)
        if hit is not None:
            return hit
        e, fwd = key
        node = int(self.edges[e, 1] if fwd else self.edges[e, 0])
        h = self._vec[e] if fwd else -self._vec[e]
        classes: tuple[list, list, list] = ([], [], [])
        for c in self._inc[self._ptr[node]:self._ptr[node + 1]]:
            c = int(c)
            if c == e:
                continue
            c_fwd = bool(self.edges[c, 0] == node)
            v = self._vec[c] if c_fwd else -self._vec[c]
            ang = math.atan2(h[0] * v[1] - h[1] * v[0], h[0] * v[0] + h[1] * v[1])
            if ang == -math.pi:
                ang = math.pi
            k = 0 if abs(ang) <= _STRAIGHT_MAX else (1 if ang > 0 else 2)
            classes[k].append((c, c_fwd))
        out = (*(tuple(cl) for cl in classes), ((e, not fwd),))
        self._turn_cache[key] = out
        return out


class StreetTarget:
    """A vehicle that drives along the street centre lines.

    Parameters
    ----------
    network : StreetNetwork
    speed : float
        Mean speed while moving [m/s], >= 0.
    speed_std : float
        Standard deviation of the speed, drawn afresh each step [m/s], >= 0.
    turn : (4,) probabilities
        Of the turn classes :data:`TURNS` (straight, left, right, back) at a node; >= 0,
        summing to 1.
    stop_prob : float
        Probability per moving step of starting a stop instead of moving, in [0, 1].
    stop_time : float
        Mean stop duration [s], >= 0; a stop lasts a geometric number of steps with mean
        ``max(1, stop_time / dt)``.
    dt : float
        Time step [s], > 0.

    Notes
    -----
    Per moving step the random draws are, in order: one uniform for the stop decision (only
    when ``stop_prob > 0``), then either the geometric stop length or one normal for the
    speed, then at each node passed a uniform for the turn class (only when more than one
    class has positive probability) and an integer for the edge within the class (only when
    the class holds more than one edge). Steps inside a stop draw nothing.
    """

    def __init__(self, network: StreetNetwork, speed: float, speed_std: float,
                 turn: ArrayLike, stop_prob: float, stop_time: float, dt: float) -> None:
        self.network = network
        self.speed = self._check("speed", speed, 0.0)
        self.speed_std = self._check("speed_std", speed_std, 0.0)
        self.stop_prob = self._check("stop_prob", stop_prob, 0.0, 1.0)
        self.stop_time = self._check("stop_time", stop_time, 0.0)
        self.dt = self._check("dt", dt, 0.0, strict=True)
        p = np.asarray(turn, dtype=float).ravel()
        if p.shape != (4,):
            raise ValueError(f"turn needs 4 probabilities {TURNS}, got {p.size}")
        if not np.all(np.isfinite(p)):
            raise ValueError(f"turn probabilities must be finite, got {p.tolist()}")
        if np.any(p < 0.0):
            k = int(np.argmax(p < 0.0))
            raise ValueError(f"turn probability {TURNS[k]!r} is negative: {p[k]}")
        if abs(p.sum() - 1.0) > 1e-9:
            raise ValueError(f"turn probabilities must sum to 1, got {p.sum()} "
                             f"({dict(zip(TURNS, p.tolist(), strict=True))})")
        self.turn = p
        self._stop_p = 1.0 / max(1.0, self.stop_time / self.dt)   # geometric parameter
        self._edge: int | None = None
        self._s = 0.0
        self._fwd = True
        self._stop_left = 0
        self._stopped = False
        self._xy = np.full(2, np.nan)

    @staticmethod
    def _check(name: str, value: float, low: float, high: float = math.inf,
               strict: bool = False) -> float:
        """``value`` as a float, ValueError naming ``name`` unless finite and in range."""
        v = float(value)
        if not math.isfinite(v) or v < low or v > high or (strict and v == low):
            rel = ">" if strict else ">="
            rng = f"{rel} {low:g}" + ("" if high == math.inf else f" and <= {high:g}")
            raise ValueError(f"{name} must be finite and {rng}, got {value}")
        return v

    # ---------------------------------------------------------------- state
    @property
    def position(self) -> NDArray[np.float64]:
        """(2,) current position [m] (a copy)."""
        self._require()
        return self._xy.copy()

    @property
    def heading(self) -> float:
        """Direction of travel along the current edge [rad], in (-pi, pi]."""
        self._require()
        v = self.network._vec[self._edge]
        h = math.atan2(v[1], v[0]) if self._fwd else math.atan2(-v[1], -v[0])
        return math.pi if h == -math.pi else h

    @property
    def stopped(self) -> bool:
        """Whether the last step (or reset) left the target standing in a stop."""
        return self._stopped

    @property
    def edge(self) -> int:
        """Index of the edge the target is on."""
        self._require()
        return self._edge

    @property
    def along(self) -> float:
        """Distance [m] along :attr:`edge` from its node ``edges[edge, 0]``."""
        self._require()
        return self._s

    @property
    def forward(self) -> bool:
        """Whether the target travels from ``edges[edge, 0]`` to ``edges[edge, 1]``."""
        self._require()
        return self._fwd

    def _require(self) -> None:
        if self._edge is None:
            raise RuntimeError("StreetTarget has no state yet: call reset() first")

    def _place(self) -> NDArray[np.float64]:
        self._xy = self.network.point(self._edge, self._s)
        return self._xy.copy()

    # ---------------------------------------------------------------- motion
    def reset(self, xy: ArrayLike, rng: np.random.Generator) -> NDArray[np.float64]:
        """Put the target on the network point nearest ``xy`` (2,) [m], heading along that
        edge in a random direction (one ``rng.random()`` draw), not stopped.

        Returns the position (2,) [m].
        """
        self._edge, self._s = self.network.nearest(xy)
        self._fwd = bool(rng.random() < 0.5)
        self._stop_left = 0
        self._stopped = False
        return self._place()

    def step(self, rng: np.random.Generator) -> NDArray[np.float64]:
        """Advance one step ``dt``; returns the new position (2,) [m]."""
        self._require()
        if self._stop_left > 0:
            self._stop_left -= 1
            self._stopped = True
            return self._xy.copy()
        if self.stop_prob > 0.0 and rng.random() < self.stop_prob:
            self._stop_left = int(rng.geometric(self._stop_p)) - 1
            self._stopped = True
            return self._xy.copy()
        self._stopped = False
        v = self.speed + self.speed_std * rng.standard_normal() if self.speed_std > 0.0 \
            else self.speed
        self._drive(max(0.0, v) * self.dt, rng)
        return self._place()

    def _drive(self, dist: float, rng: np.random.Generator) -> None:
        """Move ``dist`` [m] along the network, choosing the onward edge at each node."""
        lengths = self.network._len
        e, s, fwd = self._edge, self._s, self._fwd
        while True:
            L = float(lengths[e])
            to_go = L - s if fwd else s
            if dist <= to_go:
                s = min(max(s + dist if fwd else s - dist, 0.0), L)
                break
            dist -= to_go
            e, fwd = self._choose(e, fwd, rng)
            s = 0.0 if fwd else float(lengths[e])
        self._edge, self._s, self._fwd = e, s, fwd

    def _choose(self, edge: int, fwd: bool, rng: np.random.Generator) -> tuple[int, bool]:
        """The directed edge taken on at the end of ``(edge, fwd)``: a turn class by ``turn``
        renormalised over the classes present, then an edge uniformly within it; back when
        every present class has probability zero (back always exists, so a dead end turns
        back)."""
        opts = self.network.turn_options(edge, fwd)
        w = [self.turn[k] if opts[k] else 0.0 for k in range(4)]
        live = [k for k in range(4) if w[k] > 0.0]
        if not live:
            return opts[3][0]
        if len(live) == 1:
            k = live[0]
        else:
            x = rng.random() * sum(w)
            k = live[-1]
            acc = 0.0
            for c in live:
                acc += w[c]
                if x < acc:
                    k = c
                    break
        group = opts[k]
        return group[int(rng.integers(len(group)))] if len(group) > 1 else group[0]


# --- from a scenario ---------------------------------------------------------------------------

def street_network(scenario) -> StreetNetwork:
    """The street map of a scenario's ``[target]`` (:class:`world.scenario.TargetParams`):
    its ``[[target.streets]]`` centre lines, or without them the grid of streets
    ``target.street_spacing`` apart over the area; every street ``target.street_width``
    wide."""
    t, g = scenario.target, scenario.grid
    if t.streets:
        segments = np.array([[s.x0, s.y0, s.x1, s.y1] for s in t.streets], dtype=float)
        return StreetNetwork.from_segments(segments, t.street_width)
    return StreetNetwork.grid(np.array([g.x0, g.y0]), np.array([g.x0 + g.width, g.y0 + g.height]),
                              t.street_spacing, t.street_width)


def street_mask(scenario) -> NDArray[np.float64]:
    """The fraction of each grid cell that is street (ny, nx), in [0, 1]
    (:meth:`StreetNetwork.mask` on the scenario's grid): what the agents' filter confines the
    target to (:class:`agents.filter.RoadWalk`)."""
    g = scenario.grid
    xs = g.x0 + (np.arange(g.nx) + 0.5) * g.cell
    ys = g.y0 + (np.arange(g.ny) + 0.5) * g.cell
    return street_network(scenario).mask(xs, ys, cell=g.cell)


def street_target(scenario, network: StreetNetwork | None = None) -> StreetTarget:
    """The scenario's vehicle on its street map (``[target]``'s speed, turn and stop
    parameters; the world's time step); ``network``: the map if already built, so that a
    fleet of vehicles shares one map (and its cache of turn options)."""
    t = scenario.target
    network = street_network(scenario) if network is None else network
    return StreetTarget(network, t.speed, t.speed_std,
                        (t.turn_straight, t.turn_left, t.turn_right, t.turn_back), t.stop_prob,
                        t.stop_time, scenario.world.dt)
