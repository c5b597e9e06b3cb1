"""The street-network truth model of a ground target.

A :class:`StreetNetwork` is an undirected graph of straight street centre lines (nodes at
intersections and street ends, one edge per street piece between two nodes) with a common
street width. A :class:`StreetFleet` is N vehicles driving along those centre lines, vectorised
over the vehicles: a noisy speed, random stops, and a turn choice at every node (straight /
left / right / back, :class:`TurnTable`). The world's truth, :class:`StreetTarget`, is a fleet
of one; a particle filter of the true model (:class:`agents.particles.StreetParticles`) is a
fleet of N.

Everything random draws from the ``numpy.random.Generator`` passed in, so a seed fixes the
trajectory exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["TURNS", "StreetFleet", "StreetNetwork", "StreetTarget", "TurnTable", "street_mask",
           "street_network", "street_target"]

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
        starts = nodes[edges[:, 0]]
        starts.setflags(write=False)
        object.__setattr__(self, "_a", starts)
        object.__setattr__(self, "_vec", vec)
        object.__setattr__(self, "_len", lengths)
        object.__setattr__(self, "_cum", np.cumsum(lengths))
        object.__setattr__(self, "_inc", inc)
        object.__setattr__(self, "_ptr", ptr)
        object.__setattr__(self, "_turn_cache", {})
        object.__setattr__(self, "_tables", {})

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
        edge, along = self.nearest_points(xy[None])
        return int(edge[0]), float(along[0])

    def nearest_points(self, xy: ArrayLike) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """:meth:`nearest` of each of the points (P, 2) [m], the same numbers: edge (P,),
        along (P,) [m] (in chunks of about 2^18 point-edge pairs)."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        edge = np.empty(len(xy), dtype=np.int64)
        along = np.empty(len(xy))
        a, vec, length = self._a, self._vec, self._len
        chunk = max(1, 2**18 // len(length))
        for i in range(0, len(xy), chunk):
            p = xy[i:i + chunk, None, :]                               # (P, 1, 2)
            t = np.clip(((p - a) * vec).sum(axis=-1) / length**2, 0.0, 1.0)   # (P, e)
            d2 = ((a + t[..., None] * vec - p) ** 2).sum(axis=-1)
            e = np.argmin(d2, axis=1)
            edge[i:i + chunk] = e
            along[i:i + chunk] = t[np.arange(len(e)), e] * length[e]
        return edge, along

    def point(self, edge: int, s: float) -> NDArray[np.float64]:
        """(2,) position [m] at distance ``s`` [m] (in ``[0, edge length]``) along ``edge``
        from its node ``edges[edge, 0]``."""
        a = self.nodes[self.edges[edge, 0]]
        return a + (s / self._len[edge]) * self._vec[edge]

    def points(self, edge: ArrayLike, along: ArrayLike) -> NDArray[np.float64]:
        """:meth:`point` of many: edges (N,) and distances along them (N,) [m] -> (N, 2) [m],
        the same numbers."""
        e = np.asarray(edge, dtype=np.int64)
        return self._a[e] + (np.asarray(along, dtype=float) / self._len[e])[:, None] \
            * self._vec[e]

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

    def turn_table(self, turn: ArrayLike) -> TurnTable:
        """The onward choices of every directed edge under the turn probabilities ``turn``
        (4,) (:data:`TURNS` order), as arrays for a fleet (:class:`TurnTable`); built once per
        ``turn`` and kept, so that vehicles of one model share it."""
        p = tuple(float(x) for x in np.asarray(turn, dtype=float).ravel())
        hit = self._tables.get(p)
        if hit is None:
            hit = self._tables[p] = TurnTable.build(self, p)
        return hit


@dataclass(frozen=True, eq=False)
class TurnTable:
    """The turn rule of :class:`StreetFleet` for every directed edge, as arrays.

    A directed edge is ``d = 2 edge + (0 travelling from node 0 to node 1, 1 back)``; D = 2e.
    At its end a vehicle takes a turn class by the turn probabilities renormalised over the
    classes present (one uniform, only when more than one class has a positive probability),
    then an edge uniformly within the class (one integer, only when it holds more than one);
    back when no present class has a positive probability (so a dead end turns back).

    Attributes (D rows): ``live`` (D,) the number of present classes with a positive
    probability; ``classes`` (D, 5) those classes in :data:`TURNS` order, padded with the last
    (3, back, when none); ``bounds`` (D, 5) their running sums of probability, which the
    scaled uniform is compared with, padded with +inf; ``total`` (D,) the sum over the present
    classes (the uniform's scale); ``sizes`` (D, 4) the number of onward edges per class;
    ``onward`` (D, 4, G) those directed edges, ascending edge index, padded.
    """

    live: NDArray[np.int64]
    classes: NDArray[np.int64]
    bounds: NDArray[np.float64]
    total: NDArray[np.float64]
    sizes: NDArray[np.int64]
    onward: NDArray[np.int64]

    @classmethod
    def build(cls, network: StreetNetwork, turn: tuple[float, ...]) -> TurnTable:
        """The table of ``network`` under ``turn`` (4 probabilities); the sums are taken in
        the order a single vehicle takes them, so a fleet of one draws the same turns."""
        D = 2 * len(network.edges)
        opts = [network.turn_options(d // 2, d % 2 == 0) for d in range(D)]
        width = max(len(group) for o in opts for group in o)
        live = np.zeros(D, dtype=np.int64)
        classes = np.full((D, 5), 3, dtype=np.int64)
        bounds = np.full((D, 5), np.inf)
        total = np.zeros(D)
        sizes = np.zeros((D, 4), dtype=np.int64)
        onward = np.zeros((D, 4, width), dtype=np.int64)
        for d, o in enumerate(opts):
            w = [turn[k] if o[k] else 0.0 for k in range(4)]
            ks = [k for k in range(4) if w[k] > 0.0]
            acc = 0.0
            for i, k in enumerate(ks):
                acc += w[k]
                classes[d, i], bounds[d, i] = k, acc
            if ks:
                classes[d, len(ks):] = ks[-1]
            live[d], total[d] = len(ks), sum(w)
            for k, group in enumerate(o):
                ids = [2 * e + (0 if f else 1) for e, f in group]
                sizes[d, k] = len(ids)
                if ids:
                    onward[d, k, :len(ids)] = ids
                    onward[d, k, len(ids):] = ids[-1]
        for arr in (live, classes, bounds, total, sizes, onward):
            arr.setflags(write=False)
        return cls(live, classes, bounds, total, sizes, onward)

    def choose(self, d: NDArray[np.int64], rng: np.random.Generator) -> NDArray[np.int64]:
        """The onward directed edge at the end of each directed edge ``d`` (n,): first the
        uniforms of the vehicles with more than one live class (in order), then the integers
        of those whose class holds more than one edge."""
        k = self.classes[d, 0]
        pick = np.flatnonzero(self.live[d] > 1)
        if pick.size:
            dp = d[pick]
            x = rng.random(pick.size) * self.total[dp]
            k[pick] = self.classes[dp, np.argmax(x[:, None] < self.bounds[dp], axis=1)]
        out = self.onward[d, k, 0]
        size = self.sizes[d, k]
        many = np.flatnonzero(size > 1)
        if many.size:
            out[many] = self.onward[d[many], k[many], rng.integers(0, size[many])]
        return out


def _check(name: str, value: float, low: float, high: float = math.inf,
           strict: bool = False) -> float:
    """``value`` as a float, ValueError naming ``name`` unless finite and in range."""
    v = float(value)
    if not math.isfinite(v) or v < low or v > high or (strict and v == low):
        rel = ">" if strict else ">="
        rng = f"{rel} {low:g}" + ("" if high == math.inf else f" and <= {high:g}")
        raise ValueError(f"{name} must be finite and {rng}, got {value}")
    return v


class StreetFleet:
    """N vehicles that drive along the street centre lines, vectorised over the vehicles.

    Parameters: ``network`` (:class:`StreetNetwork`); ``speed``, the mean speed while moving
    [m/s], >= 0; ``speed_std``, its standard deviation, drawn afresh each step [m/s], >= 0;
    ``turn`` (4,), the probabilities of the turn classes :data:`TURNS` at a node, >= 0,
    summing to 1; ``stop_prob``, the probability per moving step of starting a stop instead
    of moving, in [0, 1]; ``stop_time``, the mean stop duration [s], >= 0 (a stop lasts a
    geometric number of steps with mean ``max(1, stop_time / dt)``); ``dt``, the time step
    [s], > 0; ``n``, the number of vehicles, >= 1.

    State (after :meth:`place`), all (N,): ``edge`` int64, ``along`` [m] from the edge's node
    ``edges[edge, 0]``, ``forward`` bool (travelling from node 0 to node 1), ``stop_left``
    int64 (steps of a stop still to stand), ``stopped`` bool (the last step left it standing);
    ``xy`` (N, 2) positions [m]; :meth:`place` and :meth:`select` keep them consistent.

    One :meth:`step` draws, in order: a uniform per moving vehicle for the stop decision
    (only when ``stop_prob > 0``); the geometric stop lengths of those that stop; a normal
    per vehicle that drives (only when ``speed_std > 0``); then, node by node, the turn draws
    of the vehicles that pass a node (:meth:`TurnTable.choose`). Vehicles inside a stop draw
    nothing. For one vehicle this is the order of a single vehicle stepping alone; for N it
    is another order, so vehicle i of a fleet is not the lone vehicle of the same seed.
    """

    def __init__(self, network: StreetNetwork, speed: float, speed_std: float,
                 turn: ArrayLike, stop_prob: float, stop_time: float, dt: float,
                 n: int = 1) -> None:
        self.network = network
        self.speed = _check("speed", speed, 0.0)
        self.speed_std = _check("speed_std", speed_std, 0.0)
        self.stop_prob = _check("stop_prob", stop_prob, 0.0, 1.0)
        self.stop_time = _check("stop_time", stop_time, 0.0)
        self.dt = _check("dt", dt, 0.0, strict=True)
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
        if int(n) < 1:
            raise ValueError(f"a fleet needs at least one vehicle, got {n}")
        self.turn = p
        self.n = int(n)
        self.stop_p = 1.0 / max(1.0, self.stop_time / self.dt)    # geometric parameter
        self.table = network.turn_table(p)
        self._all = np.arange(self.n)
        self._lengths = network.edge_lengths
        self.placed = False
        self.edge = np.zeros(self.n, dtype=np.int64)
        self.along = np.zeros(self.n)
        self.forward = np.ones(self.n, dtype=bool)
        self.stop_left = np.zeros(self.n, dtype=np.int64)
        self.stopped = np.zeros(self.n, dtype=bool)
        self.xy = np.full((self.n, 2), np.nan)

    def spawn(self, n: int) -> StreetFleet:
        """A fleet of ``n`` vehicles of this model on the same map (sharing its turn table),
        not yet placed."""
        return StreetFleet(self.network, self.speed, self.speed_std, self.turn,
                           self.stop_prob, self.stop_time, self.dt, n)

    # ---------------------------------------------------------------- state
    def place(self, edge: ArrayLike, along: ArrayLike, forward: ArrayLike) -> NDArray:
        """Put the vehicles at ``edge`` (N,), ``along`` (N,) [m], heading ``forward`` (N,),
        none in a stop; returns the positions :attr:`xy` (N, 2) [m]."""
        self.edge = np.array(edge, dtype=np.int64).reshape(self.n)
        self.along = np.array(along, dtype=float).reshape(self.n)
        self.forward = np.array(forward, dtype=bool).reshape(self.n)
        self.stop_left = np.zeros(self.n, dtype=np.int64)
        self.stopped = np.zeros(self.n, dtype=bool)
        self.xy = self.network.points(self.edge, self.along)
        self.placed = True
        return self.xy

    def select(self, keep: ArrayLike) -> None:
        """Replace the vehicles by the vehicles ``keep`` (N,) indices (resampling)."""
        keep = np.asarray(keep, dtype=np.intp).reshape(self.n)
        for name in ("edge", "along", "forward", "stop_left", "stopped", "xy"):
            setattr(self, name, getattr(self, name)[keep])

    def _require(self) -> None:
        if not self.placed:
            raise RuntimeError(f"{type(self).__name__} has no state yet: place or reset it "
                               "first")

    # ---------------------------------------------------------------- motion
    def step(self, rng: np.random.Generator) -> NDArray[np.float64]:
        """Advance every vehicle one step ``dt`` (draws: class Notes); returns :attr:`xy`
        (N, 2) [m] (the fleet's array)."""
        self._require()
        standing = self.stop_left > 0
        self.stopped = standing
        if standing.any():
            self.stop_left[standing] -= 1
            idx = np.flatnonzero(~standing)
        else:
            idx = self._all
        if self.stop_prob > 0.0 and idx.size:
            stop = rng.random(idx.size) < self.stop_prob
            if stop.any():
                start = idx[stop]
                self.stop_left[start] = rng.geometric(self.stop_p, start.size) - 1
                standing[start] = True
                idx = idx[~stop]
        if idx.size:
            if self.speed_std > 0.0:
                v = np.maximum(self.speed + self.speed_std * rng.standard_normal(idx.size),
                               0.0)
            else:
                v = np.full(idx.size, max(0.0, self.speed))
            self._drive(idx, v * self.dt, rng)
        return self.xy

    def _drive(self, idx: NDArray[np.intp], dist: NDArray[np.float64],
               rng: np.random.Generator) -> None:
        """Move vehicles ``idx`` by ``dist`` (len(idx),) [m] along the network, choosing the
        onward edge at each node passed (:meth:`TurnTable.choose`), the leftover distance
        carried onto it."""
        lengths = self._lengths
        e, s, f = self.edge[idx], self.along[idx], self.forward[idx]
        L = lengths[e]
        to_go = np.where(f, L - s, s)
        over = np.flatnonzero(dist > to_go)
        if over.size:                          # some pass a node: follow them node by node
            todo = over
            while todo.size:
                dist[todo] -= to_go[todo]
                nxt = self.table.choose(2 * e[todo] + (~f[todo]).astype(np.int64), rng)
                e[todo] = nxt // 2
                f[todo] = ff = nxt % 2 == 0
                L[todo] = lt = lengths[e[todo]]
                s[todo] = np.where(ff, 0.0, lt)
                to_go[todo] = lt                # a whole edge ahead
                todo = todo[dist[todo] > lt]
            self.edge[idx], self.forward[idx] = e, f
        self.along[idx] = s = np.minimum(np.maximum(np.where(f, s + dist, s - dist), 0.0), L)
        self.xy[idx] = self.network.points(e, s)


class StreetTarget:
    """A vehicle that drives along the street centre lines: a :class:`StreetFleet` of one
    (:attr:`fleet`), its state as scalars. Parameters: the fleet's but ``n`` (kept as
    attributes ``network``, ``speed``, ``speed_std``, ``turn`` (4,), ``stop_prob``,
    ``stop_time``, ``dt``).

    Per moving step the random draws are, in order: one uniform for the stop decision (only
    when ``stop_prob > 0``), then either the geometric stop length or one normal for the
    speed, then at each node passed a uniform for the turn class (only when more than one
    class has positive probability) and an integer for the edge within the class (only when
    the class holds more than one edge). Steps inside a stop draw nothing.
    """

    def __init__(self, network: StreetNetwork, speed: float, speed_std: float,
                 turn: ArrayLike, stop_prob: float, stop_time: float, dt: float) -> None:
        self.fleet = f = StreetFleet(network, speed, speed_std, turn, stop_prob, stop_time,
                                     dt, 1)
        self.network, self.speed, self.speed_std, self.turn = (f.network, f.speed,
                                                               f.speed_std, f.turn)
        self.stop_prob, self.stop_time, self.dt = f.stop_prob, f.stop_time, f.dt

    @property
    def position(self) -> NDArray[np.float64]:
        """(2,) current position [m] (a copy)."""
        self.fleet._require()
        return self.fleet.xy[0].copy()

    @property
    def heading(self) -> float:
        """Direction of travel along the current edge [rad], in (-pi, pi]."""
        v = self.network._vec[self.edge]
        h = math.atan2(v[1], v[0]) if self.forward else math.atan2(-v[1], -v[0])
        return math.pi if h == -math.pi else h

    @property
    def stopped(self) -> bool:
        """Whether the last step (or reset) left the target standing in a stop."""
        return bool(self.fleet.stopped[0])

    @property
    def edge(self) -> int:
        """Index of the edge the target is on."""
        self.fleet._require()
        return int(self.fleet.edge[0])

    @property
    def along(self) -> float:
        """Distance [m] along :attr:`edge` from its node ``edges[edge, 0]``."""
        self.fleet._require()
        return float(self.fleet.along[0])

    @property
    def forward(self) -> bool:
        """Whether the target travels from ``edges[edge, 0]`` to ``edges[edge, 1]``."""
        self.fleet._require()
        return bool(self.fleet.forward[0])

    def reset(self, xy: ArrayLike, rng: np.random.Generator) -> NDArray[np.float64]:
        """Put the target on the network point nearest ``xy`` (2,) [m], heading along that
        edge in a random direction (one ``rng.random()`` draw), not stopped. Returns the
        position (2,) [m]."""
        edge, along = self.network.nearest(xy)
        return self.fleet.place([edge], [along], [rng.random() < 0.5])[0].copy()

    def step(self, rng: np.random.Generator) -> NDArray[np.float64]:
        """Advance one step ``dt``; returns the new position (2,) [m]."""
        return self.fleet.step(rng)[0].copy()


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
