"""``donkey-l2d bench task3``: L2D Task 3 (drive fast). The agents control steering AND speed
(Task 3's reward: speed / max speed per step, -10 x that for driving off) on Track 1, starting
from their Task 1 Track 1 weights (same seed), trained until converged (``--converge``
episodes in a row of full length with returns within 5 %) or the budget. Then each driver does
``--laps`` flying laps with exploration off; the table has the mean lap time per driver, as the
paper's Table II:

- ``expert``: the sim's scripted driver at Task 3's top speed (our stand-in for the human row);
- ``imitation``: the categorical CNN trained on ``--imitation-steps`` steps of the expert's
  driving, recorded as tubs through the car's own loop (the same data a person's driving with
  the web controller gives);
- the RL agents (one row per seed).

One JSON per row under ``<out>/task3/runs/``, resumable like Task 1; with ``--ray`` each row
is a Ray task, an RL row's worker getting its Task 1 checkpoint from the driver.
"""

from __future__ import annotations

import functools
import json
import math
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..sim.report import CONTROL_HZ
from ..tasks import MAX_EPISODE_STEPS
from ..trainer.loop import POLICY_FILE, LoopConfig, car_config, converged, run_loop
from . import paper, task1
from .evaluate import expert, lap_times, load_policy_file
from .meta import run_meta, write_json
from .suite import Log, RayOptions, Run, RunKey, finished, run_suite

TASK = "task3"
TRACK = "1"  #: the paper drove Task 3 on Track 1

#: a row's driving: ``row(work root, progress bars, log)`` -> its part of the row's JSON
Row = Callable[[Path, bool, Log], dict]
#: the imitation CNN's weights, relative to the work root
IMITATION_WEIGHTS = f"{TASK}/imitation/imitation.l2dw"


def _row_path(out: Path, name: str) -> Path:
    return out / TASK / "runs" / f"{name}.json"


def run_task3(agents: list[str], seeds: int = 1, first_seed: int = 0, max_steps: int = 10_000,
              budget_min: float | None = None, converge: int = 3, laps: int = 5,
              imitation_steps: int = 10_000, out: str | Path = "results",
              work: str | Path = "runs/bench", progress: bool = True,
              log: Callable[[str], object] = print, threads: int | None = None,
              ray: RayOptions | None = None) -> dict:
    if laps < 1 or max_steps < 1 or imitation_steps < MAX_EPISODE_STEPS or converge < 1:
        raise ValueError("--laps, --max-steps, --converge must be >= 1 and --imitation-steps "
                         f">= {MAX_EPISODE_STEPS} (one episode)")
    out, work = Path(out), Path(work)
    keys = [RunKey(a, TRACK, s) for a in agents for s in range(first_seed, first_seed + seeds)]
    task1.require(out, keys, "Task 3 starts from Task 1's Track 1 weights",
                  "run `donkey-l2d bench task1 --tracks 1` first")
    look = _task1_look(out, keys)
    agent = functools.partial(_agent_row, max_steps=max_steps, budget_min=budget_min,
                              converge=converge, laps=laps, threads=threads, look=look)
    rows: list[tuple[str, Row, tuple[str, ...], tuple[str, ...]]] = [
        (k.name, functools.partial(agent, k, overrides=_task1_set(out, k)), (task1_learner(k),),
         (_policy(k.name),)) for k in keys]
    rows.append(("expert", functools.partial(_expert_row, laps=laps, look=look), (), ()))
    rows.append(("imitation", functools.partial(_imitation_row, laps=laps, steps=imitation_steps,
                                                look=look), (), (IMITATION_WEIGHTS,)))
    runs = [Run(name, _row_path(out, name), functools.partial(_row_job, name, row, laps, look),
                _row_line, needs=needs, keeps=keeps) for name, row, needs, keeps in rows]
    failed = run_suite(runs, work, progress, log, ray)
    return finished(aggregate(out), failed)


def task1_learner(key: RunKey) -> str:
    """The learner checkpoint of a Task 1 run (relative to the work root): a row starts from
    it."""
    return str(task1.work_path(Path(), key) / "trainer" / "checkpoint" / "learner")


def _policy(name: str) -> str:
    return str(Path(TASK) / name / POLICY_FILE)


