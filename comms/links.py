"""Communication limits between agents, simulated in simulated time (never by sleeping).

Every directed link i -> j has a latency [s], a jitter [s] (uniform in [0, jitter]), a
bandwidth [bytes/s] with a FIFO queue (a burst waits behind itself), a loss probability and a
communication range [m]. The receiver applies the link to each message it physically gets,
from the envelope's simulated send time, real encoded size and the sender's position: the
message is either dropped (out of range, or lost) or gets a delivery time

    ``deliver = max(send, link free) + size / bandwidth + latency + jitter * U``,

and the link is busy until ``max(send, link free) + size / bandwidth``. Each link draws from
its own stream, seeded from the run's seed and the link's ends, two uniforms per message in
send order, so delivery is a function of the run's seed and config alone, whatever the
transport and the wall clock do. The world <-> agent channel is not limited. A link cut by
the scenario's ``[faults]`` drops every message sent while it is cut (after its draws, so
the streams stay aligned with the uncut run's).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Link", "LinkLimits"]


@dataclass(frozen=True)
class LinkLimits:
    """Limits of every agent-to-agent link (0 = unlimited for bandwidth and range)."""

    latency: float = 0.0      # [s]
    jitter: float = 0.0       # [s]
    bandwidth: float = 0.0    # [bytes/s], 0 = unlimited
    loss: float = 0.0         # probability a message is lost
    comm_range: float = 0.0   # [m], 0 = unlimited

    @property
    def unlimited(self) -> bool:
        """True if no limit is set."""
        return (self.latency == 0 and self.jitter == 0 and self.bandwidth == 0
                and self.loss == 0 and self.comm_range == 0)


class Link:
    """One directed link's state: its queue and its random stream."""

    def __init__(self, limits: LinkLimits, seed: int, src: int, dst: int,
                 cut: tuple[float, float] | None = None) -> None:
        self.limits = limits
        self.cut = cut          # [from, to) simulated send times the link is cut ([faults])
        self.cut_count = 0
        self.rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5EA7, src, dst]))
        self.free_at = 0.0
        self.lost = 0
        self.out_of_range = 0

    def admit(self, send_time: float, size: int, src_pos, dst_pos) -> float | None:
        """The simulated delivery time of a message, or None if it is dropped."""
        lim = self.limits
        u_loss, u_jitter = self.rng.random(2)          # always two draws: streams stay aligned
        if self.cut is not None and self.cut[0] <= send_time < self.cut[1]:
            self.cut_count += 1
            return None
        if lim.comm_range > 0 and src_pos is not None and dst_pos is not None:
            if math.dist(src_pos, dst_pos) > lim.comm_range:
                self.out_of_range += 1
                return None
        if u_loss < lim.loss:
            self.lost += 1
            return None
        start = max(send_time, self.free_at)
        tx = size / lim.bandwidth if lim.bandwidth > 0 else 0.0
        self.free_at = start + tx
        return start + tx + lim.latency + lim.jitter * u_jitter

    def admit_many(self, sends: list[tuple[float, int]], src_pos, dst_pos) -> list:
        """:meth:`admit` of each (send time, size) in turn, from one sender position to one
        receiver position (a relay's batch): the same delivery times, counts and random
        draws (two uniforms a message, drawn here at once), cheaper when the ends are out
        of range of each other."""
        lim = self.limits
        n = len(sends)
        if n == 0:
            return []
        u = self.rng.random(2 * n)
        far = (lim.comm_range > 0 and src_pos is not None and dst_pos is not None
               and math.dist(src_pos, dst_pos) > lim.comm_range)
        out: list = []
        for i, (send_time, size) in enumerate(sends):
            if self.cut is not None and self.cut[0] <= send_time < self.cut[1]:
                self.cut_count += 1
                out.append(None)
            elif far:
                self.out_of_range += 1
                out.append(None)
            elif u[2 * i] < lim.loss:
                self.lost += 1
                out.append(None)
            else:
                start = max(send_time, self.free_at)
                tx = size / lim.bandwidth if lim.bandwidth > 0 else 0.0
                self.free_at = start + tx
                out.append(start + tx + lim.latency + lim.jitter * float(u[2 * i + 1]))
        return out
