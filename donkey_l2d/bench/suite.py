"""What the benchmark suites (Tasks 1-3) share: one result file per run, so an interrupted
suite resumes where it stopped and two processes can share a suite (each claims a run before
starting it), and the grid of agents x tracks x seeds the user asked for."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

L2D_TRACKS = ("1", "2", "3")


@dataclass(frozen=True)
class RunKey:
    agent: str
    track: str
    seed: int

    @property
    def name(self) -> str:
        return f"{self.agent}-track{self.track}-seed{self.seed}"


def parse_list(text: str, what: str) -> list[str]:
    items = [t.strip() for t in str(text).split(",") if t.strip()]
    if not items:
        raise ValueError(f"--{what}: give at least one, comma-separated")
    return items


def check_tracks(tracks: list[str]) -> list[str]:
    bad = [t for t in tracks if t not in L2D_TRACKS]
    if bad:
        raise ValueError(f"unknown track(s) {', '.join(bad)}; the L2D tracks are "
                         f"{', '.join(L2D_TRACKS)}")
    return tracks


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
                if _alive(self._owner()):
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


def pending(runs: list[tuple[str, Path]], log: Callable[[str], object]
            ) -> Iterator[tuple[str, Path]]:
    """For each ``(name, result file)``: skip it when done, or when another process holds its
    claim; else yield ``("[i/n] name", result file)`` while holding the claim (released when
    the caller asks for the next one, or stops)."""
    for i, (name, path) in enumerate(runs, 1):
        label = f"[{i}/{len(runs)}] {name}"
        if path.exists():
            log(f"{label}: done earlier ({path})")
            continue
        with Claim(path) as claim:
            if not claim.acquire():
                log(f"{label}: another process is running it, skipped")
                continue
            yield label, path


def _alive(pid: int | None) -> bool:
    if pid is None:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
