"""What a member of a run publishes for viewers, and how coarse: the rates of the telemetry
channel (issue 24: the live view, recordings and exports).

Telemetry is read-only: it never changes what a member does, and the link limits do not
apply to it (it is not team traffic). Its volume is bounded by two stated rates:

- **resolution**: a belief (ny, nx) is summed over square blocks of ``factor x factor``
  cells, ``factor = ceil(max(ny, nx) / grid_max)`` (``grid_max`` 128 by default), so no
  published grid has more than ``grid_max`` cells a side (the default 1 km area at 10 m
  cells is sent whole, 100 x 100; the 64-UAV scenario's 5.6 km area as 112 x 112 cells of
  50 m). Block sums keep the belief a probability distribution (it still sums to 1);
- **rate**: agent j's belief goes out at the steps k with ``(k - j) % every == 0``,
  ``every = M`` by default: each step carries one agent's belief, the agents in turn, whatever
  the team's size (agent 0's at steps 0, 2, 4, ... of a 2-UAV team; every 16th step at
  M = 16). Everything else (poses, plans, estimates, messages, scalars) goes out every step:
  it is small. One grid a step is what keeps a live view within a few per cent of the run's
  own time on two cores (README, "Seeing a run"); in the default run every agent holds the
  same team belief, so the turn loses nothing there.

Standard library and NumPy only: both the agents and the viewer import it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["GRID_MAX", "TelemetryRates", "block_factor", "coarse_belief"]

GRID_MAX = 128          # the largest published grid side [cells]
BELIEFS_PER_STEP = 1    # how many agents' beliefs a step carries (the default rate)


def block_factor(shape: tuple[int, int], grid_max: int = GRID_MAX) -> int:
    """The side of the square blocks of cells a belief of ``shape`` (ny, nx) is summed over,
    so that neither side of the result exceeds ``grid_max`` cells."""
    if grid_max < 1:
        raise ValueError(f"grid_max = {grid_max!r}: a grid needs at least 1 cell a side")
    return max(1, math.ceil(max(shape) / grid_max))


def coarse_belief(belief: NDArray, factor: int) -> NDArray[np.float64]:
    """``belief`` (ny, nx) summed over ``factor x factor`` blocks of cells: shape
    (ceil(ny / factor), ceil(nx / factor)), the last row and column of blocks holding what
    is left of the grid (padded with zeros). The sum is kept."""
    b = np.asarray(belief, dtype=float)
    if factor == 1:
        return b.copy()
    ny, nx = b.shape
    cy, cx = -(-ny // factor), -(-nx // factor)
    padded = np.zeros((cy * factor, cx * factor))
    padded[:ny, :nx] = b
    return padded.reshape(cy, factor, cx, factor).sum(axis=(1, 3))


@dataclass(frozen=True)
class TelemetryRates:
    """The telemetry's stated rates: ``grid_max`` cells a side at most, and each agent's
    belief every ``every`` steps (0: the default for the team, ``M``: one belief a step)."""

    grid_max: int = GRID_MAX
    every: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.grid_max, int) or self.grid_max < 1:
            raise ValueError(f"telemetry grid_max = {self.grid_max!r}: an integer >= 1 "
                             f"[cells a side] is allowed")
        if not isinstance(self.every, int) or self.every < 0:
            raise ValueError(f"telemetry every = {self.every!r}: an integer >= 0 [steps] "
                             f"is allowed (0: every M steps, one agent's belief a step)")

    def period(self, agents: int) -> int:
        """Steps between two beliefs of one agent, for a team of ``agents``."""
        return self.every or max(1, math.ceil(agents / BELIEFS_PER_STEP))

    def belief_due(self, step: int, agent: int, agents: int) -> bool:
        """Does agent ``agent`` publish its belief at step ``step``?"""
        return (step - agent) % self.period(agents) == 0

    def to_text(self) -> str:
        """``GRID_MAX:EVERY``, as the command line takes it (:meth:`parse`)."""
        return f"{self.grid_max}:{self.every}"

    @classmethod
    def parse(cls, text: str) -> TelemetryRates:
        """The rates of ``GRID_MAX:EVERY`` (or ``GRID_MAX`` alone); ValueError naming the
        value and what is allowed."""
        parts = str(text).split(":")
        try:
            if len(parts) > 2:
                raise ValueError
            nums = [int(p) for p in parts]
        except ValueError:
            raise ValueError(f"telemetry rates {text!r}: GRID_MAX[:EVERY] with integers "
                             f"GRID_MAX >= 1 [cells] and EVERY >= 0 [steps] is allowed") from None
        return cls(*nums)
