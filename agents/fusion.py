"""The team's likelihoods into an agent's belief: rebuilt on its grid, fused in sequence.

:class:`GridLikelihoods` rebuilds ``P(z | x)`` on the agent's grid from a likelihood
message (Eq. 29), with each sender's own sensor model (from the message's SensorSpec).
:class:`OutOfSequenceFusion` wraps a filter: it holds the likelihoods of each step, fuses a
step's when it ends (Eq. 27), and one that arrives late for an earlier step within
``comms.oosm_window`` steps by re-filtering from that step (the predicted prior and what was
fused are kept for the window's steps); older ones are dropped and counted.

The filter it wraps needs ``belief`` (ny, nx), ``update_boxes(likelihoods) -> collapsed`` and
``predict()`` (:class:`agents.filter.GridFilter`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

from numpy.typing import NDArray

from agents.filter import BoxLikelihood, cell_likelihood_box
from agents.grid import Grid
from comms.messages import Likelihood, SensorSpec
from world.footprint import footprint_corners
from world.sensors import sensor_from_spec

__all__ = ["GridLikelihoods", "OutOfSequenceFusion"]


class GridLikelihoods:
    """``P(z | x)`` of a likelihood message on ``grid``, averaged over each cell, on the cells
    its footprint touches (Eq. 29, :func:`agents.filter.cell_likelihood_box`); each sender's
    sensor model built once from its SensorSpec (``known``: models already built)."""

    def __init__(self, grid: Grid, known: dict[SensorSpec, object] | None = None) -> None:
        self.grid = grid
        self._sensors: dict[SensorSpec, object] = dict(known or {})

    def __call__(self, msg: Likelihood) -> BoxLikelihood:
        sensor = self._sensors.get(msg.sensor)
        if sensor is None:
            sensor = self._sensors[msg.sensor] = sensor_from_spec(msg.sensor)
        corners = footprint_corners(msg.pose, msg.roll, msg.sensor.altitude, msg.sensor.fov)
        return cell_likelihood_box(sensor, msg.z, msg.pose, corners, self.grid)


class Fusable(Protocol):
    """The filter :class:`OutOfSequenceFusion` wraps."""

    belief: NDArray

    def update_boxes(self, likelihoods: list[BoxLikelihood]) -> bool: ...

    def predict(self) -> None: ...


class OutOfSequenceFusion:
    """Likelihoods held by step and fused into ``filter`` in sequence (module docstring).

    window : how many steps back a late likelihood is still fused (0: none). on_grid :
    a message -> its likelihood on the filter's grid (:class:`GridLikelihoods`).
    """

    def __init__(self, filter: Fusable, window: int,
                 on_grid: Callable[[Likelihood], BoxLikelihood]) -> None:
        self.filter = filter
        self.window = window
        self.on_grid = on_grid
        self.held: dict[int, dict[int, Likelihood]] = {}     # step -> agent -> message
        # the window's steps: the belief predicted to the step, and what was fused there
        self.history: dict[int, tuple[NDArray, dict[int, Likelihood]]] = {}
        self.late_fused = 0           # late likelihoods fused by re-filtering
        self.too_old = 0              # late likelihoods older than the window: dropped

    def hold(self, msg: Likelihood, now: int) -> bool:
        """Keep ``msg`` for fusion at the end of its step (``now``: the current step); False
        (and counted) when it is older than the window."""
        if msg.step in self.history or msg.step >= now:
            self.held.setdefault(msg.step, {})[msg.agent] = msg
            return True
        self.too_old += 1
        return False

    def _update(self, msgs: dict[int, Likelihood]) -> bool:
        return self.filter.update_boxes([self.on_grid(msgs[a]) for a in sorted(msgs)])

    def fuse(self, step: int) -> tuple[dict[int, Likelihood], bool]:
        """Fuse step ``step``'s likelihoods into the filter's belief predicted to it (Eq. 27,
        29), after re-filtering from the earliest earlier step a late likelihood arrived for
        (update, then predict, Eq. 28, step by step). Returns the step's likelihoods
        (agent -> message) and whether any update collapsed the belief to the prior."""
        late = sorted(s for s in self.held if s < step)
        collapsed = False
        if late:
            first = late[0]
            belief = self.history[first][0]
            for s in range(first, step):
                _, fused = self.history[s]
                new = self.held.pop(s, {})
                self.late_fused += len(new)
                fused = {**fused, **new}
                self.history[s] = (belief, fused)
                self.filter.belief = belief
                collapsed |= self._update(fused)
                self.filter.predict()
                belief = self.filter.belief
        prior = self.filter.belief
        held = self.held.pop(step, {})
        collapsed |= self._update(held)
        if self.window > 0:
            self.history[step] = (prior, dict(held))
            for s in [s for s in self.history if s <= step - self.window]:
                del self.history[s]
        return held, collapsed
