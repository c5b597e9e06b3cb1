"""A team across a Dask cluster (``searchtrack run --executor dask://HOST:PORT``,
analysis/launch/cluster.py), with real parts: a ``dask scheduler`` and two ``dask worker``
processes in two network namespaces joined by a veth pair (the scheduler, the world and
worker A in one, worker B in the other; the ``hosts`` fixture makes and removes them), and
the ``searchtrack run`` command in the first. The agents are spread over both workers and
the log equals the in-memory run's byte for byte (over mutual TLS too); a worker killed mid
run takes its agents down, they rejoin on the other worker and the run completes; nothing
is left afterwards, on either side: no process, no private folder, no secret in a log."""

from __future__ import annotations

import json
import os
import pickle
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from analysis.launch.cluster import PREFIX, Sealed, parse_executor
from analysis.launch.run import run_team
from world.scenario import ConfigError, Scenario, with_overrides

ROOT = Path(__file__).resolve().parents[2]
PORT = 8786                         # the namespaces are the test's own: nothing else there


def _in(ns: str, args: list[str], log: Path, **kw) -> subprocess.Popen:
    return subprocess.Popen(["ip", "netns", "exec", ns, *args], stdout=log.open("w"),
                            stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=ROOT, **kw)


@pytest.fixture
def cluster(hosts, tmp_path):
    """The scheduler and worker A in the world's namespace, worker B in the other, each
    worker with 16 threads: (namespaces, their addresses, the executor, the folder of the
    cluster's own logs)."""
    nw, na, addr_w, _ = hosts
    addr_a = addr_w.rpartition(".")[0] + ".2"
    logs = tmp_path / "cluster"
    logs.mkdir()
    py = [sys.executable, "-m"]
    address = f"tcp://{addr_w}:{PORT}"
    procs = [_in(nw, [*py, "distributed.cli.dask_scheduler", "--host", addr_w, "--port",
                      str(PORT), "--no-dashboard"], logs / "scheduler.log")]
    for ns, addr, name in ((nw, addr_w, "A"), (na, addr_a, "B")):
        procs.append(_in(ns, [*py, "distributed.cli.dask_worker", address, "--host", addr,
                              "--nthreads", "16", "--name", name, "--no-dashboard"],
                         logs / f"worker{name}.log"))
    ready = subprocess.run(["ip", "netns", "exec", nw, sys.executable, "-c",
                            "import sys; from distributed import Client\n"
                            f"c = Client('{address}', timeout=60)\n"
                            "c.wait_for_workers(2, timeout=60)\n"
                            "print(' '.join(sorted(c.scheduler_info()['workers'])))"],
                           capture_output=True, text=True, timeout=120)
    assert ready.returncode == 0, ready.stderr
    workers = ready.stdout.split()
    try:
        yield {"world_ns": nw, "other_ns": na, "addr_w": addr_w, "addr_a": addr_a,
               "executor": f"dask://{addr_w}:{PORT}", "logs": logs, "workers": workers}
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()


def _scenario(m: int, steps: int) -> Scenario:
    return with_overrides(Scenario(), {"team.agents": m, "run.steps": steps})


