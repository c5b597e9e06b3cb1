"""Agents on Dask workers: ``searchtrack run --executor dask://HOST:PORT``.

The orchestrator (analysis/launch/orchestrator.py) runs the world on the launching host and
hands each agent to :class:`DaskAgents`, which starts it on a worker of an existing Dask
cluster as a Dask task, :func:`agent_task`, that runs ``searchtrack agent`` there as its own
OS process and stays with it until it ends. What the orchestrator holds for it is a
:class:`RemoteAgent`, which answers ``poll``, ``wait``, ``kill`` and ``send_signal`` like the
``subprocess.Popen`` of a local agent, so that one supervision loop serves both.

- **Placement**: round-robin over the workers (sorted by address), each agent a task pinned
  to its worker (``workers=[address]``, no other worker allowed: Dask must not re-run an
  agent elsewhere on its own, as a fresh agent would not rejoin). A task holds one of its
  worker's threads for the whole run, so the workers' threads must be at least the agents
  placed on them (refused with the numbers otherwise).
- **Secrets**: the agent's key (and, with ``--tls``, the run's CA and the agent's certificate
  and private key) reach the worker as :class:`Sealed` data scattered straight from this
  client to that worker (``direct=True``: the scheduler holds only its key; through the
  scheduler, which does not log it, if this host cannot reach the worker), whose ``repr`` is
  ``<sealed ...>``, so neither a task's arguments in the dashboard nor a log shows them. The
  task writes them with mode 600 into a private folder (mode 700); the agent reads its key
  with ``--key-file``, never from its command line, and removes key and certificates as it
  ends (also when its worker died first: it then gets SIGTERM); the task removes the folder,
  and every run sweeps the workers' folders whose worker process is gone.
- **Supervision**: the task reports the agent's pid, host and worker, streams its log back
  (Dask events on the run's topic, about once a second; the orchestrator writes them to the
  run directory's ``logs/``) and returns its exit code. A worker that leaves the cluster
  takes its agents down with it (they die with their worker process); the orchestrator sees
  it gone, the world declares them down by liveliness, and with restarts left they are
  started again, with ``--resync``, on a worker still there.
- **Stopping**: every agent has a Dask ``Event``; setting it (``kill`` / ``send_signal``, on
  Ctrl-C or a dead world) makes its task end the process (SIGTERM, then SIGKILL after 5 s).
  An agent whose orchestrator vanished without a word ends by itself once the world is gone
  (the world dies with its orchestrator; agents abort on the world's death).
"""

from __future__ import annotations

import codecs
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

from analysis.launch.children import PARENT_ENV, die_with_parent, status_mb
from world.scenario import ConfigError

__all__ = ["ClusterError", "DaskAgents", "RemoteAgent", "Sealed", "agent_task",
           "parse_executor", "route_to"]

WORKER_LOST = -int(signal.SIGKILL)      # the exit a lost worker's agent is given
CONNECT_TIMEOUT = 30.0                    # [s] for the scheduler to answer at the start
RPC_TIMEOUT = 10.0                        # [s] for any later call to it
START_TIMEOUT = 120.0                     # [s] for a task to start its agent
PRIVATE_ENV = "SEARCHTRACK_PRIVATE_DIR"   # the agent removes its private folder as it ends
PREFIX = "searchtrack-agent-"             # private folders: PREFIX<run>-<name>-<random>
OWNER = ".owner"                          # in each: the pid of the worker process it is for


def parse_executor(executor: str) -> str:
    """The scheduler's ``tcp://HOST:PORT`` of ``--executor dask://HOST:PORT``; ConfigError
    naming the value and the form otherwise."""
    host, _, port = executor.removeprefix("dask://").rpartition(":")
    if not executor.startswith("dask://") or not host or not port.isdigit() \
            or not 0 < int(port) < 65536:
        raise ConfigError(f"--executor = {executor!r}: must be dask://HOST:PORT, the address "
                          f"of a Dask scheduler (dask scheduler prints it)")
    return f"tcp://{host}:{port}"


