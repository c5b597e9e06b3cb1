"""Behaviour digests: the sha256 of ``steps.jsonl`` of a fixed list of runs.

A refactoring must not change what the team does. This script runs the list below (every
strategy and coupling, bearing, range and mixed teams, streets, a fault, limited links, one
run over Zenoh) and prints each run's digest; ``--write FILE`` stores them, ``--check FILE``
compares against stored ones and exits 1 naming every run whose log differs.

    .venv/bin/python .ci/behaviour.py --check .ci/behaviour.json     # about 90 s on 2 cores

``--without KEY`` digests each line with KEY taken out of it and out of its agents' records
(re-serialised as the world writes them): a change that only adds a field to the log is
checked against the digests from before it.

The stored digests were re-taken at issue 22 (greedy in rounds of who can interact changed
the greedy runs; every other run differs from issue 21's digests by the added ``plan_rounds``
alone, checked with ``--without plan_rounds``) on the project's
2-core x86-64 machine with the versions of constraints.txt. It is a check by hand, before a
change that must not alter decisions lands, not a CI step: another CPU or library version
may round differently.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

RUNS: dict[str, list[str]] = {
    "default": ["sim", "--steps", "60"],
    "full": ["sim", "--strategy", "full", "--steps", "40"],
    "full3": ["sim", "--agents", "3", "--strategy", "full", "--steps", "25"],
    "adaptive": ["sim", "--strategy", "adaptive", "--agents", "3", "--steps", "40"],
    "independent": ["sim", "--strategy", "independent", "--steps", "40"],
    "joint": ["sim", "--coupling", "joint", "--steps", "30"],
    "lawnmower": ["sim", "--strategy", "lawnmower", "--steps", "40"],
    "pursuit": ["sim", "--strategy", "pursuit", "--steps", "40"],
    "range": ["sim", "--set", "sensor.kind=range", "--steps", "40"],
    "mixed": ["sim", "--scenario", "scenarios/mixed.toml", "--steps", "40"],
    "mixed_adaptive": ["sim", "--scenario", "scenarios/mixed.toml", "--strategy", "adaptive",
                       "--steps", "40"],
    "streets": ["sim", "--scenario", "scenarios/streets.toml", "--steps", "60"],
    "reach": ["sim", "--set", "planner.terminal=reach", "--set", "target.start=prior",
              "--steps", "40"],
    "faults": ["sim", "--set", "faults.agent=1", "--set", "faults.kill_at=10",
               "--set", "faults.down=10", "--steps", "40"],
    "links": ["sim", "--latency", "0.7", "--loss", "0.1", "--bandwidth", "2000",
              "--steps", "40"],
    "full_links": ["sim", "--strategy", "full", "--latency", "0.5", "--bandwidth", "1000",
                   "--steps", "30"],
    "zenoh": ["run", "--transport", "zenoh", "--steps", "30"],
}


def _digest(path: Path, without: list[str]) -> str:
    """sha256 of a steps.jsonl, with the keys ``without`` taken out of every line and of its
    agents' records first (none: the file's bytes)."""
    if not without:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    h = hashlib.sha256()
    for text in path.read_text().splitlines():
        line = json.loads(text)
        for key in without:
            line.pop(key, None)
            for rec in line.get("agents", []):
                rec.pop(key, None)
        h.update((json.dumps(line) + "\n").encode())
    return h.hexdigest()


def run_one(name: str, args: list[str], root: Path,
            without: list[str] = ()) -> tuple[str, str, float]:
    exe = Path(sys.executable).with_name("searchtrack")
    out = root / name
    t0 = time.perf_counter()
    proc = subprocess.run([str(exe), *args, "--out", str(out)], capture_output=True,
                          text=True, cwd=Path(__file__).resolve().parent.parent)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        return name, f"FAILED ({proc.returncode}): {proc.stderr.strip()[-1500:]}", wall
    digest = _digest(out / "steps.jsonl", list(without))
    return name, digest, wall


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", type=Path, help="store the digests in this JSON file")
    ap.add_argument("--check", type=Path, help="compare against the digests in this file")
    ap.add_argument("--only", nargs="*", help="run only these names")
    ap.add_argument("--without", nargs="*", default=[],
                    help="digest the logs with these keys taken out (fields a change adds)")
    ap.add_argument("--jobs", type=int, default=max(1, (os.cpu_count() or 2) // 2))
    a = ap.parse_args()
    names = a.only or list(RUNS)
    with tempfile.TemporaryDirectory(prefix="searchtrack-behaviour-") as tmp, \
            ThreadPoolExecutor(a.jobs) as pool:
        results = list(pool.map(lambda n: run_one(n, RUNS[n], Path(tmp), a.without), names))
    digests = {n: d for n, d, _ in results}
    expected = json.loads(a.check.read_text()) if a.check else {}
    bad = 0
    for n, d, wall in results:
        status = ""
        if a.check:
            status = "same" if expected.get(n) == d else "DIFFERS"
            bad += status != "same"
        print(f"{n:16s} {d[:64]:64s} {wall:6.1f} s {status}")
        if d.startswith("FAILED"):
            print(d)
    if a.write:
        a.write.write_text(json.dumps(digests, indent=1) + "\n")
    if any(d.startswith("FAILED") for d in digests.values()):
        return 2
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
