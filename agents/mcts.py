"""Monte-Carlo tree search over sequences of turn rates: an optimiser beside the coordinate
search (``planner.optimiser = "mcts"``), on the same objective.

The tree's actions are ``planner.mcts_levels`` turn rates evenly spaced in
``[-u_max, u_max]``; an action is held for ``planner.mcts_hold`` steps, so a plan of T = N + 1
turn rates is a path of ``D = ceil(T / hold)`` actions. A node at depth d stands for the
sequences that begin with its path. One iteration (UCT, Kocsis and Szepesvari 2006):

1. **select** from the root the child maximising
   ``Q~(c) + c_uct sqrt(ln n(p) / n(c))``, ``Q~ = (J_max - J(c)) / (J_max - J_min)`` the
   mean cost of the child's evaluated completions, normalised by the extremes of this
   search's costs (the costs are nats of expected entropy, minimised), until a node with an
   untried action;
2. **expand** it by one untried action (in an order drawn from the search's generator);
3. **roll out**: complete the path to D actions uniformly at random;
4. **evaluate** the complete sequence with the decision's objective (the same components as
   the coordinate search: individual, bound or joint coupling, the reach beyond the horizon);
5. **back up** the cost along the path.

Iterations are evaluated ``planner.mcts_batch`` at a time (one call of the vectorised
estimator), the selections within a batch kept apart by a virtual loss (the worst cost so
far, counted while the batch is out). A complete sequence is evaluated once per search (its
cost is a function of the common random numbers), and a subtree whose every sequence has
been evaluated is closed, so a budget of at least ``levels ** D`` evaluations finds the
exhaustive optimum. The decision is the best sequence evaluated.

Between searches (a later plan round of the step, and the next step) the tree is kept and
its statistics discounted by ``planner.mcts_discount`` (discounted UCT: the objective moves
as teammates' plans and the belief change). At the next step the child of the executed action
becomes the root when that is valid (``hold = 1`` and the executed turn rate is one of the
levels); the previous search's best sequences, shifted by a step, are evaluated first. The
search is deterministic: its generator is seeded from the decision's draw from the agent's
generator and the number of searches the tree has held.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from agents.optimiser import Candidates, SearchStep, Value, first_best, tie

__all__ = ["MCTS", "Node", "Tree"]


class Node:
    """A tree node: the sequences beginning with its path of actions."""

    __slots__ = ("children", "closed", "n", "untried", "virtual", "w")

    def __init__(self) -> None:
        self.children: dict[int, Node] = {}
        self.untried: list[int] | None = None   # actions not expanded yet (None: not drawn)
        self.n = 0.0          # (discounted) visits
        self.w = 0.0          # (discounted) sum of the costs backed up through it [nats]
        self.virtual = 0      # selections of the batch being evaluated
        self.closed = False   # every sequence below has been evaluated in this search


class Tree:
    """One agent's search tree, kept between searches (module docstring).

    levels : (A,) the action set [rad/s]. hold : steps an action is held. steps : T.
    """

    def __init__(self, levels: NDArray, hold: int, steps: int) -> None:
        self.levels = np.asarray(levels, dtype=float)
        self.hold = hold
        self.steps = steps
        self.depth = -(-steps // hold)
        self.root = Node()
        self.searches = 0         # searches held (seeds each one's generator)
        self.carry: list[NDArray] = []   # sequences (T,) evaluated first in the next search
        self.values: dict[bytes, tuple[float, NDArray]] = {}   # this search's costs
        self.reuses = 0           # steps whose executed action kept its subtree
        self.advances = 0         # steps the tree was carried to

    def controls(self, actions: list[int]) -> NDArray:
        """The turn rates (T,) of a complete path of D actions, each held ``hold`` steps."""
        return np.repeat(self.levels[actions], self.hold)[:self.steps]

    def top(self, k: int) -> list[tuple[NDArray, float]]:
        """The k best sequences (T,) of the last search with finite costs [nats], best first
        (ties: the first evaluated)."""
        ranked = sorted((vc for vc in self.values.values() if math.isfinite(vc[0])),
                        key=lambda vc: vc[0])
        return [(c, v) for v, c in ranked[:k]]

    def discount(self, gamma: float) -> None:
        """Scale every node's statistics by ``gamma`` and reopen them (a new search)."""
        stack = [self.root]
        while stack:
            node = stack.pop()
            node.n *= gamma
            node.w *= gamma
            node.closed = False
            stack.extend(node.children.values())

    def advance(self, executed: float) -> None:
        """The next step's tree: the executed turn rate's subtree as the root where valid,
        a fresh root otherwise; the best sequences shifted by a step, to evaluate first."""
        self.advances += 1
        hit = None
        if self.hold == 1:
            match = np.flatnonzero(self.levels == executed)
            if len(match):
                hit = self.root.children.get(int(match[0]))
        if hit is not None:
            self.reuses += 1
            self.root = hit
        else:
            self.root = Node()
        self.carry = [np.r_[c[1:], c[-1:]] for c, _ in self.top(4)]
        self.values = {}


