"""A run started from a folder that has its own ``analysis/`` and ``comms/`` packages (common in
research repositories) still runs the installed searchtrack: its world and agent processes
import the package, never the folder's code (issue 12)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.processes   # real processes and Zenoh sessions on loopback


def test_a_run_from_a_folder_with_a_decoy_package(tmp_path):
    for name in ("analysis", "comms", "world", "agents"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "__init__.py").write_text(
            f"raise ImportError('the decoy {name} package of the current folder was imported')\n")
    exe = Path(sys.executable).parent / "searchtrack"
    res = subprocess.run([str(exe), "run", "--steps", "3", "--set", "planner.budget=4",
                          "--set", "run.predictions=false", "--out", "out", "--timeout", "90"],
                         cwd=tmp_path, capture_output=True, text=True, timeout=180)
    logs = "".join(p.read_text() for p in (tmp_path / "out" / "logs").glob("*.log")) \
        if (tmp_path / "out" / "logs").exists() else ""
    assert res.returncode == 0, res.stdout + res.stderr + logs
    assert "decoy" not in logs
    assert (tmp_path / "out" / "steps.jsonl").read_text().count("\n") == 3