def _run(c: dict, tmp_path: Path, m: int, steps: int, *extra: str,
         background: bool = False):
    out = tmp_path / "run"
    args = [sys.executable, "-P", "-m", "analysis.launch.cli", "run", "--agents", str(m),
            "--steps", str(steps), "--executor", c["executor"], "--out", str(out),
            "--no-plot", *extra]
    if background:
        return out, _in(c["world_ns"], args, tmp_path / "run.txt")
    done = subprocess.run(["ip", "netns", "exec", c["world_ns"], *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=600)
    return out, done


def _memory(tmp_path: Path, m: int, steps: int) -> bytes:
    run_team(_scenario(m, steps), tmp_path / "memory", plot=False)
    return (tmp_path / "memory" / "steps.jsonl").read_bytes()


def _run_id(console: str) -> str:
    return console.split("run ", 1)[1].split(":", 1)[0]      # "run 0123456789ab: world ..."


def _nothing_left(c: dict, out: Path, console: str, processes, lost: tuple = ()) -> None:
    """No process of the run on either side, no private folder of it (but those of the
    agents of a ``lost`` worker, whose task died with it: their key and certificates gone,
    the agent removed them as it ended), no key in a log."""
    run_id = _run_id(console)
    assert processes.wait_gone(processes.mentioning(run_id)) == []
    left = sorted(Path(tempfile.gettempdir()).glob(f"{PREFIX}{run_id}-*"))
    # (a run started meanwhile on any cluster of this machine, e.g. another test's, may
    # already have swept a lost worker's folders)
    assert {p.name.split("-")[3] for p in left} <= {f"agent{j}" for j in lost}
    for folder in left:
        assert sorted(p.name for p in folder.iterdir()) == [".owner", "agent.log",
                                                            "config.toml"]
    texts = [p.read_text() for p in [*c["logs"].iterdir(), *(out / "logs").iterdir()]]
    assert not any('"private"' in t or "PRIVATE KEY" in t for t in texts)


@pytest.mark.processes
@pytest.mark.slow
@pytest.mark.parametrize(("m", "steps", "tls"), [(4, 12, True), (16, 3, False)],
                         ids=["4-uavs-tls", "16-uavs"])
def test_a_team_on_both_namespaces_workers_is_the_in_memory_run(cluster, tmp_path, processes,
                                                                 m, steps, tls):
    extra = []
    if tls:
        certs = tmp_path / "certs"
        made = subprocess.run([sys.executable, "-m", "analysis.launch.cli", "keys", "--out",
                               str(certs), "--agents", str(m), "--host", cluster["addr_w"]],
                              cwd=ROOT, capture_output=True, text=True)
        assert made.returncode == 0, made.stderr
        extra = ["--tls", str(certs)]
    out, done = _run(cluster, tmp_path, m, steps, *extra)
    assert done.returncode == 0, done.stdout + done.stderr
    assert (out / "steps.jsonl").read_bytes() == _memory(tmp_path, m, steps)
    # the world listened where the workers reach it: this host's address towards the
    # scheduler, TLS with --tls
    scheme = "tls" if tls else "tcp"
    assert f"world pid {json.loads((out / 'processes.json').read_text())['world']} on " \
           f"{scheme}/{cluster['addr_w']}:" in done.stdout
    hosts = json.loads((out / "processes.json").read_text())["hosts"]
    where = [hosts[f"agent{j}"]["worker"] for j in range(m)]
    assert sorted(set(where)) == sorted(cluster["workers"])         # both workers used
    assert where == [cluster["workers"][j % 2] for j in range(m)]    # round-robin
    for j in range(m):
        assert f"agent{j}: pid {hosts[f'agent{j}']['pid']} on " in done.stdout
        assert (out / "logs" / f"agent{j}.log").exists()
    assert not list(out.glob("agent*.key")) and not (out / "run.key").exists()
    _nothing_left(cluster, out, done.stdout, processes)


@pytest.mark.processes
@pytest.mark.slow
def test_a_lost_worker_s_agents_rejoin_on_the_other_and_the_run_completes(cluster, tmp_path,
                                                                         processes):
    m, steps = 4, 200      # (long enough for the restarted agents to rejoin: a step is
    out, run = _run(cluster, tmp_path, m, steps, background=True)    # ~40 ms here)
    deadline = time.monotonic() + 240
    steps_file = out / "steps.jsonl"
    while time.monotonic() < deadline and (
            not steps_file.exists() or len(steps_file.read_text().splitlines()) < 8):
        assert run.poll() is None, (tmp_path / "run.txt").read_text()
        time.sleep(0.2)
    before = json.loads((out / "processes.json").read_text())["hosts"]
    on_b = sorted(j for j in range(m) if cluster["addr_a"] in before[f"agent{j}"]["worker"])
    assert on_b == [1, 3]
    # worker B's host is lost: its worker processes die at once (its agents, their
    # children, die with them)
    agents = {int(pid) for pid in processes.mentioning("analysis.launch.cli agent")}
    for pid in subprocess.run(["ip", "netns", "pids", cluster["other_ns"]], text=True,
                              capture_output=True).stdout.split():
        if int(pid) not in agents:
            os.kill(int(pid), signal.SIGKILL)
    assert run.wait(300) == 0, (tmp_path / "run.txt").read_text()
    console = (tmp_path / "run.txt").read_text()
    procs = json.loads((out / "processes.json").read_text())
    restarts = procs["restarts"]
    assert sorted(r["agent"] for r in restarts) == on_b
    worker_a = next(w for w in cluster["workers"] if cluster["addr_w"] in w)
    assert all(r["lost"] and r["new_worker"] == worker_a for r in restarts)
    for j in on_b:
        assert f"agent {j} (pid {before[f'agent{j}']['pid']}) was lost with its Dask worker" \
            in console
        assert procs["hosts"][f"agent{j}"]["worker"] == worker_a
    lines = [json.loads(x) for x in steps_file.read_text().splitlines()]
    assert [ln["step"] for ln in lines] == list(range(steps))
    rejoined = {rec["agent"] for ln in lines for rec in ln["agents"] if rec.get("rejoined")}
    assert rejoined == set(on_b)
    summary = json.loads((out / "summary.json").read_text())
    assert [r["agent"] for r in summary["restarts"]] == on_b
    assert all(r["step"] is not None for r in summary["restarts"])
    assert subprocess.run(["ip", "netns", "pids", cluster["other_ns"]], text=True,
                          capture_output=True).stdout.split() == []
    _nothing_left(cluster, out, console, processes, lost=tuple(on_b))
    # the next run on a cluster of this machine sweeps what a lost worker's tasks could not
    # remove
    again = tmp_path / "again"
    again.mkdir()
    _, done = _run(cluster, again, 2, 2)
    assert done.returncode == 0, done.stdout + done.stderr
    assert not list(Path(tempfile.gettempdir()).glob(f"{PREFIX}{_run_id(console)}-*"))


@pytest.mark.processes
@pytest.mark.slow
@pytest.mark.parametrize("end", ["ctrl-c", "dead-world"])
def test_a_run_ended_early_leaves_no_agent_on_any_worker(cluster, tmp_path, processes, end):
    """Ctrl-C (SIGINT to the orchestrator: exit 130), or the world SIGKILLed (exit 3, the
    log complete up to its last step): every agent on both workers ends."""
    out, run = _run(cluster, tmp_path, 4, 300, background=True)
    steps_file = out / "steps.jsonl"
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and (
            not steps_file.exists() or len(steps_file.read_text().splitlines()) < 3):
        assert run.poll() is None, (tmp_path / "run.txt").read_text()
        time.sleep(0.2)
    role = " run " if end == "ctrl-c" else " world "
    victim = next(pid for pid, cmd in processes.mentioning(str(out)).items()
                  if role in cmd and "ip netns" not in cmd)
    os.kill(victim, signal.SIGINT if end == "ctrl-c" else signal.SIGKILL)
    assert run.wait(60) == (130 if end == "ctrl-c" else 3)
    console = (tmp_path / "run.txt").read_text()
    assert ("interrupted: stopping every process" if end == "ctrl-c" else
            "error: the world process exited with signal SIGKILL") in console
    procs = json.loads((out / "processes.json").read_text())
    assert processes.wait_gone([procs[f"agent{j}"] for j in range(4)]) == []
    assert processes.wait_gone(processes.mentioning(_run_id(console))) == []
    assert not list(Path(tempfile.gettempdir()).glob(f"{PREFIX}{_run_id(console)}-*"))


def test_sealed_files_never_show_their_bytes():
    """What a dashboard or a log would print of an agent's secrets: how many files, no more;
    and it crosses a pickle (Dask's serialisation) whole."""
    secret = {"agent.key": b'{"node": 1, "private": "00ff"}', "certs/agent1.key": b"KEY"}
    sealed = Sealed(secret)
    assert repr(sealed) == str(sealed) == "<sealed: 2 files>"
    assert "private" not in repr(sealed) and "private" not in f"{[sealed]}"
    assert pickle.loads(pickle.dumps(sealed)).files == secret


@pytest.mark.parametrize("bad", ["tcp://h:1", "dask://h", "dask://h:0", "dask://:8786",
                                 "dask://h:port"])
def test_a_bad_executor_is_named_with_the_form(bad):
    with pytest.raises(ConfigError, match=r"--executor = .*dask://HOST:PORT"):
        parse_executor(bad)
    assert parse_executor("dask://10.0.0.1:8786") == "tcp://10.0.0.1:8786"


@pytest.mark.processes
def test_a_cluster_too_small_or_absent_is_refused_before_anything_starts(tmp_path,
                                                                        monkeypatch):
    """Each agent holds a worker thread for the whole run: too few are refused with the
    numbers and the fix; no scheduler at the address is named; neither starts a world."""
    from distributed import LocalCluster

    from analysis.launch import cluster as cluster_module
    from analysis.launch.orchestrator import free_port, run_distributed

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp",
                      host="127.0.0.1",
                      dashboard_address=None) as small:
        address = small.scheduler_address.replace("tcp://", "dask://")
        with pytest.raises(ConfigError, match=r"has 1 threads on 1 workers; each agent holds "
                           r"one for the whole run, so a team of 2 needs 2: start the workers "
                           r"with --nthreads 2"):
            run_distributed(_scenario(2, 2), tmp_path / "small", executor=address)
    assert not (tmp_path / "small" / "steps.jsonl").exists()
    monkeypatch.setattr(cluster_module, "CONNECT_TIMEOUT", 1.0)
    with pytest.raises(ConfigError, match=r"no Dask scheduler answered at tcp://127\.0\.0\.1:"):
        run_distributed(_scenario(2, 2), tmp_path / "none",
                        executor=f"dask://127.0.0.1:{free_port()}")


