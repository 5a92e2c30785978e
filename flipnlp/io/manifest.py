"""The one manifest writer: every directory flipnlp writes (a run, a sweep, a closed-loop study) describes itself.

A manifest records the flipnlp version, the git commit when the package lives in a git checkout, the command
that made the directory (given by the caller: the library never reads ``sys.argv``), the UTC time, the platform
and the versions of Python, CasADi, numpy, scipy and torch, followed by what the directory's kind adds (a run:
its case and files; a batch: the hash of what it is and its number of jobs).
"""

from __future__ import annotations

import datetime
import platform
import subprocess
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from flipnlp import __version__
from flipnlp.files import write_json


def _git_commit() -> str | None:
    here = Path(__file__).resolve().parent
    try:
        done = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


def _versions() -> dict:
    out = {"python": platform.python_version()}
    for package in ("casadi", "numpy", "scipy", "torch"):
        try:
            out[package] = version(package)
        except PackageNotFoundError:
            out[package] = None
    return out


def write_manifest(path: Path, command: list[str] | None, **fields) -> Path:
    """Write the manifest ``path`` (atomically): provenance, ``command`` (``None``: not recorded), then ``fields``."""
    manifest = {
        "flipnlp": __version__,
        "git_commit": _git_commit(),
        "command": None if command is None else list(command),
        "created_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "platform": platform.platform(),
        "versions": _versions(),
        **fields,
    }
    return write_json(path, manifest)
