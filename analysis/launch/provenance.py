"""What a result was made with: the package's version, the git commit of its source (when it
runs from a checkout), and the versions of Python and the libraries a run's numbers depend on.
``summary.json`` and ``study.json`` record it (``versions``); ``searchtrack --version`` prints
it."""

from __future__ import annotations

import functools
import platform
import subprocess
from importlib import metadata
from pathlib import Path

__all__ = ["package_version", "versions"]

_LIBRARIES = ("numpy", "scipy", "eclipse-zenoh", "msgpack", "numba", "cryptography")


def package_version() -> str:
    """searchtrack's version (from its installed metadata; "unknown" if not installed)."""
    try:
        return metadata.version("searchtrack")
    except metadata.PackageNotFoundError:
        return "unknown"


def _git_commit() -> str | None:
    """The commit of the source tree this code runs from, with ``+dirty`` if it has
    uncommitted changes; None outside a git checkout."""
    root = Path(__file__).resolve().parents[2]
    try:
        commit = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"],
                                capture_output=True, text=True, timeout=5)
        if commit.returncode != 0:
            return None
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain",
                                "--untracked-files=no"], capture_output=True, text=True,
                               timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return commit.stdout.strip() + ("+dirty" if dirty else "")


@functools.cache
def versions() -> dict:
    """{"searchtrack", "git_commit", "python", and each library's version}."""
    out = {"searchtrack": package_version(), "git_commit": _git_commit(),
           "python": platform.python_version()}
    for lib in _LIBRARIES:
        try:
            out[lib] = metadata.version(lib)
        except metadata.PackageNotFoundError:
            out[lib] = None
    return out
