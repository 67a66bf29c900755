"""What every benchmark result records about where it came from: the package versions, the
git commit of this checkout, the machine. A number without these cannot be compared."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

from ..cpu import cpu_info

_PACKAGES = ("donkey-l2d", "donkeycar", "torch", "numpy", "gymnasium", "opencv-python-headless",
             "paho-mqtt")


def _version(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def git_commit(where: Path | None = None) -> dict:
    """The commit of the checkout this package runs from (None outside a git checkout), and
    whether tracked files differ from it."""
    where = where or Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=where, capture_output=True,
                              text=True, timeout=10)
        if head.returncode != 0:
            return {"commit": None, "dirty": None}
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=where, capture_output=True, text=True, timeout=10)
        return {"commit": head.stdout.strip(), "dirty": bool(dirty.stdout.strip())}
    except (OSError, subprocess.TimeoutExpired):
        return {"commit": None, "dirty": None}


def short_commit(run: dict) -> str | None:
    """A run JSON's commit as reports print it: git's 7-character short form, the same in
    REPORT.md and COMPARE.md."""
    commit = ((run.get("meta") or {}).get("git") or {}).get("commit")
    return commit[:7] if commit else None


@dataclass(frozen=True)
class RunOrigin:
    """Where one suite run came from, as REPORT.md and COMPARE.md print it."""

    look: str  #: a run without the "look" key predates the room look, so it was the clean one
    agent: str  #: a Task 3 driver too
    commit: str | None
    machine: str | None


def run_origins(folder: Path) -> Iterator[RunOrigin | None]:
    """One per run JSON under ``folder/task*/runs``, None for a file that cannot be read."""
    for p in sorted(folder.glob("task*/runs/*.json")):
        try:
            run = json.loads(p.read_text())
            m = (run.get("meta") or {}).get("machine") or {}
            yield RunOrigin(look=run.get("look", "clean"),
                            agent=run.get("agent") or run.get("driver") or "?",
                            commit=short_commit(run),
                            machine=f"{m.get('cpus')} CPUs, {m.get('platform', '')}" if m
                            else None)
        except (OSError, ValueError, AttributeError):
            yield None


def run_meta() -> dict:
    return {"versions": {p: _version(p) for p in _PACKAGES} | {"python": platform.python_version()},
            "git": git_commit(),
            "machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                        "omp_num_threads": os.environ.get("OMP_NUM_THREADS")},
            "cpu": cpu_info(),
            "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S%z")}


def write_json(path: Path, obj: dict) -> Path:
    """Write beside, then rename: an interrupted suite never leaves half a result behind (a
    half-written file would read as a finished run on resume)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(json.dumps(obj, indent=2))
    os.replace(tmp, path)
    return path
