"""One plan decision: its shared work (:class:`DecisionContext`) and the agent's decision
component (:class:`Decider`), which sees a frozen :class:`agents.view.AgentView`.

One decision's shared work lives in a :class:`DecisionContext`: the predicted prior (built
once per belief), the common random numbers, the candidate set and every individual cost
``J_q`` evaluated so far. ``J_q`` of a candidate does not depend on the teammates' plans, nor
(the estimator computes each candidate on its own) on which candidates share its batch, so a
context can evaluate ahead of time: an agent that waits for the plans of the agents before it
(greedy) runs the search of its objective with nobody's plan known meanwhile
(:meth:`DecisionContext.speculate`), and when the plans arrive only adds their coupling and
evaluates the moves that path did not reach. The decision is the same, whatever was
evaluated ahead of time.

The :class:`Decider` keeps an agent's decisions between plan rounds: the context opened ahead
of its round (:meth:`Decider.prepare`), and this step's context, whose common random numbers
and individual costs a later round of the same step reuses.
"""

from __future__ import annotations

import dataclasses
import hashlib
import time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from agents.costs import compose
from agents.horizon import Draws
from agents.view import AgentView, Planner
from comms.messages import Plan

__all__ = ["Decider", "Decision", "DecisionContext"]


@dataclass(frozen=True, eq=False)
class Decision:
    """The outcome of one plan decision."""

    controls: NDArray            # (T,) chosen turn rates [rad/s]
    poses: NDArray               # (T, 3) poses of the T observations
    corners: NDArray             # (T, 4, 2) footprints
    objective: float             # value of the minimised objective [nats]
    individual_cost: float       # J_q of the chosen plan [nats]
    evaluations: int             # cost evaluations spent
    seconds: float               # wall time of the decision
    cpu_seconds: float = 0.0     # CPU time of the deciding thread (its own work, not its
                                 # wait for the cores while teammates' threads run)
    returning: bool = False      # flown back into the area (no optimisation of the costs)
    ahead: int | None = None     # evaluations made ahead of the decision's round, if opened


class DecisionContext:
    """The shared work of one plan decision (module docstring).

    Holds the predicted prior, the own sensor's common random numbers (drawn from the agent's
    generator when the context is made), the candidate set (C, T), and a memo of the
    individual costs ``J_q`` per step (T,) of every control sequence evaluated, keyed by its
    bytes.
    """

    def __init__(self, planner: Planner, belief: NDArray, pose: NDArray,
                 rng: np.random.Generator, previous: NDArray | None = None,
                 start: NDArray | None = None, keep: NDArray | None = None,
                 reuse: DecisionContext | None = None) -> None:
        self.planner = planner
        self.belief = belief
        self.pose = np.asarray(pose, dtype=float)
        self.rng = rng
        self.prior = planner.prior(belief)
        t = planner.steps
        if reuse is not None and (reuse.planner is not planner or reuse.belief is not belief
                                  or not np.array_equal(reuse.pose, self.pose)):
            raise ValueError("a decision context is reused only for the same planner, belief "
                             "and pose (a later plan round of the same step)")
        umax = planner.uav.max_turn_rate
        if reuse is not None:
            # a later plan round of the same step: the same common random numbers, so the
            # individual costs evaluated in the earlier round are the same numbers, shared
            self.k, self.own_draws = reuse.k, reuse.own_draws
            self._memo: dict[bytes, NDArray] = reuse._memo
            self._reach: dict[bytes, float] = reuse._reach
            self.search_seed, self.tree = reuse.search_seed, reuse.tree
            cands = reuse.base_cands
        else:
            self.k = max(1, round(planner.params.samples / t))
            self.own_draws = Draws.draw(rng, t, self.k, 1)
            # a tree search's seed (agents.mcts), drawn only by optimisers that use one
            self.search_seed = (int(rng.integers(2**63))
                                if getattr(planner.optimiser, "seeded", False) else 0)
            self.tree = None          # the tree search's tree (agents.mcts.Tree), if any
            self._memo = {}
            self._reach = {}
            cands = (planner.candidates(self.pose, belief, previous) if start is None
                     else np.atleast_2d(np.asarray(start, dtype=float)))
        self.base_cands = cands        # (C, T) before ``keep``
        if keep is not None:
            keep = np.clip(np.asarray(keep, float)[None], -umax, umax)
            cands = np.concatenate([keep, cands[~np.all(cands == keep, axis=1)]])
        self.cands = np.ascontiguousarray(cands[:planner.params.budget])
        self._spec: Iterator | None = None
        self.speculated = 0          # evaluations made ahead of time

    def individual(self, controls: NDArray) -> NDArray[np.float64]:
        """``J_q`` per step (C, T) [nats] of candidate controls (C, T) (Eq. 11), from the memo
        where they were evaluated before (the same numbers: a candidate's cost does not
        depend on its batch)."""
        controls = np.ascontiguousarray(controls, dtype=float)
        keys = [row.tobytes() for row in controls]
        todo = [i for i, key in enumerate(keys) if key not in self._memo]
        if todo:
            p = self.planner
            track = p.track(self.pose, controls[todo])
            values = p.estimator(self.prior, [track], self.own_draws)
            for i, v in zip(todo, values, strict=True):
                self._memo[keys[i]] = v
        return np.array([self._memo[key] for key in keys])

    def reach(self, controls: NDArray, claim: NDArray) -> NDArray[np.float64]:
        """The probability each candidate (C,) can sweep after the horizon, less what
        teammates claim (:meth:`RecedingHorizonPlanner.horizon_reach`), memoised per
        candidate and claim field (ny, nx)."""
        controls = np.ascontiguousarray(controls, dtype=float)
        tag = hashlib.sha1(np.ascontiguousarray(claim).tobytes()).digest()
        keys = [tag + row.tobytes() for row in controls]
        todo = [i for i, key in enumerate(keys) if key not in self._reach]
        if todo:
            values = self.planner.horizon_reach(
                self.prior, self.planner.track(self.pose, controls[todo]), claim)
            for i, v in zip(todo, values, strict=True):
                self._reach[keys[i]] = float(v)
        return np.array([self._reach[key] for key in keys])

    def speculate(self) -> bool:
        """Evaluate one more batch of the search of this decision's objective with nobody's
        plan known (:func:`agents.costs.compose` with no teammates), for later lookups;
        False when that search is over."""
        if not getattr(self.planner.optimiser, "ahead", True):
            return False              # a search whose path depends on the coupling
        if self._spec is None:
            objective = compose(self, "individual", [])
            self._spec = self.planner.optimiser.search(
                self, lambda c: objective(self, c), True)
        before = len(self._memo)
        try:
            next(self._spec)
        except StopIteration:
            return False
        self.speculated += len(self._memo) - before
        return True


