"""``bench task1|task2|task3 --ray``: the suites' runs as Ray tasks, for suites that outgrow one
machine.

The pid claims of :mod:`.suite` let processes on one machine share a suite, but a pid means
nothing on another machine and a run whose process dies is never retried. Ray, the engine
under RLlib and Ray Tune, already schedules tasks over a cluster by their declared resources
and retries the ones whose worker died; this module only maps a suite onto it:

- one task per run (:class:`.suite.Run`) that has no result JSON yet, needing
  ``--cpus-per-run`` CPUs and ``--gpus-per-run`` GPUs. The worker runs the same job as the
  sequential suite, in a temporary work root of its own, and returns the run's result and the
  files the run keeps (what later tasks start from, the final weights) as bytes; the rest of
  its run folder (the car's tubs, training logs) is dropped with the temporary folder, or
  copied to ``--keep-artifacts`` (shared storage);
- the runs a task needs (Task 1's, for Tasks 2 and 3) travel the other way: the driver reads
  them from its ``--work`` and the worker writes them into its temporary work root first, so
  no path has to exist on more than one machine;
- the driver writes each result JSON (paths in it pointing at the driver's ``--work``, where
  the kept files now are) and the kept files as the sequential suite would: same schema, and
  a run with a JSON is done, so an interrupted Ray suite resumes. It also holds the runs' pid
  claims, so a second process on its machine leaves them alone;
- a task that raises or whose worker dies is retried once (Ray's ``max_retries``,
  ``retry_exceptions``), then reported with its error; the other runs go on.

Results cross between driver and workers through Ray's own serialisation only; to disk they
go as JSON and as the files the runs wrote (weights and checkpoints are safetensors).
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

import ray
from ray.exceptions import RayError

from .meta import write_json
from .suite import Claim, Job, Log, RayOptions, Run, claim, pid_alive

#: tests only: a worker that finds the marker file this names removes it and kills its own
#: process (a real worker death, for Ray to retry). Unset, or the file absent: nothing happens
DIE_ONCE = "L2D_TEST_RAY_DIE_ONCE"

Files = dict[str, bytes]  #: path relative to a work root -> content
ROOT_PREFIX = "l2d-run-"  #: a task's temporary work root: l2d-run-<worker pid>-<random>


def run_on_ray(runs: list[Run], work: Path, progress: bool, log: Log, opts: RayOptions
               ) -> list[str]:
    """Every run without a result JSON, as a Ray task (``progress``: a bar of the runs done);
    the names of those that failed."""
    for run in runs:
        _check_needs(work, run)
    todo = []
    for i, run in enumerate(runs, 1):
        label = f"[{i}/{len(runs)}] {run.name}"
        if (held := claim(label, run.result, log)) is not None:
            todo.append((label, run, held))
    try:
        if not todo:
            return []
        ours = _connect(opts.address)
        try:
            return _run(todo, len(runs), work, progress, log, opts)
        finally:
            if ours:
                ray.shutdown()
    finally:
        for _, _, held in todo:
            held.release()


def _connect(address: str | None) -> bool:
    """Join the cluster at ``address`` (None: start a local Ray); a Ray session this process
    already holds is used as it is. Whether the session is ours to shut down."""
    if ray.is_initialized():
        return False
    ray.init(address=address)
    return True


def _run(todo: list[tuple[str, Run, Claim]], total: int, work: Path, progress: bool, log: Log,
         opts: RayOptions) -> list[str]:
    from tqdm import tqdm

    task = ray.remote(max_retries=1, retry_exceptions=True)(_execute)
    keep = None if opts.keep_artifacts is None else str(opts.keep_artifacts)
    waiting = {task.options(name=run.name,  # the dashboard's name for it
                            num_cpus=opts.cpus_per_run, num_gpus=opts.gpus_per_run).remote(
        run.job, label, read_files(work, run.needs), run.keeps, str(work), keep): (label, run)
        for label, run, _ in todo}
    failed = []
    with tqdm(total=total, initial=total - len(todo), unit="run", desc="runs done",
              file=sys.stderr, disable=not progress) as bar:
        while waiting:
            [ref], _ = ray.wait(list(waiting), num_returns=1)
            label, run = waiting.pop(ref)
            try:
                result, files = ray.get(ref)
            except RayError as e:
                failed.append(run.name)
                line = f"failed, also when retried: {_reason(e)}"
            else:
                write_files(work, files)
                write_json(run.result, result)
                line = run.line(result)
            with tqdm.external_write_mode():  # the line above the bar, not through it
                log(f"{label}: {line}")
            bar.update()
    return failed


def _execute(job: Job, label: str, needs: Files, keeps: tuple[str, ...], work: str,
             keep_artifacts: str | None) -> tuple[dict, Files]:
    """On the worker: the run in a temporary work root that holds what it needs; its result
    (paths in it moved to the driver's ``work``) and the files it keeps."""
    _die_if_marked()
    _sweep_dead_roots()
    root = Path(tempfile.mkdtemp(prefix=f"{ROOT_PREFIX}{os.getpid()}-"))
    try:
        write_files(root, needs)
        result = job(root, label, False, print)
        if keep_artifacts is not None:
            _keep(root, needs, Path(keep_artifacts))
        return relocate(result, str(root), work), read_files(root, keeps)
    finally:
        shutil.rmtree(root, ignore_errors=True)


def _sweep_dead_roots() -> None:
    """Remove the work roots of tasks whose worker died (a killed worker runs no ``finally``):
    each root is named by its worker's pid, so one whose process is gone is nobody's."""
    for old in Path(tempfile.gettempdir()).glob(f"{ROOT_PREFIX}*-*"):
        pid = old.name[len(ROOT_PREFIX):].split("-", 1)[0]
        if pid.isdigit() and not pid_alive(int(pid)):
            shutil.rmtree(old, ignore_errors=True)


def _die_if_marked() -> None:
    marker = os.environ.get(DIE_ONCE)
    if not marker:
        return
    try:
        os.unlink(marker)  # one worker wins the marker, so the retry runs
    except FileNotFoundError:
        return
    os._exit(1)


def _check_needs(work: Path, run: Run) -> None:
    """Before anything starts: a run whose start (an earlier task's run folder) is not in the
    driver's ``work`` is an error naming it."""
    if run.result.exists():
        return
    for rel in run.needs:
        if not (work / rel).exists():
            raise ValueError(f"{run.name} starts from {work / rel}, which is not there: run the "
                             "task it comes from (bench task1) for it again")


def read_files(root: Path, paths: tuple[str, ...]) -> Files:
    """The files under ``root`` at ``paths`` (files or folders, relative; a path that is not
    there is skipped: a file a run may not make)."""
    files: Files = {}
    for rel in paths:
        path = root / rel
        if path.is_dir():
            files.update((str(f.relative_to(root)), f.read_bytes())
                         for f in sorted(path.rglob("*")) if f.is_file())
        elif path.is_file():
            files[rel] = path.read_bytes()
    return files


def write_files(root: Path, files: Files) -> None:
    """Put files from the other side under ``root``; a name that would leave it is refused."""
    for rel, data in files.items():
        if Path(rel).is_absolute() or ".." in Path(rel).parts:
            raise ValueError(f"a run's file {rel!r} is not inside its work folder")
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)


