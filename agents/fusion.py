"""The team's likelihoods into an agent's belief, fused in sequence.

:class:`MessageMeasurements` turns a likelihood message into the
:class:`agents.bayes.Measurement` a filter fuses: the sender's own sensor model (from the
message's SensorSpec) and its footprint (from its pose, roll, altitude and field of view).
:class:`OutOfSequenceFusion` wraps a filter of the :class:`agents.bayes.BayesFilter`
contract: it holds the likelihoods of each step, fuses a step's when it ends (Eq. 27; on the
grid with each cell's averaged likelihood, Eq. 29), and one that arrives late for an earlier
step within ``comms.oosm_window`` steps by re-filtering from that step (the predicted prior
and what was fused are kept for the window's steps); older ones are dropped and counted. A
likelihood of an agent and step it already holds or has fused (a second copy, relayed by
another teammate: ``comms.relay``) is dropped and counted, so nothing is fused twice.
Re-filtering puts a kept belief back, so the filter's ``belief`` must take an assignment
(:class:`agents.filter.GridFilter`'s does).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Protocol

from numpy.typing import NDArray

from agents.bayes import Measurement
from comms.messages import Likelihood, SensorSpec
from world.footprint import footprint_corners
from world.sensors import sensor_from_spec

__all__ = ["MessageMeasurements", "OutOfSequenceFusion"]


class MessageMeasurements:
    """A likelihood message -> its :class:`agents.bayes.Measurement`; each sender's sensor
    model built once from its SensorSpec (``known``: models already built)."""

    def __init__(self, known: dict[SensorSpec, object] | None = None) -> None:
        self._sensors: dict[SensorSpec, object] = dict(known or {})

    def __call__(self, msg: Likelihood) -> Measurement:
        sensor = self._sensors.get(msg.sensor)
        if sensor is None:
            sensor = self._sensors[msg.sensor] = sensor_from_spec(msg.sensor)
        corners = footprint_corners(msg.pose, msg.roll, msg.sensor.altitude, msg.sensor.fov)
        return Measurement(sensor, msg.z, msg.pose, corners)


class Rewindable(Protocol):
    """The filter :class:`OutOfSequenceFusion` wraps: the BayesFilter contract's ``fuse``
    and ``predict``, and a ``belief`` (ny, nx) that can be put back."""

    belief: NDArray

    def fuse(self, measurements: Sequence[Measurement]) -> bool: ...

    def predict(self) -> object: ...


class OutOfSequenceFusion:
    """Likelihoods held by step and fused into ``filter`` in sequence (module docstring).

    window : how many steps back a late likelihood is still fused (0: none). measure :
    a message -> the measurement the filter fuses (:class:`MessageMeasurements`).
    """

    def __init__(self, filter: Rewindable, window: int,
                 measure: Callable[[Likelihood], Measurement]) -> None:
        self.filter = filter
        self.window = window
        self.measure = measure
        self.held: dict[int, dict[int, Likelihood]] = {}     # step -> agent -> message
        # the window's steps: the belief predicted to the step, and what was fused there
        self.history: dict[int, tuple[NDArray, dict[int, Likelihood]]] = {}
        self.late_fused = 0           # late likelihoods fused by re-filtering
        self.too_old = 0              # late likelihoods older than the window: dropped
        self.duplicates = 0           # a second likelihood of an agent and step: dropped

    def hold(self, msg: Likelihood, now: int) -> bool:
        """Keep ``msg`` for fusion at the end of its step (``now``: the current step); False
        (and counted) when it is older than the window, or when this agent's likelihood of
        that step is already held or fused."""
        if (msg.agent in self.held.get(msg.step, ())
                or msg.agent in self.history.get(msg.step, (None, ()))[1]):
            self.duplicates += 1
            return False
        if msg.step in self.history or msg.step >= now:
            self.held.setdefault(msg.step, {})[msg.agent] = msg
            return True
        self.too_old += 1
        return False

    def _update(self, msgs: dict[int, Likelihood]) -> bool:
        return self.filter.fuse([self.measure(msgs[a]) for a in sorted(msgs)])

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
