"""docs/two-hosts.md, followed as a stranger would: its commands are read from the page (the
``sh`` blocks after a ``<!-- walkthrough: NAME -->`` marker) and run with only the address
the page says to replace replaced, host A's in one network namespace (the ``hosts`` fixture
of conftest.py) in a folder of its own, host B's in the other, in an empty folder into which
the test copies what the page's copy step copies (its ``ssh hostb`` and ``scp ... hostb:``
lines, carried out here) and nothing else. Host B's command is the one host A printed. What
each host prints is checked against the page's ``text`` blocks (numbers may differ), and the
run against the page's claims: its log is the in-memory run's, the sessions are mutual TLS,
the messages signed with each member's own Ed25519 key."""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path

import pytest
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from analysis.launch.orchestrator import COMPILING
from analysis.launch.run import run_team
from world.scenario import load_scenario

PAGE = Path(__file__).resolve().parents[2] / "docs" / "two-hosts.md"
BIN = Path(sys.executable).parent        # the venv's bin: what `. .venv/bin/activate` puts first
ADDR = "192.168.1.10"                    # the page's host A address: the one placeholder replaced
RUN_ID = "37fd37b6ed9f"                  # the page's example run id (each run makes its own)
# a plain TCP session, and a TLS one with the run's CA but no certificate of its own: neither
# may join the run (the probes run in host B's namespace while the world waits for agent 1)
PROBE = """import json, sys, zenoh
from comms.zenoh_transport import make_config
endpoint, ca = sys.argv[1], sys.argv[2]
c = make_config('client', connect=[endpoint])
if endpoint.startswith('tls/'):
    c.insert_json5('transport/link/tls/root_ca_certificate', json.dumps(ca))
try:
    zenoh.open(c)
    print('joined')
except zenoh.ZError as e:
    print('refused', e)
"""
_memory: dict[str, bytes] = {}           # config.toml text -> the in-memory run's log


def _page() -> dict[str, str]:
    """The page's marked blocks: name -> the block's text."""
    found = re.findall(r"<!-- walkthrough: (.+?) -->\n```(sh|text)\n(.*?)```", PAGE.read_text(),
                       flags=re.S)
    blocks = {name: body for name, _, body in found}
    assert len(blocks) == len(found), "a walkthrough block name is used twice"
    return blocks


def _lines(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if ln.strip()]


def _pattern(line: str, run_id: str) -> re.Pattern:
    """A line of the page's output as a pattern: its figures may differ (numbers match any
    number), the example run id stands for this run's, runs of spaces for any."""
    parts = re.split(r"(\d+(?:\.\d+)?)", line.replace(RUN_ID, "\0"))
    out = []
    for i, part in enumerate(parts):
        if i % 2:
            out.append(r"\d+(?:\.\d+)?")
        else:
            lit = re.sub(r"(?:\\ )+", r"\\s+", re.escape(part))
            out.append(lit.replace("\0", re.escape(run_id)))
    return re.compile("".join(out) + r"\s*$")


def _shows(page_text: str, console: list[str], run_id: str = RUN_ID) -> None:
    """Every line of the page's block (but a ``...``) is printed, in the page's order."""
    at = 0
    for line in _lines(page_text):
        if line.strip() == "...":
            continue
        pat = _pattern(line, run_id)
        while at < len(console) and not pat.match(console[at]):
            at += 1
        assert at < len(console), f"the page shows {line!r}; printed:\n" + "\n".join(console)
        at += 1


def _env(home: Path | None = None) -> dict[str, str]:
    """A shell after the page's `. .venv/bin/activate`: the venv's bin first on PATH (and
    host B's home, ``~``, the test's folder for it)."""
    env = dict(os.environ, PATH=f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}")
    if home is not None:
        env["HOME"] = str(home)
    assert shutil.which("searchtrack", path=env["PATH"]) == str(BIN / "searchtrack")
    return env


def _sh(ns: str, script: str, cwd: Path, home: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", "netns", "exec", ns, "sh", "-ec", script], cwd=cwd,
                          env=_env(home), capture_output=True, text=True, timeout=120)


def _copy(block: str, ns_b: str, host_a: Path, home_b: Path) -> set[tuple[str, str]]:
    """Carry out the page's copy step: ``ssh hostb CMD`` runs CMD in host B's home (in its
    namespace), ``scp SRC... hostb:DEST`` copies from host A's folder there, keeping each
    file's mode as scp does; returns the (source on A, destination on B) pairs."""
    copied = set()
    for line in _lines(block):
        words = shlex.split(line)
        if words[:2] == ["ssh", "hostb"]:
            done = _sh(ns_b, shlex.join(words[2:]), home_b, home=home_b)
            assert done.returncode == 0, done.stderr
        elif words[0] == "scp" and words[-1].startswith("hostb:"):
            dest = words[-1].removeprefix("hostb:")
            assert dest.endswith("/") and (home_b / dest).is_dir(), line
            for src in words[1:-1]:
                shutil.copy2(host_a / src, home_b / dest)
                copied.add((src, dest + Path(src).name))
        else:
            raise AssertionError(f"the copy step may only ssh hostb and scp: {line!r}")
    return copied


