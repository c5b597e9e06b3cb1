"""Who can interact: a step's interaction graph and the plan rounds it allows.

Two UAVs interact at step k when their footprints over the horizon could overlap: only then
does one's plan enter the other's coupling through a shared footprint (Eq. 9, 23; the bound
of two footprints that never overlap keeps only the normalisation term, of order the product
of their masses: 3.7e-5 nats for two footprints of the default scenario against 0.053 for two
that coincide, and it is left out). Every footprint UAV a can have at step k + t lies in the
square of half-side

    h_a(t) = V_a dt (k + t - s_a) + r_a                         [m]

around its position (x_a, y_a) last known at step s_a (V_a its airspeed, r_a the farthest
its footprint reaches from its ground position, :func:`world.footprint.max_reach`). Two
squares of the horizon's last step (the largest) that do not intersect make the pair
non-interacting for the whole horizon; :func:`interaction_graph` is that test.

A greedy colouring of the graph by agent index (:func:`colour_greedy`: each agent takes the
smallest colour no lower-index neighbour has) puts agents with no edge between them in one
round: greedy cooperation plans colour by colour, so a step needs as many rounds as colours,
not M. An agent whose position is not known counts as interacting with everyone (an infinite
square), so with nothing known the graph is complete and the colouring is the index order.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray

__all__ = ["colour_greedy", "half_sides", "interaction_graph", "known_positions"]


def known_positions(n_agents: int, seen: Mapping[int, tuple[int, float, float]]
                    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Positions (M, 2) [m] and the steps (M,) they are known from, from ``seen`` (agent ->
    (step, x, y)); an agent not in ``seen`` gets NaN position and step -inf."""
    xy = np.full((n_agents, 2), np.nan)
    since = np.full(n_agents, -np.inf)
    for a, (s, x, y) in seen.items():
        xy[a] = (x, y)
        since[a] = s
    return xy, since


def half_sides(since: NDArray, step: int, steps: int, dt: float, speeds: NDArray,
               reaches: NDArray) -> NDArray[np.float64]:
    """h_a (M,) [m] of the squares that hold every footprint each agent can have up to the
    horizon's last step ``step + steps - 1`` (module docstring), from the steps ``since``
    (M,) its position is known from; speeds (M,) [m/s], reaches (M,) [m], dt [s]. Unknown
    positions (step -inf) give an infinite square."""
    ahead = step + steps - 1 - np.asarray(since, dtype=float)
    return np.asarray(speeds, dtype=float) * dt * np.maximum(ahead, 0.0) + reaches


def interaction_graph(xy: NDArray, half: NDArray) -> NDArray[np.bool_]:
    """Adjacency (M, M) of the agents whose squares (centres ``xy`` (M, 2) [m], half-sides
    ``half`` (M,) [m]) intersect: ``|x_a - x_b| <= h_a + h_b`` and the same in y. Symmetric,
    no self edges; an agent of unknown position (NaN, or an infinite square) is adjacent to
    every other."""
    xy = np.asarray(xy, dtype=float)
    half = np.asarray(half, dtype=float)
    reach = half[:, None] + half[None, :]
    with np.errstate(invalid="ignore"):
        d = np.abs(xy[:, None, :] - xy[None, :, :]).max(axis=-1)
        adj = ~(d > reach)              # NaN and inf compare false: adjacent
    np.fill_diagonal(adj, False)
    return adj


def colour_greedy(adj: NDArray) -> NDArray[np.int64]:
    """Colours (M,) of a greedy colouring in index order: agent a takes the smallest colour
    none of its lower-index neighbours has. Agents of one colour are pairwise non-adjacent;
    a complete graph gives 0 .. M - 1 (the index order), an empty one all 0."""
    adj = np.asarray(adj, dtype=bool)
    n = adj.shape[0]
    colours = np.zeros(n, dtype=np.int64)
    for a in range(n):
        taken = set(colours[:a][adj[a, :a]].tolist())
        c = 0
        while c in taken:
            c += 1
        colours[a] = c
    return colours
