"""Faults at scale: a large team over Zenoh with an agent SIGKILLed every ``every`` steps.

The victims are drawn from a generator of ``seed`` (any agent, a repeat allowed); each kill
happens once the log has reached the kill step and the victim's current process is known
(``processes.json``). The orchestrator restarts the agent (``--restart``), the world hears of
the death by liveliness and flies the UAV on its last plan meanwhile, and the restarted agent
plans again from its donor's belief. The benchmark checks what a user relies on: the run
exits 0, every step is logged, every crash is in the summary, and every restarted agent plans
again within 2 steps of the step its hello reached the world at.
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np

from analysis.bench.runs import large_team

__all__ = ["bench_chaos", "format_chaos_table"]


def _lines(out: Path) -> list[dict]:
    path = out / "steps.jsonl"
    if not path.exists():
        return []
    return [json.loads(x) for x in path.read_text().splitlines() if x.endswith("}")]


def bench_chaos(agents: int = 32, steps: int = 100, every: int = 20, seed: int = 0,
                out: str | Path | None = None, timeout: float = 3600.0) -> dict:
    """Run :func:`analysis.bench.runs.large_team` of ``agents`` UAVs for ``steps`` steps over
    Zenoh, SIGKILL an agent drawn from ``seed`` at steps every, 2 every, ... (each at least
    ``every`` steps before the end, for the restart to land); returns the
    kills, the crashes the summary lists and the checks (module docstring)."""
    import tempfile

    from analysis.launch.orchestrator import run_distributed
    from world.scenario import Scenario, with_overrides

    sc = with_overrides(Scenario(), {**large_team(agents), "run.steps": steps})
    tmp = None
    if out is None:
        tmp = tempfile.TemporaryDirectory(prefix="searchtrack-chaos-")
        out = tmp.name
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    at = list(range(every, steps - every + 1, every))   # the last kill leaves `every` steps
    victims = np.random.default_rng(np.random.SeedSequence([seed, 0xC4A05])).integers(
        0, agents, size=len(at)).tolist()
    result: dict = {}
    printed: list[str] = []
    t0 = time.perf_counter()

    def go() -> None:
        result["r"] = run_distributed(sc, out, timeout=timeout, printer=printed.append,
                                      plot=False, restart=len(at) + 1)

    th = threading.Thread(target=go)
    th.start()
    kills = []
    for step, victim in zip(at, victims, strict=True):
        while th.is_alive():
            lines = _lines(out)
            if lines and lines[-1]["step"] >= step and (out / "processes.json").exists():
                break
            time.sleep(0.2)
        if not th.is_alive():
            break
        pid = json.loads((out / "processes.json").read_text())[f"agent{victim}"]
        try:
            os.kill(pid, signal.SIGKILL)
            kills.append({"step": step, "agent": victim, "pid": pid})
        except ProcessLookupError:
            kills.append({"step": step, "agent": victim, "pid": pid, "gone": True})
    th.join()
    wall = time.perf_counter() - t0
    code, summary = result.get("r", (None, None))
    lines = _lines(out)
    crashes = (summary or {}).get("crashes", [])
    late = [c for c in crashes if c.get("back") is None or c.get("hello_step") is None
            or c["back"] - c["hello_step"] > 2]
    checks = {"exit_0": code == 0,
              "every_step_logged": [ln["step"] for ln in lines] == list(range(steps)),
              "every_kill_a_crash": len(crashes) == len(kills),
              "planning_within_2_steps": not late and bool(crashes) == bool(kills)}
    if tmp is not None:
        tmp.cleanup()
    return {"benchmark": "chaos", "agents": agents, "steps": steps, "every": every,
            "seed": seed, "cores": os.cpu_count(), "wall_s": round(wall, 1),
            "startup_s": (summary or {}).get("startup_s"), "kills": kills,
            "crashes": [{k: c.get(k) for k in ("agent", "from", "hello_step", "back", "why")}
                        for c in crashes],
            "checks": checks, "ok": all(checks.values()),
            "printed_tail": printed[-5:] if not all(checks.values()) else []}


def format_chaos_table(r: dict) -> str:
    """The chaos benchmark as text."""
    lines = [f"{r['agents']} UAVs over Zenoh, {r['steps']} steps, an agent SIGKILLed every "
             f"{r['every']} steps (seed {r['seed']}), {r['cores']} cores: {r['wall_s']} s, "
             f"start-up {r['startup_s']} s",
             f"{'killed at':>10} {'agent':>6} {'down from':>10} {'hello at':>9} {'back at':>8}"]
    by_agent: dict[int, list[dict]] = {}
    for c in r["crashes"]:
        by_agent.setdefault(c["agent"], []).append(c)
    for k in r["kills"]:
        c = by_agent.get(k["agent"], [{}]).pop(0) if by_agent.get(k["agent"]) else {}
        lines.append(f"{k['step']:>10} {k['agent']:>6} {c.get('from', '-')!s:>10} "
                     f"{c.get('hello_step', '-')!s:>9} {c.get('back', '-')!s:>8}")
    lines.append("checks: " + ", ".join(f"{k} {'yes' if v else 'NO'}"
                                        for k, v in r["checks"].items()))
    lines += r.get("printed_tail", [])
    return "\n".join(lines)