def _instructed(console: list[str], folder: str) -> set[tuple[str, str]]:
    """What host A's printed instructions say to copy, as (source on A, destination on B)
    pairs, B's folder being ``folder``."""
    text = "\n".join(console)
    m = re.search(r"Copy (\S+) and the key file \((\S+) in (\S+)\) into a folder there", text)
    assert m, text
    pairs = {(m[1], f"{folder}/{Path(m[1]).name}"), (f"{m[3]}/{m[2]}", f"{folder}/{m[2]}")}
    tls = re.search(r"and, from (\S+), ca\.pem and each agent's agent<j>\.pem and "
                    r"agent<j>\.key into a folder certs/ in it; then, in that folder, run", text)
    if tls:
        pairs |= {(f"{tls[1]}/{name}", f"{folder}/certs/{name}")
                  for name in ("ca.pem", "agent1.pem", "agent1.key")}
    return pairs


def _files(folder: Path) -> dict[str, int]:
    """Every file under ``folder``: relative path -> mode bits."""
    return {str(p.relative_to(folder)): p.stat().st_mode & 0o777
            for p in folder.rglob("*") if p.is_file()}


def _walk(tmp_path: Path, hosts, run: str, copy: str, agent_step: str, tls: bool) -> dict:
    """Host A's run step, the copy step and host B's agent step of the page; returns what
    was seen: host A's console, host B's output, the folders."""
    ns_a, ns_b, addr, _ = hosts
    blocks = _page()
    host_a, home_b = tmp_path / "host-a", tmp_path / "host-b"
    host_a.mkdir()
    home_b.mkdir()
    if tls:
        keys = _sh(ns_a, blocks["host-a keys"].replace(ADDR, addr), host_a)
        assert keys.returncode == 0, keys.stderr
        _shows(blocks["host-a keys prints"].replace(ADDR, addr), _lines(keys.stdout))
    (command,) = _lines(blocks[run].replace(ADDR, addr))
    world = subprocess.Popen(["ip", "netns", "exec", ns_a, "sh", "-c", "exec " + command],
                             cwd=host_a, env=_env(), stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True)
    console: list[str] = []
    agent = None
    stuck = threading.Timer(180.0, world.kill)      # a world that hangs, printing nothing
    stuck.start()
    try:
        printed = None
        for line in world.stdout:
            console.append(line.rstrip("\n"))
            if line.startswith("  searchtrack agent "):
                printed = line.strip()
                break
        assert printed is not None, "\n".join(console)
        run_id = re.search(r"--run-id (\S+)", printed)[1]
        endpoint = re.search(r"--connect (\S+)", printed)[1]
        assert endpoint == f"{'tls' if tls else 'tcp'}/{addr}:7447"
        assert "SEARCHTRACK_KEY" not in printed and '"private"' not in printed
        cd, page_agent = _lines(blocks[agent_step].replace(ADDR, addr))
        assert cd.startswith("cd ~/"), cd
        folder = cd.removeprefix("cd ~/")
        assert not (home_b / folder).exists()
        # the page's command is the printed one, but for the run id (new every run)
        assert page_agent.replace(RUN_ID, run_id) == printed, (agent_step, printed)
        copied = _copy(blocks[copy], ns_b, host_a, home_b)
        assert copied == _instructed(console, folder), "\n".join(console)
        before = _files(home_b / folder)
        assert set(before) == {dest.removeprefix(folder + "/") for _, dest in copied}
        if tls:   # the world's endpoint refuses a session without a certificate of the run
            ca = home_b / folder / "certs" / "ca.pem"
            for probe in (f"tcp/{addr}:7447", endpoint):
                done = subprocess.run(["ip", "netns", "exec", ns_b, sys.executable, "-c",
                                       PROBE, probe, str(ca)],
                                      capture_output=True, text=True, timeout=60)
                assert done.stdout.startswith("refused Unable to connect"), \
                    probe + done.stdout + done.stderr
        # host B: in its home, the page's step with the command host A printed, unchanged
        agent = subprocess.Popen(["ip", "netns", "exec", ns_b, "sh", "-ec",
                                  f"{cd}\n{printed}"], cwd=home_b, env=_env(home_b),
                                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        rest, _ = world.communicate(timeout=150)
        console += rest.splitlines()
        assert world.returncode == 0, "\n".join(console)
        out_b, _ = agent.communicate(timeout=30)
        assert agent.returncode == 0, out_b
    finally:
        stuck.cancel()
        for p in (world, agent):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
    return {"console": console, "run_id": run_id, "host_a": host_a, "folder": home_b / folder,
            "before": before, "out_b": out_b, "blocks": blocks, "copied": copied,
            "cd": cd, "printed": printed, "home_b": home_b}


def _memory_log(config: Path) -> bytes:
    text = config.read_text()
    if text not in _memory:
        run_team(load_scenario(config), config.parent.parent / "memory", plot=False)
        _memory[text] = (config.parent.parent / "memory" / "steps.jsonl").read_bytes()
    return _memory[text]


def _host_b_said_nothing(seen: dict) -> None:
    """Host B printed nothing but, on a first run, that it compiles the kernels, and wrote
    nothing: its folder holds the copied files, their modes as they were."""
    assert all(ln.startswith(COMPILING) for ln in _lines(seen["out_b"])), seen["out_b"]
    assert _files(seen["folder"]) == seen["before"]


@pytest.mark.processes
@pytest.mark.slow
def test_the_walkthrough_over_mutual_tls_as_written(tmp_path, hosts):
    t0 = time.monotonic()
    seen = _walk(tmp_path, hosts, "host-a run", "copy", "host-b agent", tls=True)
    blocks, console, host_a = seen["blocks"], seen["console"], seen["host_a"]
    addr = hosts[2]
    _shows(blocks["host-a run prints"].replace(ADDR, addr), console, seen["run_id"])
    _shows(blocks["host-a run prints at the end"], console)
    _host_b_said_nothing(seen)
    # the page's table of the files to copy is what its copy step copies
    table = re.findall(r"^\| `(\S+)` \| `~/(\S+)` \|", PAGE.read_text(), flags=re.M)
    assert set(table) == seen["copied"], table
    # the results, on host A, as the page lists them
    ls = _sh(hosts[0], blocks["results"], host_a)
    assert set(ls.stdout.split()) == set(blocks["results prints"].split()), ls.stdout
    out = host_a / "results" / "two"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["rejected"] == 0 and summary["crashes"] == [] and summary["restarts"] == []
    assert (out / "logs" / "world.log").exists() and (out / "logs" / "agent0.log").exists()
    # the log is the in-memory run's, byte for byte: the page's own command says so
    sim = _sh(hosts[0], blocks["host-a same run in memory"], host_a)
    assert sim.returncode == 0, sim.stdout + sim.stderr
    memory = (host_a / "results" / "one" / "steps.jsonl").read_bytes()
    assert (out / "steps.jsonl").read_bytes() == memory
    _memory[(out / "config.toml").read_text()] = memory
    # per-member Ed25519 signatures: the default, and host B holds agent 1's private key only
    assert tomllib.loads((out / "config.toml").read_text())["comms"]["auth"] == "ed25519"
    key = json.loads((seen["folder"] / "agent1.key").read_text())
    assert set(key) == {"node", "private", "public"} and key["node"] == 1
    assert set(key["public"]) == {"world", "0", "1"}
    public = Ed25519PrivateKey.from_private_bytes(bytes.fromhex(key["private"])).public_key()
    raw = public.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw).hex()
    assert raw == key["public"]["1"] and raw not in (key["public"]["0"], key["public"]["world"])
    assert seen["before"]["agent1.key"] == 0o600 and seen["before"]["certs/agent1.key"] == 0o600
    assert all(key["private"] not in f.read_text() for f in (out / "logs").glob("*.log"))
    print(f"walk-through over TLS: {time.monotonic() - t0:.1f} s")


