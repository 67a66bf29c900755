"""``donkey-l2d bench task2``: L2D Task 2 (generalisation). Each Task 1 run's policy, once
trained, fixed and without exploration noise, drives ``--episodes`` episodes on each of the
three tracks; the return is reported as % of the maximum 1000, mean and std over the episodes
of all seeds, in the paper's Table I layout (rows: the track trained on; columns: driven on).

"Once trained": Task 1 stops at the first full episode (its metric), and a policy right after
it can still be fragile (we saw Dreamer drive its first 3 laps with policy v6 and fail after
30 steps with v7). So a copy of the Task 1 run goes on training, one episode at a time (at
most ``--max-extra`` episodes), until its fixed policy drives a full episode on its training
track under conditions (seed) that the evaluation does not use. The extra episodes are
reported. Needs the Task 1 run folders under ``--work`` (with ``--ray`` the driver ships what
a run starts from to its worker); one JSON per Task 1 run under ``<out>/task2/runs/``:
resumable like Task 1.
"""

from __future__ import annotations

import functools
import json
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..trainer.loop import POLICY_FILE, LoopConfig, run_loop
from . import task1
from .evaluate import evaluate_returns, load_policy_file
from .meta import run_meta, write_json
from .suite import L2D_TRACKS, Log, RayOptions, Run, RunKey, check_tracks, finished, grid, run_suite

TASK = "task2"


CHECK_SEED = 500  #: sim seed of the "is it trained" check (evaluation uses 1000 + e)


def run_task2(agents: list[str], tracks: list[str], seeds: int = 3, first_seed: int = 0,
              episodes: int = 5, max_extra: int = 10, out: str | Path = "results",
              work: str | Path = "runs/bench", progress: bool = True,
              log: Callable[[str], object] = print, threads: int | None = None,
              ray: RayOptions | None = None) -> dict:
    check_tracks(tracks)
    if episodes < 1:
        raise ValueError("--episodes must be >= 1")
    out, work = Path(out), Path(work)
    keys = list(grid(agents, tracks, seeds, first_seed))
    task1.require(out, keys, "Task 2 evaluates Task 1's policies",
                  "run `donkey-l2d bench task1` with the same --agents/--tracks/--seeds first")
    runs = [_run(key, out, episodes, max_extra, threads) for key in keys]
    failed = run_suite(runs, work, progress, log, ray)
    return finished(aggregate(out), failed)


def _run(key: RunKey, out: Path, episodes: int, max_extra: int, threads: int | None) -> Run:
    """Task 2's run of one Task 1 run, which it starts from: the look, preset and ``--set``
    fields that run trained with (from its JSON, here) and its run folder
    (:func:`task1.carried`)."""
    t1 = json.loads(task1.run_path(out, key).read_text())
    job = functools.partial(_run_job, key, preset=t1.get("preset"),
                            look=t1.get("look", "clean"),  # runs from before the room look
                            overrides=t1.get("set") or None,
                            episodes=episodes, max_extra=max_extra, threads=threads)
    return Run(key.name, out / TASK / "runs" / f"{key.name}.json", job, _run_line,
               needs=task1.carried(key), keeps=(str(Path(TASK) / key.name / POLICY_FILE),))


def _run_job(key: RunKey, work: Path, label: str, progress: bool, log: Log, *,
             preset: str | None, look: str, overrides: dict[str, str] | None, episodes: int,
             max_extra: int, threads: int | None) -> dict:
    from tqdm import tqdm

    weights, extra = trained_policy(key, preset, work, max_extra, log, threads, look, overrides)
    policy = load_policy_file(weights)
    per_track = {}
    for test in tqdm(L2D_TRACKS, desc=label, unit="track", disable=not progress, leave=False):
        per_track[test] = evaluate_returns(policy, test, episodes=episodes, look=look)
    return {"bench": TASK, "agent": key.agent, "train_track": key.track,
            "seed": key.seed, "episodes": episodes, "weights": str(weights),
            "policy_version": policy.version, "extra_episodes": extra,
            "trained": extra is not None, "look": look, "meta": run_meta(),
            "tracks": per_track}


def _run_line(run: dict) -> str:
    return ", ".join(f"T{t} {r['mean_pct']:.0f}%" for t, r in run["tracks"].items())