class Decider:
    """An agent's receding-horizon decisions (Eq. 5-9), round after round, from views.

    planner : the agent's planner. rng : the agent's generator (each decision draws its
    common random numbers from it).
    """

    def __init__(self, planner: Planner, rng: np.random.Generator) -> None:
        self.planner = planner
        self.rng = rng
        self._ahead: DecisionContext | None = None   # opened ahead of its round (prepare)
        self._ahead_step = -1
        self._round: DecisionContext | None = None   # this step's, for a later round

    @staticmethod
    def _carry(context: DecisionContext, last: DecisionContext | None,
               view: AgentView) -> None:
        """Give a step's first decision the tree of the step before (``last``'s), moved on by
        the turn rate flown (:meth:`agents.mcts.Tree.advance`), when the optimiser keeps
        one."""
        tree = None if last is None else last.tree
        if tree is not None and view.previous is not None and context.tree is None:
            tree.advance(float(view.previous[0]))
            context.tree = tree

    @property
    def context(self) -> DecisionContext | None:
        """This step's decision context (None: the UAV is flying back into the area)."""
        return self._round

    def prepare(self, view: AgentView, ahead: bool) -> bool:
        """Open the decision of step ``view.step`` before its round if ``ahead`` (the
        strategy says the agent plans in a later round only, against plans it waits for):
        :meth:`idle` then evaluates its individual costs meanwhile. The decision, and
        everything drawn from the generator, is the same as without it. Returns whether there
        is such work."""
        self._ahead = None
        if not ahead or not self.planner.inside_area(view.pose):
            return False
        self._ahead = self.planner.begin(view.belief, view.pose, self.rng, view.previous)
        self._ahead_step = view.step
        return True

    def idle(self) -> bool:
        """One batch of the decision opened by :meth:`prepare`; False when there is nothing
        more to do."""
        return self._ahead is not None and self._ahead.speculate()

    def decide(self, view: AgentView, coupling: str, visible: list[Plan]) -> Decision:
        """The decision of this round against the teammates' plans ``visible``: from the
        context opened ahead if there is one; back into the area if the UAV is outside it
        (``returning``); otherwise a fresh or, in a later round of the step, a continued
        decision (its ``ahead`` counts the evaluations made ahead of time, if any)."""
        p, step = self.planner, view.step
        last = self._round            # the step before's (or, in a later round, this step's)
        context, self._ahead = self._ahead, None
        if context is not None and (view.replanning or self._ahead_step != step):
            raise RuntimeError(f"agent {view.id}: a decision prepared for step "
                               f"{self._ahead_step} cannot plan step {step}")
        if context is not None:
            # opened before the earlier rounds: its individual costs partly evaluated while
            # this agent waited for the plans it needs
            self._round = context
            self._carry(context, last, view)
            decision = p.plan(view.belief, view.pose, step, coupling, visible, self.rng,
                              view.previous, context=context)
            return dataclasses.replace(decision, ahead=context.speculated)
        if not p.inside_area(view.pose):
            # outside the area nothing is in view over the horizon: fly back in
            self._round = None
            back = p.return_seed(view.pose, view.belief)
            decision = p.plan(view.belief, view.pose, step, "individual", [], self.rng,
                              start=back[None], refine=False)
            return dataclasses.replace(decision, returning=True)
        # a later round of this step re-plans from this step's plan, as it is, with the
        # earlier round's common random numbers and individual costs; the first round
        # starts from the last step's plan (shifted by the candidate set)
        again = view.replanning
        t0, c0 = time.perf_counter(), time.thread_time()
        context = p.begin(view.belief, view.pose, self.rng, None if again else view.previous,
                          keep=view.previous if again else None,
                          reuse=self._round if again else None)
        self._round = context
        if not again:
            self._carry(context, last, view)
        decision = p.plan(view.belief, view.pose, step, coupling, visible, self.rng,
                          context=context)
        return dataclasses.replace(decision, seconds=time.perf_counter() - t0,
                                   cpu_seconds=time.thread_time() - c0)