@pytest.mark.parametrize(("args", "needle"), [
    (["--executor", "slurm://x:1"], "--executor = 'slurm://x:1': must be dask://HOST:PORT"),
    (["--executor", "dask://127.0.0.1:8786", "--transport", "memory"],
     "with --transport memory: agents on Dask workers talk over Zenoh"),
])
def test_the_run_command_names_a_bad_executor(tmp_path, capsys, args, needle):
    from analysis.launch.cli import main

    assert main(["run", *args, "--out", str(tmp_path / "r")]) == 2
    assert needle in capsys.readouterr().err


@pytest.mark.processes
def test_a_task_runs_its_agent_in_a_private_folder_and_sends_its_log_back(tmp_path):
    """DaskAgents on an in-process cluster: the task's process prints (here `searchtrack
    --version`), its log reaches logs/NAME.log, the start names its pid, host and worker,
    and the private folder, its files written mode 600, is gone afterwards."""
    from distributed import LocalCluster

    from analysis.launch.cluster import DaskAgents, _write_private
    from analysis.launch.provenance import package_version

    folder = tmp_path / "private"
    folder.mkdir(mode=0o700)
    _write_private(folder, {"agent.key": b"k", "certs/ca.pem": b"c"})
    assert {p.name: p.stat().st_mode & 0o777 for p in folder.rglob("*") if p.is_file()} \
        == {"agent.key": 0o600, "ca.pem": 0o600}
    logs = tmp_path / "logs"
    logs.mkdir()
    with LocalCluster(n_workers=1, threads_per_worker=2, processes=False, protocol="tcp",
                      host="127.0.0.1", dashboard_address=None) as local:
        pool = DaskAgents(local.scheduler_address, "0123456789ab", 1, logs)
        handle = pool.spawn("agent0", 0, ["--version"], {"config.toml": b""},
                            {"agent.key": b'{"private": "00"}'})
        assert handle.wait(60) == 0
        started = [e for e in pool.events() if e["kind"] == "started"]
        pool.close()
    assert [(e["name"], e["worker"]) for e in started] == [("agent0", handle.worker)]
    assert handle.pid == started[0]["pid"] and handle.host == started[0]["host"]
    assert (logs / "agent0.log").read_text().strip() == f"searchtrack {package_version()}"
    assert not list(Path(tempfile.gettempdir()).glob(f"{PREFIX}0123456789ab-*"))


def test_an_agent_on_a_worker_runs_without_the_nanny_s_settings(monkeypatch):
    """The environment a task gives its agent: the worker's, less what the Dask nanny set for
    its worker process alone (with MALLOC_TRIM_THRESHOLD_ = 65536 an agent stepped 1.5x
    slower here), its parent's pid and the hash seed it fixes; a value the user gave that
    differs from the nanny's is kept."""
    from analysis.launch.cluster import _agent_environment

    for k, v in {"MALLOC_TRIM_THRESHOLD_": "65536", "OMP_NUM_THREADS": "1",
                 "MKL_NUM_THREADS": "4", "PYTHONHASHSEED": "6640", "__DASK_PARENT_PID": "7",
                 "SEARCHTRACK_KEY": "secret", "MY_SETTING": "kept"}.items():
        monkeypatch.setenv(k, v)
    env = _agent_environment()
    assert not {"MALLOC_TRIM_THRESHOLD_", "OMP_NUM_THREADS", "PYTHONHASHSEED",
                "__DASK_PARENT_PID", "SEARCHTRACK_KEY"} & set(env)
    assert env["MKL_NUM_THREADS"] == "4" and env["MY_SETTING"] == "kept"
