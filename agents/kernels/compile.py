"""Calling and compiling the kernels: the arrays they take, the compilation groups a team's
processes share out under file locks, and the removal of cached kernels their sources no
longer match."""

from __future__ import annotations

import contextlib
import hashlib
import os
import tempfile

import numpy as np

from agents.kernels.bound import horizon_bound, horizon_bound_range
from agents.kernels.estimator import DrawArrays, PriorArrays, SensorArrays, horizon_entropy
from agents.kernels.filter import cell_likelihood_box, entropy, predict, predict_road
from agents.kernels.kinematics import nearest_max_cell, track
from agents.kernels.prior import build_prior, max_box_sum
from agents.kernels.reach import horizon_reach, reach_weights

__all__ = ["as_input", "clear_stale_caches", "cold_groups", "warm_up"]

_PACKAGE = os.path.dirname(os.path.abspath(__file__))


# --- calling the kernels ------------------------------------------------------------------------

def as_input(a) -> np.ndarray:
    """``a`` as the kernels take arrays: float64, C-contiguous and writeable (a read-only
    or strided array would compile, and run, a specialisation of its own)."""
    a = np.asarray(a)
    if a.dtype == np.float64 and a.flags.c_contiguous and a.flags.writeable:
        return a
    return np.array(a, dtype=np.float64, order="C")


# --- compilation ---------------------------------------------------------------------------------

# Compilation groups of about equal cost (about 10 s each on the development machine,
# cold), of the kernels an agent uses: processes that start together compile different
# groups and wait for each other's. The first is the estimator (estimator.py with
# branches.py), the second the filter, kinematics, prior, bound and reach modules' kernels.
# (predict_update_entropy, for GridFilter.step, compiles on first use.) The second group ends
# with the kernels that share the filter's helpers (_predict_box, _row_pass, ...) with the
# estimator: by then the process compiling the first group has put those helpers in the
# cache, and they load instead of compiling twice.
_GROUPS = (("horizon_entropy",),
           ("track", "nearest_max_cell", "max_box_sum", "horizon_bound", "horizon_bound_range",
            "horizon_reach", "reach_weights", "cell_likelihood_box", "entropy", "build_prior",
            "predict", "predict_road"))


def _lock_path(group: int) -> str:
    tag = hashlib.sha1(_PACKAGE.encode()).hexdigest()[:12]
    return os.path.join(tempfile.gettempdir(), f"searchtrack-kernels-{tag}-{group}.lock")


def warm_up(first: int = 0, skip: frozenset[str] | set[str] = frozenset()) -> None:
    """Compile (or load from the cache) every kernel but those named in ``skip`` (kernels
    this process will not call; a skipped kernel still loads, or compiles, on its first
    call) with the argument types the project uses, on tiny inputs, group by group from
    group ``first``. A group not yet in the cache is compiled under a file lock, so processes
    that start together (a team's agents) with different ``first`` compile different groups
    in parallel and load the others' from the cache instead of compiling everything twice;
    a group the cache holds (its stamp, :func:`_warm_stamp`, names today's sources) is
    loaded without the lock, by every process at once."""
    try:
        import fcntl
    except ImportError:      # no POSIX locks: compile in this process
        fcntl = None
    n = len(_GROUPS)
    for g in [(first + i) % n for i in range(n)]:
        names = [name for name in _GROUPS[g] if name not in skip]
        if not names:
            continue
        stamp = _warm_stamp(g)
        if _stamped(stamp, skip):
            _warm_group(g, names)
            continue
        try:
            fh = open(_lock_path(g), "a") if fcntl is not None else None
        except OSError:          # e.g. another user's lock file: compile without the lock
            fh = None
        if fh is None:
            _warm_group(g, names)
            continue
        with fh:
            fcntl.flock(fh, fcntl.LOCK_EX)
            try:
                _warm_group(g, names)
            finally:
                fcntl.flock(fh, fcntl.LOCK_UN)
        _stamp(stamp, [name for name in _GROUPS[g] if name not in names])