def trained_policy(key: RunKey, preset: str | None, work: Path, max_extra: int,
                   log: Callable[[str], object],
                   threads: int | None = None, look: str = "clean",
                   overrides: dict[str, str] | None = None) -> tuple[Path, int | None]:
    """The run's policy once its fixed policy drives a full episode on its training track;
    extra episodes are trained in a copy (``<work>/task2/<run>``), so Task 1's folder stays as
    Task 1 left it (Task 3 starts from it), with the preset and ``--set`` fields Task 1 trained
    with. Returns the weights and the extra episodes (None: still not there after
    ``max_extra``)."""
    src = task1.work_path(work, key)
    folder = src
    for extra in range(max_extra + 1):
        policy = load_policy_file(folder / POLICY_FILE)
        check = evaluate_returns(policy, key.track, episodes=1, seed=CHECK_SEED, look=look)
        if check["mean_pct"] >= 100:
            return folder / POLICY_FILE, extra
        if extra == max_extra:
            break
        if folder == src:
            folder = work / TASK / key.name
            shutil.rmtree(folder, ignore_errors=True)
            shutil.copytree(src, folder)
        log(f"{key.name}: not yet driving its track with exploration off; training on "
            f"(extra episode {extra + 1} of at most {max_extra})")
        run_loop(LoopConfig(agent=key.agent, tracks=(key.track,), episodes=1,
                            stop_at_full=False, seed=key.seed + 1000 * (extra + 1),
                            preset=preset, threads=threads, look=look, overrides=overrides),
                 folder)
    return folder / POLICY_FILE, None


def aggregate(out: str | Path) -> dict:
    out = Path(out)
    runs = [json.loads(p.read_text()) for p in sorted((out / TASK / "runs").glob("*.json"))]
    tables: dict[str, dict] = {}
    for r in runs:
        rows = tables.setdefault(r["agent"], {})
        extra = rows.setdefault(r["train_track"], {}).setdefault("extra_episodes", [])
        extra.append(r.get("extra_episodes"))
        for test, res in r["tracks"].items():
            cell = rows.setdefault(r["train_track"], {}).setdefault(test, {"pct": [], "seeds": []})
            cell["pct"] += res["return_pct"]
            cell["seeds"].append(r["seed"])
    for rows in tables.values():
        for cells in rows.values():
            for test, cell in cells.items():
                if test == "extra_episodes":
                    continue
                cell["mean_pct"] = round(float(np.mean(cell["pct"])), 1)
                cell["std_pct"] = round(float(np.std(cell["pct"])), 1)
    summary = {"bench": TASK, "runs": len(runs), "tables": tables}
    if runs:
        summary["figure"] = str(_figure(out, tables).relative_to(out))
    write_json(out / TASK / "task2.json", summary)
    return summary


def _figure(out: Path, tables: dict) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    agents = sorted(tables)
    fig, axes = plt.subplots(1, len(agents), figsize=(4 * len(agents), 3.6), dpi=110,
                             squeeze=False)
    for ax, agent in zip(axes[0], agents, strict=True):
        rows = tables[agent]
        train = sorted(rows)
        m = np.array([[rows[t].get(c, {}).get("mean_pct", np.nan) for c in L2D_TRACKS]
                      for t in train])
        ax.imshow(m, vmin=0, vmax=100, cmap="RdYlGn")
        for i, t in enumerate(train):
            for j, c in enumerate(L2D_TRACKS):
                cell = rows[t].get(c)
                if cell and "mean_pct" in cell:
                    ax.text(j, i, f"{cell['mean_pct']:.0f}\n±{cell['std_pct']:.0f}",
                            ha="center", va="center", fontsize=8)
        ax.set_xticks(range(len(L2D_TRACKS)), [f"T{c}" for c in L2D_TRACKS])
        ax.set_yticks(range(len(train)), [f"T{t}" for t in train])
        ax.set_xlabel("driven on")
        ax.set_ylabel("trained on")
        ax.set_title(f"{agent}: % of max return")
    fig.tight_layout()
    path = out / TASK / "task2_generalisation.png"
    fig.savefig(path)
    plt.close(fig)
    return path


