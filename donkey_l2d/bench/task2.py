"""``donkey-l2d bench task2``: L2D Task 2 (generalisation). Each Task 1 run's final policy,
fixed and without exploration noise, drives ``--episodes`` episodes on each of the three
tracks; the return is reported as % of the maximum 1000, mean and std over the episodes of all
seeds, in the paper's Table I layout (rows: the track trained on; columns: the track driven).

Needs the Task 1 runs (their ``policy.l2dw`` under ``--work``). One JSON per Task 1 run under
``<out>/task2/runs/``: resumable like Task 1.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from . import task1
from .evaluate import evaluate_returns, load_policy_file
from .meta import run_meta, write_json
from .suite import L2D_TRACKS, Claim, check_tracks, grid

TASK = "task2"


def run_task2(agents: list[str], tracks: list[str], seeds: int = 3, first_seed: int = 0,
              episodes: int = 5, out: str | Path = "results", work: str | Path = "runs/bench",
              progress: bool = True, log=print) -> dict:
    from tqdm import tqdm

    check_tracks(tracks)
    if episodes < 1:
        raise ValueError("--episodes must be >= 1")
    out, work = Path(out), Path(work)
    keys = list(grid(agents, tracks, seeds, first_seed))
    missing = [k.name for k in keys if not task1.run_path(out, k).exists()]
    if missing:
        raise ValueError(f"Task 2 evaluates Task 1's policies; not finished yet: "
                         f"{', '.join(missing)} (run `donkey-l2d bench task1` with the same "
                         "--agents/--tracks/--seeds first)")
    for i, key in enumerate(keys, 1):
        path = out / TASK / "runs" / f"{key.name}.json"
        if path.exists():
            continue
        with Claim(path) as claim:
            if not claim.acquire():
                log(f"[{i}/{len(keys)}] {key.name}: another process is evaluating it, skipped")
                continue
            weights = task1.work_path(work, key) / "policy.l2dw"
            policy = load_policy_file(weights)
            per_track = {}
            for test in tqdm(L2D_TRACKS, desc=f"[{i}/{len(keys)}] {key.name}", unit="track",
                             disable=not progress, leave=False):
                per_track[test] = evaluate_returns(policy, test, episodes=episodes)
            write_json(path, {"bench": TASK, "agent": key.agent, "train_track": key.track,
                              "seed": key.seed, "episodes": episodes, "weights": str(weights),
                              "policy_version": policy.version, "meta": run_meta(),
                              "tracks": per_track})
            log(f"[{i}/{len(keys)}] {key.name}: " + ", ".join(
                f"T{t} {r['mean_pct']:.0f}%" for t, r in per_track.items()))
    return aggregate(out)


def aggregate(out: str | Path) -> dict:
    out = Path(out)
    runs = [json.loads(p.read_text()) for p in sorted((out / TASK / "runs").glob("*.json"))]
    tables: dict[str, dict] = {}
    for r in runs:
        rows = tables.setdefault(r["agent"], {})
        for test, res in r["tracks"].items():
            cell = rows.setdefault(r["train_track"], {}).setdefault(test, {"pct": [], "seeds": []})
            cell["pct"] += res["return_pct"]
            cell["seeds"].append(r["seed"])
    for rows in tables.values():
        for cells in rows.values():
            for cell in cells.values():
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
                if cell:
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