def cold_groups(skip: frozenset[str] | set[str] = frozenset()) -> list[int]:
    """The compilation groups :func:`warm_up` would compile rather than load: those holding a
    kernel not in ``skip`` whose stamp in the cache does not name today's sources (the first
    run on a machine, or after the kernels' code changed) or says a warm-up left out a kernel
    not in ``skip``."""
    return [g for g, names in enumerate(_GROUPS)
            if any(n not in skip for n in names) and not _stamped(_warm_stamp(g), skip)]


def _warm_stamp(group: int) -> str:
    """The file beside the cache that says group ``group`` is in it: it holds the digest of
    the package's sources and Numba's version it was compiled from."""
    return os.path.join(predict.stats.cache_path, f"kernels-warm-{group}")


def _stamp_text(left_out=()) -> str:
    """A stamp's text; ``left_out``: kernels of the group a warm-up skipped (not cached)."""
    import numba

    text = f"{_digest()} numba {numba.__version__}"
    return f"{text} without {' '.join(sorted(left_out))}" if left_out else text


def _stamped(stamp: str, skip=frozenset()) -> bool:
    """Does ``stamp`` name today's sources, and every kernel of its group as cached but
    some of those in ``skip`` (kernels a warm-up that skipped them left out)?"""
    try:
        with open(stamp) as f:
            text = f.read()
    except OSError:
        return False
    full = _stamp_text()
    head, without, left_out = text.partition(" without ")
    return text == full or (head == full and bool(without) and set(left_out.split()) <= set(skip))


def _stamp(stamp: str, left_out=()) -> None:
    """Write ``stamp`` (atomically; best effort: an unwritable cache gets none)."""
    tmp = f"{stamp}.{os.getpid()}"
    try:
        with open(tmp, "w") as f:
            f.write(_stamp_text(left_out))
        os.replace(tmp, stamp)
    except OSError:
        with contextlib.suppress(OSError):
            os.remove(tmp)


def _warm_group(group: int, names: list[str]) -> None:
    """Call the kernels ``names`` of one group with the argument types of real use (inputs
    built with NumPy, so that a group compiles only its own kernels)."""
    p = np.full((6, 6), 1.0 / 36.0)
    w = np.array([0.25, 0.5, 0.25])
    xs = np.arange(6) + 0.5
    sq = np.array([[4.0, 4.0], [1.0, 4.0], [1.0, 1.0], [4.0, 1.0]])
    poses = np.zeros((2, 2, 3)) + 3.0
    corners = np.broadcast_to(sq, (2, 2, 4, 2)).copy()
    commons = np.stack([p, p])
    whole = np.array([(p * np.log(p)).sum()] * 2)
    tables = np.zeros((2, 7, 7))
    tables[:, 1:, 1:] = (p * np.log(p)).cumsum(0).cumsum(1)
    mass = np.zeros((2, 7, 7))
    mass[:, 1:, 1:] = p.cumsum(0).cumsum(1)
    free = np.zeros((0, 0))
    one = np.ones(1)
    calls = {
        "predict": lambda: predict(p, w),
        "predict_road": lambda: predict_road(p, w, p, p),
        "entropy": lambda: entropy(p, 0.0),
        "cell_likelihood_box": lambda: cell_likelihood_box(
            0, 0.1, 0.05, 100.0, True, 0.3, np.array([2.0, 2.0, 0.0]), sq, xs, xs, 1.0, 2),
        "track": lambda: track(np.array([3.0, 3.0, 0.0]), np.zeros((2, 2)), 1.0, 1.0, 0.2,
                               9.81, 2.0, 0.7),
        "nearest_max_cell": lambda: nearest_max_cell(p, 1.0, 1.0, xs, xs, 1e-9),
        "build_prior": lambda: build_prior(p, w, free, free, 2),
        "max_box_sum": lambda: max_box_sum(mass[0], 2, 2),
        "horizon_bound": lambda: horizon_bound(
            commons, xs, xs, 0.0, 0.0, 1.0, poses, corners, corners[:1], 0, 0.1, 0.05, 100.0,
            np.array([1.0, 0.5]), 16, 0.1),
        "horizon_bound_range": lambda: horizon_bound_range(
            commons, xs, xs, 0.0, 0.0, 1.0, poses, corners, corners[:1], 0.1, 5.0, 100.0,
            4.0, 9.0),
        "horizon_reach": lambda: horizon_reach(
            p, p, 0.0, 0.0, 1.0, 0.0, 0.0, 6.0, 6.0, poses, corners, 0.1, 20.0, 0.2, 2.0,
            30.0, 1.0, np.zeros((1, 2))),
        "reach_weights": lambda: reach_weights(np.ascontiguousarray(poses[:, -1]), xs, xs,
                                               20.0, 2.0, 30.0),
        "horizon_entropy": lambda: horizon_entropy(
            PriorArrays(commons, whole, tables, xs, xs, 0.0, 0.0, 1.0, 0.0, w, free, free,
                        0.0, 0.0, 6.0, 6.0, 0.5),
            SensorArrays(np.zeros(1, np.int64), one * 0.1, one * 0.05, one * 100.0,
                         np.ones(1, np.bool_)),
            poses[None], corners[None],
            DrawArrays(np.full((2, 1), 0.5), np.full((2, 2, 1, 1), 0.5),
                       np.zeros((2, 2, 1, 1)), np.zeros((2, 2, 1, 2)), np.full((2, 1, 2), 0.5)),
            np.ones(2, np.int64), (1, np.ones(2, np.int64))),
    }
    for name in names:
        calls[name]()