@pytest.mark.processes
@pytest.mark.slow
def test_the_walkthrough_over_plain_tcp_as_written(tmp_path, hosts):
    t0 = time.monotonic()
    seen = _walk(tmp_path, hosts, "host-a run over tcp", "copy over tcp",
                 "host-b agent over tcp", tls=False)
    _host_b_said_nothing(seen)
    out = seen["host_a"] / "results" / "two-tcp"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["rejected"] == 0 and summary["crashes"] == [] and summary["restarts"] == []
    assert (out / "steps.jsonl").read_bytes() == _memory_log(out / "config.toml")
    # the same command once the run is over: it says it cannot reach the world, no traceback
    again = _sh(hosts[1], f"{seen['cd']}\n{seen['printed']}", seen["home_b"], seen["home_b"])
    assert again.returncode == 1 and "Traceback" not in again.stderr, again.stderr
    assert f"agent 1: could not reach the world at tcp/{hosts[2]}:7447 (Unable to connect" \
        in again.stderr, again.stderr
    print(f"walk-through over TCP: {time.monotonic() - t0:.1f} s")


def test_the_page_installs_as_a_fresh_clone_would():
    """The install step (not run here: it needs the network) names what the clone holds,
    and ends with the venv on PATH, as the test's shells have it."""
    lines = _lines(_page()["install"])
    assert lines[0].startswith("git clone ") and lines[0].endswith("&& cd searchtrack")
    assert lines[1] == "python3 -m venv .venv && .venv/bin/pip install -e . -c constraints.txt"
    assert lines[2] == ". .venv/bin/activate"
    root = PAGE.parents[1]
    assert (root / "constraints.txt").exists() and (root / "pyproject.toml").exists()
    assert 'searchtrack = "analysis.launch.cli:main"' in (root / "pyproject.toml").read_text()
