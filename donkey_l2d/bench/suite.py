"""What the benchmark suites (Tasks 1-3) share: one result file per run, so an interrupted
suite resumes where it stopped and two processes can share a suite (each claims a run before
starting it), the grid of agents x tracks x seeds the user asked for, and the runs as
:class:`Run` jobs that this process or a Ray cluster (``--ray``, :mod:`.ray_suite`) executes."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from .meta import write_json

L2D_TRACKS = ("1", "2", "3")

Log = Callable[[str], object]
#: one run's work: ``job(work root, label, progress bars, log)`` -> its result JSON. What it
#: makes goes under the work root, so a Ray worker runs it in a temporary folder of its own
Job = Callable[[Path, str, bool, Log], dict]
#: without Ray, ``--ray`` says how to get it
RAY_MISSING = ("--ray needs Ray, which is not installed here: pip install 'donkey-l2d[ray]' "
               "(in a clone: pip install '.[ray]')")


@dataclass(frozen=True)
class RunKey:
    agent: str
    track: str
    seed: int

    @property
    def name(self) -> str:
        return f"{self.agent}-track{track_label(self.track)}-seed{self.seed}"


def track_label(track: str) -> str:
    """A track in file names and titles: an L2D track by its number, a twin file
    (``file:PATH``) by its file's stem."""
    from ..sim.twin_track import PREFIX

    return Path(track[len(PREFIX):]).stem if track.startswith(PREFIX) else track


def parse_list(text: str, what: str) -> list[str]:
    items = [t.strip() for t in str(text).split(",") if t.strip()]
    if not items:
        raise ValueError(f"--{what}: give at least one, comma-separated")
    return items


def check_tracks(tracks: list[str], files: bool = False) -> list[str]:
    """The L2D tracks; with ``files``, twin files too (``file:PATH``, checked by loading them,
    kept with absolute paths so that a run's JSON still names its track from anywhere)."""
    from ..sim.tracks import TrackError, load_track
    from ..sim.twin_track import PREFIX

    out = []
    for track in tracks:
        if files and track.startswith(PREFIX):
            try:
                load_track(track)
            except TrackError as e:
                raise ValueError(str(e)) from None
            track = PREFIX + str(Path(track[len(PREFIX):]).expanduser().resolve())
        elif track not in L2D_TRACKS:
            raise ValueError(f"unknown track {track!r}; the L2D tracks are "
                             f"{', '.join(L2D_TRACKS)}"
                             + (", or a twin file: file:PATH" if files else ""))
        out.append(track)
    return out


def grid(agents: list[str], tracks: list[str], seeds: int, first_seed: int = 0
         ) -> Iterator[RunKey]:
    if seeds < 1:
        raise ValueError("--seeds must be >= 1")
    for agent in agents:
        for track in tracks:
            for seed in range(first_seed, first_seed + seeds):
                yield RunKey(agent, track, seed)


class Claim:
    """An exclusive claim on one run (a lock file holding the pid). A claim whose process is
    gone (a crash, a kill -9) is taken over; a live one means another process runs it."""

    def __init__(self, result: Path) -> None:
        self.path = result.with_name(result.name + ".lock")
        self.held = False

    def acquire(self) -> bool:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        for _ in range(2):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
            except FileExistsError:
                if pid_alive(self._owner()):
                    return False
                self.path.unlink(missing_ok=True)  # stale: its process died
                continue
            with os.fdopen(fd, "w") as f:
                f.write(str(os.getpid()))
            self.held = True
            return True
        return False

    def _owner(self) -> int | None:
        try:
            return int(self.path.read_text().strip() or 0) or None
        except (OSError, ValueError):
            return None

    def release(self) -> None:
        if self.held:
            self.path.unlink(missing_ok=True)
            self.held = False

    def __enter__(self) -> Claim:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def claim(label: str, path: Path, log: Log) -> Claim | None:
    """The held claim on a run that is still to do; None, said in the log, when it is done or
    another process holds it."""
    if path.exists():
        log(f"{label}: done earlier ({path})")
        return None
    held = Claim(path)
    if not held.acquire():
        log(f"{label}: another process is running it, skipped")
        return None
    return held


def pending(runs: list[tuple[str, Path]], log: Log) -> Iterator[tuple[str, Path]]:
    """For each ``(name, result file)``: skip it when done, or when another process holds its
    claim; else yield ``("[i/n] name", result file)`` while holding the claim (released when
    the caller asks for the next one, or stops)."""
    for i, (name, path) in enumerate(runs, 1):
        label = f"[{i}/{len(runs)}] {name}"
        held = claim(label, path, log)
        if held is not None:
            with held:
                yield label, path


@dataclass(frozen=True)
class Run:
    """One run of a suite as both engines execute it. ``needs``: the paths under the work root
    it starts from (Task 1's outputs for Tasks 2 and 3), which a Ray worker gets from the
    driver; ``keeps``: the paths it makes that the driver must hold afterwards (what later
    tasks start from, the final weights); ``line``: its one-line report from its result."""

    name: str
    result: Path
    job: Job
    line: Callable[[dict], str]
    needs: tuple[str, ...] = ()
    keeps: tuple[str, ...] = ()


@dataclass(frozen=True)
class RayOptions:
    """``--ray [ADDRESS]`` and its resources; ``keep_artifacts``: a folder every worker can
    write (shared storage), laid out as ``--work``, for the run folders a worker would drop."""

    address: str | None = None  #: None: a local Ray started for the suite
    cpus_per_run: float = 2
    gpus_per_run: float = 0
    keep_artifacts: Path | None = None


def run_suite(runs: list[Run], work: Path, progress: bool, log: Log,
              ray: RayOptions | None = None) -> list[str]:
    """Every run not done yet: here, one after another (a failure stops the suite), or as Ray
    tasks (a failure after its retry is reported and the suite goes on). The names of the runs
    that failed."""
    if ray is not None:
        return _ray_engine()(runs, work, progress, log, ray)
    by_path = {r.result: r for r in runs}
    for label, path in pending([(r.name, r.result) for r in runs], log):
        run = by_path[path]
        result = run.job(work, label, progress, log)
        write_json(path, result)
        log(f"{label}: {run.line(result)}")
    return []


def _ray_engine() -> Callable[[list[Run], Path, bool, Log, RayOptions], list[str]]:
    """:mod:`.ray_suite`'s engine, imported only for ``--ray``: nothing else needs Ray."""
    try:
        from .ray_suite import run_on_ray
    except ModuleNotFoundError as e:
        if (e.name or "").split(".")[0] != "ray":
            raise
        raise RuntimeError(RAY_MISSING) from None
    return run_on_ray


def finished(summary: dict, failed: list[str]) -> dict:
    """The suite's summary, or the error that names its failed runs (their JSONs are missing,
    so the same command runs them again)."""
    if failed:
        raise RuntimeError(f"{len(failed)} run(s) failed after a retry: {', '.join(failed)}; "
                           "the table has the others; run the same command again to retry them")
    return summary


def pid_alive(pid: int | None) -> bool:
    if pid is None:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