# --- the cache ---------------------------------------------------------------------------------

_STAMP = "kernels-sources.sha256"


_DIGEST: list[str] = []     # today's, once computed


def _digest() -> str:
    """:func:`_sources_digest`, computed once per process."""
    if not _DIGEST:
        _DIGEST.append(_sources_digest())
    return _DIGEST[0]


def _sources_digest() -> str:
    """sha256 of this package's sources (every ``*.py``, by name)."""
    h = hashlib.sha256()
    for name in sorted(os.listdir(_PACKAGE)):
        if name.endswith(".py"):
            with open(os.path.join(_PACKAGE, name), "rb") as f:
                h.update(name.encode() + b"\0" + f.read())
    return h.hexdigest()


def clear_stale_caches(cache_dir: str | None = None, digest: str | None = None) -> bool:
    """Remove this package's cached kernels from ``cache_dir`` (Numba's, by default) if they
    were made from other sources than ``digest`` (today's, by default); return whether it
    did. Numba checks a cached kernel against its own source file only, so a change to a
    helper in another module (``numerics._log``, ``filter._predict_box``) would leave the
    cached kernels that inline or call it stale; the digest of all the package's sources,
    kept beside the cache, catches that. Best effort: an unwritable cache is left as it is."""
    cache_dir = cache_dir if cache_dir is not None else predict.stats.cache_path
    digest = digest if digest is not None else _digest()
    stamp = os.path.join(cache_dir, _STAMP)
    try:
        with open(stamp) as f:
            if f.read() == digest:
                return False
    except OSError:
        pass
    modules = {name[:-3] for name in os.listdir(_PACKAGE) if name.endswith(".py")}
    try:
        for name in os.listdir(cache_dir):
            # a kernel's cache files are <module>.<function>-<line>.py<version>.nb[ic]
            if name.endswith((".nbi", ".nbc")) and name.split(".", 1)[0] in modules:
                with contextlib.suppress(FileNotFoundError):   # another process's removal
                    os.remove(os.path.join(cache_dir, name))
        tmp = f"{stamp}.{os.getpid()}"
        with open(tmp, "w") as f:
            f.write(digest)
        os.replace(tmp, stamp)
    except OSError:
        return False
    return True