def _row_job(name: str, row: Row, laps: int, look: str, work: Path, label: str, progress: bool,
             log: Log) -> dict:
    return {"bench": TASK, "name": name, "track": TRACK, "laps": laps, "look": look,
            "meta": run_meta(), **row(work, progress, log)}


def _row_line(run: dict) -> str:
    got = run["laps_result"]["mean_lap_s"]
    return (f"mean flying lap {got:.2f} s" if got else
            f"{run['laps_result']['flying_laps']} of {run['laps']} flying laps (left the track)")


def _task1_look(out: Path, keys: list[RunKey]) -> str:
    """The look Task 1 trained on (runs from before the room look: clean); Task 3 drives
    every row on it."""
    looks = {json.loads(task1.run_path(out, k).read_text()).get("look", "clean") for k in keys}
    if len(looks) > 1:
        raise ValueError(f"the Task 1 runs were trained on different looks ({sorted(looks)}): "
                         "Task 3 needs one")
    return looks.pop() if looks else "room"


def _task1_set(out: Path, key: RunKey) -> dict[str, str] | None:
    """The ``--set`` fields the Task 1 run trained with: Task 3 goes on training the same
    learner, so an A/B of a config field holds through Task 3."""
    return json.loads(task1.run_path(out, key).read_text()).get("set") or None


def _expert_row(work: Path, progress: bool, log: Log, *, laps: int, look: str) -> dict:
    return {"driver": "expert",
            "laps_result": lap_times(expert("speed"), TRACK, laps=laps, look=look)}


def _imitation_row(work: Path, progress: bool, log: Log, *, laps: int, steps: int, look: str
                   ) -> dict:
    from ..agents.imitation.train import train_imitation

    weights = work / IMITATION_WEIGHTS
    folder = weights.parent
    shutil.rmtree(folder, ignore_errors=True)
    episodes = math.ceil(steps / MAX_EPISODE_STEPS)
    log(f"imitation: the expert drives {episodes} Task 3 episodes through the car's loop "
          "(recorded as tubs), then the CNN trains on them")
    tubs = record_expert_tubs(folder / "car", episodes=episodes, look=look)
    report = train_imitation(tubs, weights, task="speed", progress=progress)
    policy = load_policy_file(weights, task="speed")
    return {"driver": "imitation", "training": report, "tubs": len(tubs),
            "laps_result": lap_times(policy, TRACK, laps=laps, look=look)}


def record_expert_tubs(car: Path, episodes: int, seed: int = 0, look: str = "room"
                       ) -> list[Path]:
    """The expert drives ``episodes`` Task 3 episodes through the car's own vehicle loop; the
    car records each as a donkeycar tub, as it would a person's driving."""
    from ..vehicle import drive

    cfg = car_config(LoopConfig(agent="expert", task="speed", seed=seed, look=look), 0, TRACK,
                     "", car)
    result = drive(cfg, model="expert", episodes=episodes, car_path=car, quiet=True)
    if len(result.tubs) < episodes:
        raise RuntimeError(f"the expert drove {len(result.tubs)} of {episodes} episodes")
    return list(result.tubs)


def _agent_row(key: RunKey, work: Path, progress: bool, log: Log, *, max_steps: int,
               budget_min: float | None, converge: int, laps: int, threads: int | None,
               look: str, overrides: dict[str, str] | None = None) -> dict:
    from tqdm import tqdm

    start = work / task1_learner(key)
    if not start.is_dir():
        raise ValueError(f"no Task 1 checkpoint at {start}: the Task 1 run folder is gone "
                         "(rerun bench task1 for it)")
    wd = work / TASK / key.name
    shutil.rmtree(wd, ignore_errors=True)
    cfg = LoopConfig(agent=key.agent, tracks=(TRACK,), task="speed", episodes=1_000_000,
                     max_steps=max_steps, stop_at_full=False, seed=key.seed,
                     init_from=str(start), converge_episodes=converge,
                     max_wall_s=None if budget_min is None else budget_min * 60,
                     threads=threads, look=look, overrides=overrides)
    bar = tqdm(total=max_steps, desc=f"task3 {key.name}", unit="step", disable=not progress)
    result = run_loop(cfg, wd, on_progress=functools.partial(task1.progress_tick, bar))
    bar.close()
    policy = load_policy_file(wd / POLICY_FILE, task="speed")
    return {"driver": key.agent, "seed": key.seed, "config": result.config,
            "training": task1.seed_summary(key.seed, result),
            "laps_result": lap_times(policy, TRACK, laps=laps, look=look)}