def route_to(address: str) -> str:
    """This host's address on the route to ``address`` (tcp://HOST:PORT): the one a worker
    that reaches the scheduler can most likely reach this host at (no packet is sent)."""
    host, _, port = address.removeprefix("tcp://").rpartition(":")
    host = host.strip("[]")
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_DGRAM) as s:
        s.connect((host, int(port)))
        return s.getsockname()[0]


class Sealed:
    """Files that must not be shown: name -> bytes, with a ``repr`` that says only how many
    (a Dask dashboard or log that prints it shows ``<sealed: 3 files>``)."""

    __slots__ = ("files",)

    def __init__(self, files: dict[str, bytes]) -> None:
        self.files = files

    def __repr__(self) -> str:
        return f"<sealed: {len(self.files)} files>"

    __str__ = __repr__

    def __getstate__(self) -> dict:
        return {"files": self.files}

    def __setstate__(self, state: dict) -> None:
        self.files = state["files"]


def _write_private(folder: Path, files: dict[str, bytes]) -> None:
    for name, data in files.items():
        path = folder / name
        path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)


SECRETS = ("agent.key", "certs")          # what of a private folder is secret


def _private(folder: str | Path | None) -> Path | None:
    """``folder`` if it is an agent's private folder (a directory named PREFIX... in the
    temporary directory), else None: nothing else is ever removed."""
    if not folder:
        return None
    path = Path(folder)
    ok = path.name.startswith(PREFIX) and path.parent == Path(tempfile.gettempdir())
    return path if ok else None


def remove_secrets(folder: str | Path | None) -> None:
    """Remove the secrets (key, certificates) from an agent's private folder: the agent
    does so as it ends, also when its worker died first (it then gets SIGTERM); its task
    removes the rest once it has sent the log's last lines."""
    path = _private(folder)
    if path is not None:
        (path / SECRETS[0]).unlink(missing_ok=True)
        shutil.rmtree(path / SECRETS[1], ignore_errors=True)


def remove_private(folder: str | Path | None) -> None:
    """Remove an agent's private folder whole (if ``folder`` is one)."""
    path = _private(folder)
    if path is not None:
        shutil.rmtree(path, ignore_errors=True)


def sweep_private() -> int:
    """On a worker: remove the private folders whose worker process is gone (one SIGKILLed
    together with its agent can clean up after neither): its pid no longer there, or there
    but another process (another start time); the number removed. Any doubt (an unreadable
    owner, a folder being written) keeps the folder."""
    removed = 0
    for path in Path(tempfile.gettempdir()).glob(PREFIX + "*"):
        try:
            pid, started = (path / OWNER).read_text().split()
        except (OSError, ValueError):
            continue
        try:
            alive = _owner_id(pid).split()[1] == started
        except FileNotFoundError:
            alive = False              # no such process
        except (OSError, IndexError):
            alive = True
        if not alive:
            remove_private(path)
            removed += 1
    return removed


def remove_key(folder: str | Path | None) -> None:
    """Remove the agent's key from its private folder once it has read it (its certificates
    stay until it ends: the Zenoh session reads them as it opens)."""
    path = _private(folder)
    if path is not None:
        (path / SECRETS[0]).unlink(missing_ok=True)


def _agent_environment() -> dict[str, str]:
    """The environment an agent starts with on a worker: the worker's, less what the Dask
    nanny set for its worker process alone (``distributed.nanny.pre-spawn-environ``: e.g.
    MALLOC_TRIM_THRESHOLD_ = 65536, with which glibc returns every freed block of more than
    64 kB to the system at once, a 1.5x slower agent here; one thread for OpenMP, MKL and
    OpenBLAS; and the hash seed it fixes), so that an agent runs as it would on one host."""
    import dask
    import distributed  # noqa: F401 - registers its configuration's defaults

    dropped = {"__DASK_PARENT_PID"}
    if os.environ.get("PYTHONHASHSEED") == "6640":     # the nanny's, when none was given
        dropped.add("PYTHONHASHSEED")
    for section in ("distributed.nanny.pre-spawn-environ", "distributed.nanny.environ"):
        for k, v in (dask.config.get(section, default={}) or {}).items():
            if os.environ.get(k) == str(v):
                dropped.add(k)
    return {k: v for k, v in os.environ.items()
            if k not in dropped and not k.startswith("SEARCHTRACK_")}