def relocate(value: Any, old: str, new: str) -> Any:
    """``value`` (a result JSON) with every path under ``old`` moved under ``new``."""
    if isinstance(value, str) and (value == old or value.startswith(old + os.sep)):
        return str(Path(new) / value[len(old):].lstrip(os.sep))
    if isinstance(value, dict):
        return {k: relocate(v, old, new) for k, v in value.items()}
    if isinstance(value, list):
        return [relocate(v, old, new) for v in value]
    return value


def _keep(root: Path, needs: Files, dest: Path) -> None:
    """Copy the run folders the job made (not those it was given) to ``dest``, replacing
    what an earlier try of the run left there."""
    given = {Path(rel).parts[0] for rel in needs}
    for folder in sorted(root.glob("*/*")):
        if folder.is_dir() and folder.relative_to(root).parts[0] not in given:
            target = dest / folder.relative_to(root)
            shutil.rmtree(target, ignore_errors=True)
            shutil.copytree(folder, target)


def _reason(error: RayError) -> str:
    """One line: the run's own exception when it raised, else Ray's (a worker that died)."""
    cause = getattr(error, "cause", None)
    if isinstance(cause, BaseException):
        return f"{type(cause).__name__}: {cause}".splitlines()[0]
    lines = [line for line in str(error).splitlines() if line.strip()]
    return f"{type(error).__name__}: {lines[0] if lines else ''}"
