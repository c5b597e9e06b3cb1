"""What a run prints while it runs and when it ends (``searchtrack run``, in-memory or over
Zenoh): light, so the orchestrator imports it without the planner."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

__all__ = ["Progress", "final_line"]


class Progress:
    """The progress lines of a run: one every ~5 % of the steps and one at the first
    detection, each with the entropies, the messages sent, the search status and the time
    left. Call it with each step's log line, in order."""

    def __init__(self, total: int, dt: float, printer: Callable[[str], None] = print,
                 t0: float | None = None) -> None:
        self.total, self.dt, self.printer = total, dt, printer
        self.t0 = time.monotonic() if t0 is None else t0
        self.found: float | None = None     # the detection time [s]
        self.first: tuple[int, float] | None = None   # (steps done, time) at the first line

    def left(self, k: int, now: float) -> float | None:
        """The time left [s] after ``k`` steps, from the pace of the steps since the first
        one (start-up, the kernels' loading or compiling included, is not a step's); None
        at the first step, whose pace is not known yet."""
        k0, t_first = self.first
        if k > k0:
            return (now - t_first) / (k - k0) * (self.total - k)
        return None

    def __call__(self, rec: dict) -> None:
        k = rec["step"] + 1
        if self.first is None:
            self.first = (k, time.monotonic())
        new = self.found is None and any(a["detected"] for a in rec["agents"])
        if new:
            self.found = k * self.dt
        if not (new or k % max(1, self.total // 20) == 0 or k == self.total):
            return
        ent = ", ".join(f"{a['entropy']:.2f}" for a in rec["agents"])
        msgs = sum(a.get("comms", {}).get("sent_msgs", 0) for a in rec["agents"])
        now = time.monotonic()
        el = now - self.t0
        if new:
            who = ", ".join(str(j) for j in sorted({j for a in rec["agents"]
                                                      for j in a["detected"]}))
            status = f"target DETECTED by UAV {who} at t = {self.found:.0f} s"
        elif self.found is not None:
            status = f"tracking (found at {self.found:.0f} s)"
        else:
            status = "searching"
        self.printer(f"step {k:>5}/{self.total}  {status}  entropy [nats] {ent}  "
                     f"messages {msgs}  {el:6.1f} s" + ("" if (left := self.left(k, now))
                                                         is None else f", {left:6.1f} s left"))


def final_line(summary: dict, out: str | Path, transport: str) -> str:
    """The last line a run prints: where it wrote, and whether and when the target was found."""
    sim = summary["sim_s"]
    if summary.get("detect_time_s") is None:
        found = f"the target was NOT found in {sim:.0f} s"
    else:
        who = ", ".join(str(j) for j in summary.get("detected_by") or [])
        found = (f"target found at {summary['detect_time_s']:.0f} s by UAV {who}, then "
                 f"tracked with rms error {summary['rmse_after_detection']:.1f} m")
    return (f"wrote {out}: {summary['steps']} steps over {transport}; {found}; mean entropy "
            f"{summary['mean_entropy']:.2f} nats; {summary['wall_s']:.1f} s")