def _is_set(event) -> bool:
    """Whether a stop event is set; False when the scheduler did not answer (a hiccup must
    not kill the agent: its orchestrator asks again)."""
    try:
        return bool(event.is_set())
    except Exception:                # any failure of the call
        return False


def _owner_id(pid: int | str = "self") -> str:
    """A process's pid and start time (clock ticks since boot, /proc/PID/stat field 22): a
    pid reused by another process later does not match."""
    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rpartition(")")[2].split()
    return f"{os.getpid() if pid == 'self' else pid} {fields[19]}"


def agent_task(spec: dict, sealed: Sealed) -> dict:
    """On a Dask worker: run one agent (``searchtrack agent`` with ``spec["args"]``, in a
    private folder holding ``spec["files"]`` and the ``sealed`` ones) as its own process
    until it ends or its stop event is set; report its start and stream its log on the
    run's event topic. Returns ``{"exit": code, "peak_mb": ..., "anon_mb": ...}``."""
    from distributed import Event, get_worker

    worker = get_worker()
    topic, name = spec["topic"], spec["name"]
    folder = Path(tempfile.mkdtemp(prefix=f"{PREFIX}{spec['run_id']}-{name}-"))
    proc = None
    peak = anon = 0.0
    try:
        _write_private(folder, {OWNER: _owner_id().encode(), **spec["files"],
                                **sealed.files})
        sealed.files.clear()     # the worker's copy of the secrets: only the files hold them
        log = folder / "agent.log"
        env = _agent_environment()
        env[PARENT_ENV] = str(os.getpid())       # the agent dies with this worker process
        env[PRIVATE_ENV] = str(folder)           # and removes its secrets as it ends
        with log.open("wb") as fh:
            proc = subprocess.Popen([sys.executable, "-P", "-m", "analysis.launch.cli",
                                     *spec["args"]], cwd=folder, env=env, stdout=fh,
                                    stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                    preexec_fn=die_with_parent)
        worker.log_event(topic, {"kind": "started", "name": name, "agent": spec["agent"],
                                 "pid": proc.pid, "host": socket.gethostname(),
                                 "worker": worker.address})
        stop = Event(spec["stop"])
        sent, stopping = 0, None
        text = codecs.getincrementaldecoder("utf-8")(errors="replace")   # (split characters)
        while True:
            rc = proc.poll()
            got = status_mb(proc.pid) if rc is None else None
            if got is not None:
                peak, anon = max(peak, got[0]), max(anon, got[1])
            try:
                with log.open("rb") as fh:
                    fh.seek(sent)
                    chunk = fh.read()
            except FileNotFoundError:    # (a sweep of a cluster that lost this worker)
                chunk = b""
            if chunk:
                sent += len(chunk)
                worker.log_event(topic, {"kind": "log", "name": name,
                                         "text": text.decode(chunk)})
            if rc is not None:
                return {"exit": rc, "peak_mb": peak, "anon_mb": anon}
            if stopping is None and _is_set(stop):
                proc.send_signal(signal.SIGTERM)
                stopping = time.monotonic()
            elif stopping is not None and time.monotonic() - stopping > 5.0:
                proc.kill()
            try:          # woken at once when the agent ends (its exit is then reported)
                proc.wait(0.5 if stopping is None else 0.1)
            except subprocess.TimeoutExpired:
                pass
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()
        remove_private(folder)


class ClusterError(RuntimeError):
    """The Dask cluster failed the run: its scheduler gone or silent, no worker free."""