@dataclass(frozen=True)
class MCTS:
    """The tree-search optimiser (module docstring).

    budget : evaluations per search. umax : the turn-rate bound [rad/s]. levels : A, the
    actions. hold : steps per action. exploration : c_uct. discount : gamma, the statistics'
    scale between searches. batch : evaluations per estimator call. wall : a wall-clock
    bound per search [s] (0: none; with one, runs depend on the machine's speed).
    """

    budget: int
    umax: float
    levels: int = 5
    hold: int = 1
    exploration: float = 0.5
    discount: float = 0.5
    batch: int = 8
    wall: float = 0.0

    seeded = True            # the decision draws its search seed from the agent's generator
    ahead = False            # no search ahead of the round (the tree depends on the coupling)

    def tree(self, steps: int) -> Tree:
        """A new tree for plans of ``steps`` turn rates."""
        return Tree(np.linspace(-self.umax, self.umax, self.levels), self.hold, steps)

    def search(self, ctx: Candidates, value: Value, refine: bool) -> Iterator[SearchStep]:
        if not refine:       # the candidates as they are (flying back into the area)
            cands = ctx.cands
            values = value(cands)
            i = first_best(values)
            yield SearchStep(cands[i].copy(), float(values[i]), i, cands, len(cands))
            return
        tree: Tree | None = getattr(ctx, "tree", None)
        steps = ctx.cands.shape[1]
        if tree is None or tree.steps != steps:
            tree = self.tree(steps)
            ctx.tree = tree
        tree.searches += 1
        if tree.searches > 1:
            tree.discount(self.discount)
        carry, tree.carry, tree.values = tree.carry, [], {}
        rng = np.random.default_rng([int(getattr(ctx, "search_seed", 0)), tree.searches])
        t0 = time.perf_counter()
        best, best_v, used = None, math.inf, 0
        lo, hi = math.inf, -math.inf
        stalls = 0
        while used < self.budget and not tree.root.closed:
            if self.wall > 0 and used > 0 and time.perf_counter() - t0 > self.wall:
                break
            room = min(self.batch, self.budget - used)
            paths, seqs, keys = [], [], []
            if carry:                 # the last search's best, shifted: evaluated first
                for c in carry[:room]:
                    c = np.clip(c, -self.umax, self.umax)
                    key = c.tobytes()
                    if key not in tree.values and key not in keys:
                        paths.append(None)
                        seqs.append(c)
                        keys.append(key)
                carry = []
            for _ in range(4 * room):
                if len(seqs) >= room or tree.root.closed:
                    break
                path, seq = self._select(tree, rng, lo, hi)
                key = seq.tobytes()
                if key in tree.values:            # evaluated already: back up its cost
                    self._release(path)
                    v = tree.values[key][0]
                    self._backup(path, v if math.isfinite(v) else hi, tree)
                    continue
                if key in keys:                   # in this batch already
                    self._release(path)
                    continue
                paths.append(path)
                seqs.append(seq)
                keys.append(key)
            if not seqs:
                stalls += 1
                if stalls > 8 * self.budget:      # only known sequences left to select
                    break
                continue
            batch = np.array(seqs)
            vals = value(batch)
            used += len(batch)
            for path, key, seq, v in zip(paths, keys, seqs, vals, strict=True):
                v = float(v)
                tree.values[key] = (v, seq)
                if math.isfinite(v):
                    lo, hi = min(lo, v), max(hi, v)
                if path is not None:
                    self._release(path)
                    # a cost that is not finite counts as the worst seen so far in the tree
                    self._backup(path, v if math.isfinite(v) else (hi if math.isfinite(hi)
                                                                   else 0.0), tree)
            j = first_best(vals)
            improved = float(vals[j]) < best_v - tie(best_v) if best is not None else True
            if improved:
                best, best_v = batch[j].copy(), float(vals[j])
            yield SearchStep(best, best_v, j if improved else None, batch, used)
        if best is None:      # nothing left to evaluate: the best of this search's tree
            c, v = tree.top(1)[0] if tree.values else (ctx.cands[0], float(value(
                ctx.cands[:1])[0]))
            yield SearchStep(np.asarray(c).copy(), float(v), None, np.atleast_2d(c), used)

    # --- one iteration ---------------------------------------------------------------------
    def _select(self, tree: Tree, rng: np.random.Generator, lo: float,
                hi: float) -> tuple[list[Node], NDArray]:
        """Select, expand, roll out: the path of nodes (virtual loss added) and the complete
        sequence (T,) to evaluate; ``lo``, ``hi`` the extreme costs of this search so far
        (the normalisation of Q and the virtual loss) [nats]."""
        node, path, actions = tree.root, [tree.root], []
        n_levels = len(tree.levels)
        while len(actions) < tree.depth:
            if node.untried is None:
                node.untried = [int(a) for a in rng.permutation(n_levels)
                                if int(a) not in node.children]
            if node.untried:
                a = node.untried.pop()
                child = node.children[a] = Node()
                node, actions = child, [*actions, a]
                path.append(node)
                break
            node, a = self._best_child(node, lo, hi)
            if node is None:        # every child closed (the caller sees root.closed next)
                break
            actions.append(a)
            path.append(node)
        for nd in path:
            nd.virtual += 1
        rest = rng.integers(0, n_levels, size=tree.depth - len(actions))
        return path, tree.controls(actions + [int(a) for a in rest])

    def _best_child(self, node: Node, lo: float, hi: float) -> tuple[Node | None, int]:
        """The open child maximising the UCT score (module docstring), the batch's virtual
        losses counted at the worst cost ``hi``; ties: the lowest action."""
        span = hi - lo if hi > lo else 0.0
        parent = sum(c.n + c.virtual for c in node.children.values())
        log_n = math.log(max(parent, 1.0))
        best, best_a, best_s = None, -1, -math.inf
        for a in sorted(node.children):
            c = node.children[a]
            if c.closed:
                continue
            n = c.n + c.virtual
            if n <= 0:
                return c, a
            mean = (c.w + c.virtual * (hi if math.isfinite(hi) else 0.0)) / n
            q = (hi - mean) / span if span > 0 else 0.5
            s = q + self.exploration * math.sqrt(log_n / n)
            if s > best_s:
                best, best_a, best_s = c, a, s
        if best is None:
            node.closed = True
        return best, best_a

    @staticmethod
    def _release(path: list[Node]) -> None:
        for nd in path:
            nd.virtual -= 1

    @staticmethod
    def _backup(path: list[Node], cost: float, tree: Tree) -> None:
        """Add ``cost`` [nats] to every node of ``path``; close the nodes whose every
        sequence is evaluated (a complete path's leaf first)."""
        for nd in path:
            nd.n += 1.0
            nd.w += cost
        if len(path) - 1 == tree.depth:
            path[-1].closed = True
        for nd in reversed(path[:-1]):
            if (nd.untried is not None and not nd.untried
                    and all(c.closed for c in nd.children.values())):
                nd.closed = True
            else:
                break
