"""Two real network stacks: Linux network namespaces joined by a veth pair, made and removed
by the test (addresses only inside them). The world and agent 0 run in one (``searchtrack run
--listen ... --local-agents 1``), agent 1 in the other, started with the command the
orchestrator prints. The log equals the in-memory run's byte for byte, and still does when
the link is cut for 15 s (past Zenoh's 10 s session lease) mid-run and brought back: the
sessions reconnect and every message lost in the cut is recovered, none taken twice."""

from __future__ import annotations

import json
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from analysis.launch.run import run_team
from world.scenario import Scenario, dump_scenario, with_overrides

SC = {"grid.width": 400.0, "grid.height": 400.0, "run.steps": 300, "planner.budget": 4,
      "planner.samples": 2, "run.predictions": False, "team.agents": 2}
BIN = Path(sys.executable).parent


# the namespaces: the ``hosts`` fixture of conftest.py (skipped where they are not allowed)
pytestmark = [pytest.mark.processes, pytest.mark.slow]


def _two_host_run(tmp_path: Path, hosts, cut_s: float = 0.0, tls: Path | None = None,
                  wait_for=None) -> tuple[Path, list[str]]:
    nw, na, addr_w, vw = hosts
    sc = with_overrides(Scenario(), SC)
    (tmp_path / "sc.toml").write_text(dump_scenario(sc))
    out = tmp_path / "run"
    scheme = "tls" if tls else "tcp"
    world = subprocess.Popen(
        ["ip", "netns", "exec", nw, str(BIN / "searchtrack"), "run", "--scenario",
         str(tmp_path / "sc.toml"), "--out", str(out), "--listen", f"{scheme}/{addr_w}:7447",
         "--local-agents", "1", "--timeout", "150",
         *(["--tls", str(tls)] if tls else [])],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    console: list[str] = []
    agent = None
    try:
        for line in world.stdout:
            console.append(line.rstrip())
            if line.startswith("  searchtrack agent "):
                cmd = shlex.split(line)
                if tls:            # what the printed instructions say to copy
                    (out / "certs").mkdir()
                    for name in ("ca.pem", "agent1.pem", "agent1.key"):
                        shutil.copy(tls / name, out / "certs" / name)
                assert "--key-file" in cmd and "SEARCHTRACK_KEY" not in line
                assert '"private"' not in line
                agent = subprocess.Popen(["ip", "netns", "exec", na,
                                          str(BIN / "searchtrack"), *cmd[1:]], cwd=out,
                                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                         text=True)
                break
        assert agent is not None, "\n".join(console)
        if cut_s:
            log = out / "steps.jsonl"
            wait_for(lambda: log.exists() and log.read_bytes().count(b"\n") >= 30, 60.0,
                     "30 steps before the cut")
            subprocess.run(["ip", "-n", nw, "link", "set", vw, "down"], check=True)
            time.sleep(cut_s)
            subprocess.run(["ip", "-n", nw, "link", "set", vw, "up"], check=True)
        rest, _ = world.communicate(timeout=200)
        console += rest.splitlines()
        assert world.returncode == 0, "\n".join(console)
        agent.wait(timeout=30)
        assert agent.returncode == 0, agent.stdout.read()
    finally:
        for p in (world, agent):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
    run_team(sc, tmp_path / "memory", plot=False)
    return out, console


def _no_message_lost_or_taken_twice(out: Path) -> None:
    summary = json.loads((out / "summary.json").read_text())
    assert summary["rejected"] == 0 and summary["crashes"] == [], summary
    last = json.loads((out / "timings.jsonl").read_text().splitlines()[-1])
    assert all(a["rejected"] == 0 for a in last["agents"]), last


def test_two_namespaces_give_the_memory_run(tmp_path, hosts):
    out, console = _two_host_run(tmp_path, hosts)
    assert any("Copy" in c and "agent1.key" in c for c in console)
    assert (out / "steps.jsonl").read_bytes() == \
        (tmp_path / "memory" / "steps.jsonl").read_bytes()
    _no_message_lost_or_taken_twice(out)
    assert oct((out / "agent1.key").stat().st_mode & 0o777) == "0o600"
    assert not (out / "agent0.key").exists()      # a local agent's key never touches disk
    key = json.loads((out / "agent1.key").read_text())
    assert key["node"] == 1 and set(key["public"]) == {"world", "0", "1"}
    assert all(key["private"] not in f.read_text() for f in (out / "logs").glob("*.log"))


def test_a_15_s_cut_past_the_lease_is_recovered(tmp_path, hosts, wait_for):
    out, _ = _two_host_run(tmp_path, hosts, cut_s=15.0, wait_for=wait_for)
    assert (out / "steps.jsonl").read_bytes() == \
        (tmp_path / "memory" / "steps.jsonl").read_bytes()
    _no_message_lost_or_taken_twice(out)


def test_over_mutual_tls_and_a_rogue_from_the_other_namespace_cannot_join(tmp_path, hosts):
    """``searchtrack keys`` for the world's address, then the two-namespace run over TLS:
    the remote agent follows the printed instructions, the log is the memory run's; a
    session from the agent's namespace with no certificate of the run is refused."""
    nw, na, addr_w, _ = hosts
    certs = tmp_path / "certs"
    subprocess.run([str(BIN / "searchtrack"), "keys", "--out", str(certs), "--agents", "2",
                    "--host", addr_w], check=True, capture_output=True)
    out, console = _two_host_run(tmp_path, hosts, tls=certs)
    assert any("into a folder certs/" in c for c in console)
    assert (out / "steps.jsonl").read_bytes() == \
        (tmp_path / "memory" / "steps.jsonl").read_bytes()
    _no_message_lost_or_taken_twice(out)
    listener = subprocess.Popen(
        ["ip", "netns", "exec", nw, sys.executable, "-c",
         "import sys, time, zenoh\n"
         "from comms.zenoh_transport import make_config\n"
         f"s = zenoh.open(make_config('router', listen=['tls/{addr_w}:7448'], "
         f"tls=({str(certs)!r}, 'world')))\n"
         "print('up', flush=True); time.sleep(30)"],
        stdout=subprocess.PIPE, text=True)
    try:
        assert listener.stdout.readline().strip() == "up"
        rogue = subprocess.run(
            ["ip", "netns", "exec", na, sys.executable, "-c",
             "import json, zenoh\n"
             "from comms.zenoh_transport import make_config\n"
             f"c = make_config('client', connect=['tls/{addr_w}:7448'])\n"
             "c.insert_json5('transport/link/tls/root_ca_certificate', "
             f"json.dumps({str(certs / 'ca.pem')!r}))\n"
             "try:\n    zenoh.open(c)\nexcept zenoh.ZError as e:\n    print('refused', e)\n"],
            capture_output=True, text=True, timeout=60)
        assert rogue.stdout.startswith("refused Unable to connect"), rogue.stdout + rogue.stderr
    finally:
        listener.kill()
        listener.wait()


def test_a_15_s_cut_over_tls_with_access_control_is_recovered(tmp_path, hosts, wait_for):
    """The cut again, over mutual TLS with the world's access-control list on: the TLS
    session comes back, and the recovery's queries and replies pass the list."""
    certs = tmp_path / "certs"
    subprocess.run([str(BIN / "searchtrack"), "keys", "--out", str(certs), "--agents", "2",
                    "--host", hosts[2]], check=True, capture_output=True)
    out, _ = _two_host_run(tmp_path, hosts, cut_s=15.0, tls=certs, wait_for=wait_for)
    assert (out / "steps.jsonl").read_bytes() == \
        (tmp_path / "memory" / "steps.jsonl").read_bytes()
    _no_message_lost_or_taken_twice(out)