def _training_note(r: dict) -> str | None:
    """How far an RL row trained and why it stopped (converged, or which budget)."""
    t, cfg = r.get("training"), r.get("config")
    if r["driver"] in ("expert", "imitation") or not t or not cfg:
        return None
    cum = t["cumulative_steps"]
    steps = np.diff([0, *cum]).tolist()
    history = [{"steps": n, "return": ret} for n, ret in zip(steps, t["returns"], strict=True)]
    if converged(history, cfg["converge_episodes"] or 0, cfg["episode_steps"]):
        why = "converged"
    elif cfg["max_steps"] is not None and t["driving_steps"] >= cfg["max_steps"]:
        why = "step budget"
    else:
        why = f"{cfg['max_wall_s'] / 60:.0f}-min budget"
    return f"{t['driving_steps']} steps, {t['episodes']} episodes, {why}"


def aggregate(out: str | Path) -> dict:
    out = Path(out)
    runs = [json.loads(p.read_text()) for p in sorted((out / TASK / "runs").glob("*.json"))]
    table: dict[str, dict] = {}
    for r in runs:
        row = table.setdefault(r["driver"], {"driver": r["driver"], "runs": [],
                                             "paper_s": paper.LAPS.get(r["driver"])})
        row["runs"].append({"name": r["name"], "mean_lap_s": r["laps_result"]["mean_lap_s"],
                            "flying_laps": r["laps_result"]["flying_laps"],
                            "lap_times_s": r["laps_result"]["lap_times_s"],
                            "training": _training_note(r)})
    for row in table.values():
        done = [x["mean_lap_s"] for x in row["runs"] if x["mean_lap_s"] is not None]
        row["mean_lap_s"] = round(float(np.mean(done)), 2) if done else None
        row["std_lap_s"] = round(float(np.std(done)), 2) if len(done) > 1 else None
        row["completed"] = f"{len(done)}/{len(row['runs'])}"
    order = ["expert", "imitation", "sac", "dreamer"]
    rows = sorted(table.values(), key=lambda r: (order.index(r["driver"])
                                                 if r["driver"] in order else 99, r["driver"]))
    summary = {"bench": TASK, "runs": len(runs), "table": rows}
    if runs:
        summary["figure"] = str(_figure(out, runs, rows).relative_to(out))
    write_json(out / TASK / "task3.json", summary)
    return summary


def _figure(out: Path, runs: list[dict], rows: list[dict]) -> Path:
    """Left: each RL run's Task 3 return while training; right: lap times vs the paper's."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4), dpi=110)
    for r in runs:
        t = r.get("training") if r["driver"] not in ("expert", "imitation") else None
        if t and t.get("returns"):
            minutes = np.array(t["cumulative_steps"]) / CONTROL_HZ / 60
            ax.plot(minutes, t["returns"], marker=".", drawstyle="steps-post", label=r["name"])
    ax.set_xlabel(f"driving minutes (steps / {CONTROL_HZ:g} Hz)")
    ax.set_ylabel("Task 3 episode return")
    ax.set_title("Task 3 training on Track 1 (from Task 1 weights)")
    if ax.lines:
        ax.legend(fontsize=7)
    names = [row["driver"] for row in rows]
    ours = [row["mean_lap_s"] or 0.0 for row in rows]
    paper = [row["paper_s"] or 0.0 for row in rows]
    x = np.arange(len(names))
    bx.bar(x - 0.2, ours, 0.4, label="ours (sim)")
    bx.bar(x + 0.2, paper, 0.4, label="paper (real car)")
    bx.set_xticks(x, names)
    bx.set_ylabel("mean flying lap, s (0: did not finish)")
    bx.set_title("Task 3 lap times, Track 1")
    bx.legend(fontsize=7)
    fig.tight_layout()
    path = out / TASK / "task3.png"
    fig.savefig(path)
    plt.close(fig)
    return path
