"""The results folders as the comparison reads them: ``--looks`` parsed, each folder's tables
through the suites' own ``aggregate`` (run in a scratch folder, so the results folders, one of
which a running benchmark may be filling, are only read), where its runs came from (sim look,
commits), the seeds a finished cell has, and its Task 1 run JSONs."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path
from types import ModuleType

from .. import task1
from ..meta import run_origins
from .common import REAL


def parse_looks(spec: str) -> dict[str, Path]:
    """``label=folder,...`` -> {label: folder}; a bad spec is one error naming ``--looks``
    (the CLI turns it into one line and exit 2, before anything is read)."""
    folders: dict[str, Path] = {}
    for item in (s.strip() for s in str(spec).split(",")):
        label, eq, folder = (p.strip() for p in item.partition("="))
        if not eq or not label or not folder:
            raise ValueError(f"--looks {spec!r}: give label=folder pairs, comma-separated "
                             f"(e.g. room=results/room,clean=results); got {item!r}")
        if label in folders or label == REAL:
            raise ValueError(f"--looks {spec!r}: label {label!r} is used twice or reserved")
        if not Path(folder).is_dir():
            raise ValueError(f"--looks {spec!r}: {folder} (for {label}) is not a folder")
        folders[label] = Path(folder)
    return folders


def read_summary(folder: Path, suite: ModuleType) -> tuple[dict | None, str | None]:
    """The suite's aggregate of the folder's run JSONs as they are now, computed in a scratch
    folder (``aggregate`` also writes its JSON and figures); without run JSONs, the folder's
    own aggregate file; neither: None. An unreadable file is a note, not a traceback."""
    runs = folder / suite.TASK / "runs"
    try:
        if runs.is_dir() and any(runs.glob("*.json")):
            with tempfile.TemporaryDirectory(prefix="l2d-compare-") as tmp:
                (Path(tmp) / suite.TASK).mkdir()
                (Path(tmp) / suite.TASK / "runs").symlink_to(runs.resolve())
                return suite.aggregate(tmp), None
        path = folder / suite.TASK / f"{suite.TASK}.json"
        return (json.loads(path.read_text()) if path.is_file() else None), None
    except (OSError, ValueError, KeyError, TypeError, IndexError) as e:
        return None, f"{suite.TASK}: unreadable ({type(e).__name__}: {e})"


def provenance(folder: Path) -> tuple[dict[str, int], dict[str, list[str]]]:
    """Runs per sim look (a run without the "look" key is from before the room look existed,
    so it was the clean look) and, per agent (a Task 3 driver too), the commits its runs were
    made at: a look's column can mix code versions (an agent rerun after a change)."""
    looks: dict[str, int] = {}
    commits: dict[str, set[str]] = {}
    for o in run_origins(folder):
        look = "unreadable" if o is None else o.look
        looks[look] = looks.get(look, 0) + 1
        if o is not None:
            commits.setdefault(o.agent, set()).add(o.commit or "unknown")
    return looks, {a: sorted(c) for a, c in sorted(commits.items())}


def expected_seeds(t1s: dict[str, dict | None]) -> dict[str, list[int]]:
    """Per agent, every seed any folder ran on any track: what a finished cell has."""
    seeds: dict[str, set[int]] = {}
    for summary in t1s.values():
        for c in (summary or {}).get("table", []):
            seeds.setdefault(c["agent"], set()).update(c["seeds"])
    return {a: sorted(s) for a, s in seeds.items()}


def task1_runs(folder: Path) -> list[dict]:
    """The folder's Task 1 run JSONs (an unreadable one is skipped: the tables note it)."""
    runs = []
    for p in sorted((folder / task1.TASK / "runs").glob("*.json")):
        try:
            runs.append(json.loads(p.read_text()))
        except (OSError, ValueError):
            continue
    return runs