class RemoteAgent:
    """An agent process on a Dask worker, as the orchestrator sees it: ``pid`` (on its host,
    once the task reported it), ``host``, ``worker``, ``returncode``; ``poll``, ``wait``,
    ``kill``, ``send_signal`` as a local ``Popen``'s. An agent given up without its task's
    result (its worker lost, its task failed or never started, ``kill``) is always told to
    stop too, so that a task still running somewhere ends its process."""

    def __init__(self, pool: DaskAgents, name: str, worker: str, future, stop: str) -> None:
        self.pool, self.name, self.worker = pool, name, worker
        self.future, self.stop = future, stop
        self.pid: int | None = None
        self.host: str | None = None
        self.returncode: int | None = None
        self.lost = False           # its worker left the cluster
        self.error: str | None = None     # why its task failed, if it did
        self.peak_mb = self.anon_mb = None
        self.sealed = None          # its secrets' future, until the task has them
        self.submitted = time.monotonic()

    def _give_up(self, code: int, error: str | None = None, lost: bool = False) -> None:
        self.returncode, self.error, self.lost = code, error, lost
        self.pool.stop(self.stop)
        try:
            self.future.cancel()
        except Exception:            # a client already closed: nothing left to cancel
            pass
        self.sealed = None

    def poll(self) -> int | None:
        if self.returncode is not None:
            return self.returncode
        if self.future.done():
            try:
                result = self.future.result()
                self.returncode = result["exit"]
                self.peak_mb, self.anon_mb = result["peak_mb"], result["anon_mb"]
            except Exception as exc:  # the task failed: a crash, its worker left
                why = f"{type(exc).__name__}: {exc}"     # (KilledWorker), or the cluster
                if self.pool.client.status != "running" or "scheduler-connection-lost" in why:
                    self.pool.failure = (f"the Dask scheduler at {self.pool.address} is gone "
                                         f"(agent {self.name}'s task: {why.splitlines()[0]})")
                    self._give_up(1, why)
                    return self.returncode
                gone = self.pool.workers(fresh=True)
                self._give_up(1, why, lost=gone is not None and self.worker not in gone)
                if self.lost:
                    self.returncode = WORKER_LOST
        else:
            live = self.pool.workers()
            if live is not None and self.worker not in live:   # None: not known just now
                self._give_up(WORKER_LOST, lost=True)
            elif self.pid is None and time.monotonic() - self.submitted > START_TIMEOUT:
                self._give_up(1, f"not started within {START_TIMEOUT:g} s (its worker's "
                                 f"threads busy with other tasks?)")
        return self.returncode

    def send_signal(self, _sig: int) -> None:
        if self.poll() is None:
            self.pool.stop(self.stop)

    def kill(self) -> None:
        """Give the agent up now: its task SIGTERMs it, and SIGKILLs it 5 s later."""
        if self.poll() is None:
            self._give_up(WORKER_LOST if self.lost else -int(signal.SIGKILL))

    terminate = send_signal

    def wait(self, timeout: float | None = None) -> int:
        """Wait for the task to end (``timeout`` s: TimeoutExpired as ``Popen.wait``; none:
        20 s, then the agent is given up, so that a scheduler gone silent cannot hold the
        run's end)."""
        limit = 20.0 if timeout is None else timeout
        deadline = time.monotonic() + limit
        while self.poll() is None:
            if time.monotonic() > deadline:
                if timeout is not None:
                    raise subprocess.TimeoutExpired(self.name, timeout)
                self.kill()
                break
            time.sleep(0.05)
        return self.returncode

    def where(self) -> dict:
        return {"pid": self.pid, "host": self.host, "worker": self.worker}


class DaskAgents:
    """The run's agents on the Dask cluster at ``address`` (tcp://HOST:PORT): ``spawn`` one
    on the next worker; ``events()`` the reports that arrived; ``close`` when the run ends.
    Every call to the scheduler has a time limit (RPC_TIMEOUT), so that a scheduler gone
    silent fails the run rather than hanging it."""

    def __init__(self, address: str, run_id: str, agents: int, logs: Path) -> None:
        from distributed import Client

        self.address = address
        self._closed = False
        self.by_name: dict[str, RemoteAgent] = {}
        self.failure: str | None = None     # why the cluster failed the run, once it did
        try:
            self.client = Client(address, timeout=CONNECT_TIMEOUT)
        except (OSError, TimeoutError) as exc:
            raise ConfigError(f"--executor: no Dask scheduler answered at {address} within "
                              f"{CONNECT_TIMEOUT:g} s ({exc})") from None
        self.run_id, self.logs = run_id, logs
        self.topic = f"searchtrack-{run_id}"
        self._lock = threading.Lock()
        self._events: list[dict] = []
        self._next = 0
        self._indirect: set[str] = set()     # workers this host cannot scatter to directly
        try:
            self.client.subscribe_topic(self.topic, self._on_event)
            self._live_checked, self._live = time.monotonic(), set(self._workers_now())
            threads = self._threads()
            if not threads:
                raise ConfigError(f"--executor: the Dask cluster at {address} has no workers: "
                                  f"start some (dask worker {address})")
            if sum(threads.values()) < agents:
                raise ConfigError(
                    f"--executor: the Dask cluster at {address} has {sum(threads.values())} "
                    f"threads on {len(threads)} workers; each agent holds one for the whole "
                    f"run, so a team of {agents} needs {agents}: start the workers with "
                    f"--nthreads {-(-agents // len(threads))}, or more workers")
            self._check_versions()
            self.client.run(sweep_private)     # what agents SIGKILLed with their worker left
        except BaseException:
            self.client.close()
            raise

    def _on_event(self, event) -> None:
        _, msg = event
        with self._lock:
            self._events.append(msg)

    def _rpc(self, method, **kwargs):
        """A scheduler call that fails (OSError, TimeoutError) rather than waits forever."""
        return self.client.sync(method, callback_timeout=RPC_TIMEOUT, **kwargs)

    def _workers_now(self) -> list[str]:
        return sorted(self._rpc(self.client.scheduler.identity, n_workers=-1)["workers"])

    def _threads(self) -> dict[str, int]:
        return dict(self.client.nthreads())

    def _check_versions(self) -> None:
        """Every worker runs this searchtrack, from the same commit where both know theirs."""
        from analysis.launch.provenance import versions

        here = versions()
        try:
            there = self.client.run(versions)
        except Exception as exc:     # e.g. a worker without searchtrack cannot unpickle it
            raise ConfigError(f"--executor: a worker of {self.address} could not run "
                              f"searchtrack's code ({type(exc).__name__}: {exc}); install "
                              f"searchtrack {here['searchtrack']} on every worker") from None
        wrong = {w: v for w, v in there.items() if v["searchtrack"] != here["searchtrack"] or (
            v["git_commit"] and here["git_commit"]
            and v["git_commit"].removesuffix("+dirty")
            != here["git_commit"].removesuffix("+dirty"))}
        if wrong:
            raise ConfigError(
                f"--executor: the workers must run searchtrack {here['searchtrack']} "
                f"(commit {here['git_commit']}), as here; " + ", ".join(
                    f"{w} has {v['searchtrack']} (commit {v['git_commit']})"
                    for w, v in sorted(wrong.items())))

    def workers(self, fresh: bool = False) -> set[str] | None:
        """The workers in the cluster now (asked of the scheduler at most every 0.5 s, or
        now if ``fresh``); None when the scheduler did not answer just now, so that no agent
        is declared lost for a failed question."""
        now = time.monotonic()
        if fresh or now - self._live_checked > 0.5:
            self._live_checked = now
            try:
                self._live = set(self._workers_now())
            except Exception:        # any failure of the call: not known just now
                self._live = None
        return self._live

    def stop(self, name: str) -> None:
        """Set an agent's stop event (its task ends its process); a best effort: a scheduler
        that does not answer cannot pass it on anyway."""
        try:
            self._rpc(self.client.scheduler.event_set, name=name)
        except Exception:            # (see above)
            pass

    def _pick(self) -> str:
        try:
            threads = self._threads()
        except Exception as exc:
            raise ClusterError(f"the Dask scheduler at {self.address} does not answer "
                               f"({type(exc).__name__}: {exc})") from None
        live = self.workers(fresh=True) or set()
        busy = {w: 0 for w in sorted(threads) if w in live}
        for agent in self.by_name.values():
            if agent.poll() is None and agent.worker in busy:
                busy[agent.worker] += 1
        order = list(busy)
        for i in range(len(order)):
            w = order[(self._next + i) % len(order)]
            if busy[w] < threads[w]:
                self._next = (self._next + i + 1) % len(order)
                return w
        raise ClusterError(f"no worker of the Dask cluster at {self.address} has a thread "
                           f"free for another agent (workers: {', '.join(order) or 'none'})")

    def spawn(self, name: str, agent: int, args: list[str], files: dict[str, bytes],
              secret: dict[str, bytes]) -> RemoteAgent:
        """Start agent ``agent`` (``name`` its log's) on the next worker with a free thread:
        ``args`` its ``searchtrack agent`` arguments (paths relative to its private folder),
        ``files`` written there, ``secret`` too but sealed (see the module's docstring).
        ClusterError if the cluster cannot take it."""
        worker = self._pick()
        try:
            sealed = None
            if worker not in self._indirect:
                try:      # straight to the worker: the scheduler never holds the bytes
                    sealed = self.client.scatter(Sealed(secret), workers=[worker],
                                                 direct=True, hash=False, timeout=5)
                except (OSError, TimeoutError):   # not reachable from here: through the
                    self._indirect.add(worker)    # scheduler, which does not log it
            if sealed is None:
                sealed = self.client.scatter(Sealed(secret), workers=[worker], direct=False,
                                             hash=False, timeout=RPC_TIMEOUT)
            stop_name = f"{self.topic}-stop-{name}-{uuid.uuid4().hex[:8]}"
            spec = {"run_id": self.run_id, "topic": self.topic, "name": name,
                    "agent": agent, "args": args, "files": files, "stop": stop_name}
            future = self.client.submit(agent_task, spec, sealed, workers=[worker],
                                        allow_other_workers=False, pure=False, retries=0,
                                        key=f"searchtrack-{name}-{uuid.uuid4().hex[:8]}")
        except (OSError, TimeoutError) as exc:
            raise ClusterError(f"the Dask cluster at {self.address} did not take agent "
                               f"{agent} ({type(exc).__name__}: {exc})") from None
        handle = RemoteAgent(self, name, worker, future, stop_name)
        handle.sealed = sealed       # released once the task has read it (it started)
        self.by_name[name] = handle
        return handle

    def events(self) -> list[dict]:
        """The reports that arrived since the last call: each agent's start (its pid, host
        and worker, set on its handle) and its log's new text (written to ``logs/``)."""
        with self._lock:
            got, self._events = self._events, []
        for msg in got:
            handle = self.by_name.get(msg.get("name"))
            if msg["kind"] == "started" and handle is not None:
                handle.pid, handle.host = msg["pid"], msg["host"]
                handle.sealed = None         # the task has written the files: let it go
            elif msg["kind"] == "log":
                with (self.logs / f"{msg['name']}.log").open("a") as fh:
                    fh.write(msg["text"])
        return got

    def close(self, limit: float = 10.0) -> None:
        """Stop every agent still running (their events), wait for their tasks (``limit`` s
        in all), write the last of their logs and leave the cluster; at most about
        ``limit`` + 2 RPC_TIMEOUT s however the scheduler behaves; once."""
        if self._closed:
            return
        self._closed = True
        handles = list(self.by_name.values())
        for h in handles:
            h.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + limit
        for h in handles:
            try:
                h.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                h.kill()
        time.sleep(0.2)           # the tasks' last log events
        self.events()
        closer = threading.Thread(target=self.client.close, kwargs={"timeout": RPC_TIMEOUT},
                                  daemon=True)
        closer.start()
        closer.join(2 * RPC_TIMEOUT)
