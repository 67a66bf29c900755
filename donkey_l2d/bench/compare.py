"""``donkey-l2d bench compare``: the real car, and one or more simulator results folders (one
per camera look), side by side. The question it answers: which sim look reproduces the real
car's numbers and the paper's orderings better? Each folder's tables come from its run JSONs
through the suites' own ``aggregate`` (run in a scratch folder, so the results folders, one of
which a running benchmark may be filling, are only read). A folder that is only partly run
shows what it has: "-" for a missing cell, "not run" for a missing task, "not yet" for an
ordering whose cells are not all finished.
"""

from __future__ import annotations

import json
import tempfile
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from ..tasks import FULL_RETURN
from ..trainer import stuck as ends
from . import paper, stuck, task1, task2, task3
from .meta import run_origins
from .suite import L2D_TRACKS

METRICS = {"steps": "steps_to_first_full", "episodes": "episodes_to_first_full",
           "disengagements": "disengagements_to_first_full"}
#: the suites' agents (README's commands): always listed, so a look that lacks one says so
AGENTS = ("dreamer", "sac", "sac-pixels")
DRIVERS = ("expert", "imitation", "sac", "dreamer")
REAL = "real"
#: an episode "grew" when it lasted this long: 10 s of driving, 2-4x a random policy's episode
#: (the real car's random seed episodes: medians 52-87 steps, real_early_episodes.json)
GROWN_STEPS = 200
#: a run learnt "gradually" when at least this many episodes grew before its first full one:
#: the real car's episodes grow longer over many episodes (L2D_FACTS); a sim run that jumps
#: from short failures to three laps has none or one
GRADUAL_EPISODES = 2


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


def _summary(folder: Path, suite: ModuleType) -> tuple[dict | None, str | None]:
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


def _provenance(folder: Path) -> tuple[dict[str, int], dict[str, list[str]]]:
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


def _expected_seeds(t1s: dict[str, dict | None]) -> dict[str, list[int]]:
    """Per agent, every seed any folder ran on any track: what a finished cell has."""
    seeds: dict[str, set[int]] = {}
    for summary in t1s.values():
        for c in (summary or {}).get("table", []):
            seeds.setdefault(c["agent"], set()).update(c["seeds"])
    return {a: sorted(s) for a, s in seeds.items()}


def _num(v: float) -> str:
    return f"{v:.0f}" if float(v).is_integer() else f"{v:.1f}"


def _look_cell(cell: dict | None, metric: str, seeds: list[int]) -> dict:
    """One look's value for one agent, track and metric: the median over the seeds that got
    there, each seed's value (">N": not within the N steps it drove; "-": not run yet)."""
    if cell is None:
        return {"median": None, "seeds_done": 0, "seeds": len(seeds),
                "text": f"- (0 of {len(seeds)} seeds)"}
    stats = cell[METRICS[metric]]
    by_seed = dict(zip(cell["seeds"], zip(stats["values"], cell["driving_steps"])))
    shown = []
    for s in seeds:
        if s not in by_seed:
            shown.append("-")
        elif by_seed[s][0] is None:
            shown.append(f">{by_seed[s][1]}" if metric == "steps" else "never")
        else:
            shown.append(_num(by_seed[s][0]))
    med = stats["median"]
    done = len(set(cell["seeds"]) & set(seeds))
    head = "never" if med is None else _num(med)
    return {"median": med, "seeds_done": done, "seeds": len(seeds),
            "text": f"{head} ({', '.join(shown)}; {done} of {len(seeds)} seeds)"}


def _real_cell(agent: str, track: str, metric: str) -> dict:
    """The real car's number from the facts file, as text, and what a ratio divides by: a
    median, or a (low, high) range where the facts give only a range."""
    if metric == "steps" and agent in paper.TASK1_STEPS:
        med, lo, hi, never = paper.TASK1_STEPS[agent][track]
        extra = f", {never} never" if never else ""
        return {"median": med,
                "text": f"{paper.k(med)} ({paper.k(lo)}-{paper.k(hi)}; {paper.RUNS} runs{extra})"}
    if metric == "episodes" and agent in paper.TASK1_EPISODES:
        lo, hi = paper.TASK1_EPISODES[agent]
        return {"range": [lo, hi], "text": f"{lo}-{hi} (all tracks)"}
    return {"text": "-" if agent in paper.TASK2_COLUMN else "not run on the real car"}


def _ratio(look: dict, real: dict) -> str:
    m = look["median"]
    if m is None:
        return "-"
    if real.get("median"):
        return f"{m / real['median']:.2f}×"
    if real.get("range"):
        lo, hi = real["range"]
        return f"{m / hi:.2f}-{m / lo:.2f}×"
    return "-"


def task1_rows(t1s: dict[str, dict | None], seeds: dict[str, list[int]]) -> list[dict]:
    """Per agent, track and metric: the real car's cell and each look's, with look/real."""
    agents = sorted(set(AGENTS) | set(seeds))
    cells = {label: {(c["agent"], c["track"]): c for c in s["table"]}
             for label, s in t1s.items() if s}
    rows = []
    for metric in METRICS:
        for agent in agents:
            for track in L2D_TRACKS:
                real = _real_cell(agent, track, metric)
                looks = {}
                for label in t1s:
                    if label not in cells:
                        looks[label] = {"median": None, "text": "not run", "ratio": "-"}
                        continue
                    got = _look_cell(cells[label].get((agent, track)), metric,
                                     seeds.get(agent, []))
                    looks[label] = got | {"ratio": _ratio(got, real)}
                rows.append({"metric": metric, "agent": agent, "track": track, "real": real,
                             "looks": looks})
    return rows


# --- the shape of learning: how long the episodes before the first full one lasted ---

def _task1_runs(folder: Path) -> list[dict]:
    """The folder's Task 1 run JSONs (an unreadable one is skipped: the tables note it)."""
    runs = []
    for p in sorted((folder / task1.TASK / "runs").glob("*.json")):
        try:
            runs.append(json.loads(p.read_text()))
        except (OSError, ValueError):
            continue
    return runs


def _all_lengths(run: dict) -> list[int]:
    """Every episode's length (driving steps), from the run's cumulative steps."""
    cum = [0, *run["result"]["cumulative_steps"]]
    return [b - a for a, b in zip(cum, cum[1:])]


def episode_lengths(run: dict) -> tuple[list[int], bool]:
    """A run's episode lengths (driving steps) before its first full episode, and whether it
    got there (if not: every episode it drove)."""
    lengths = _all_lengths(run)
    for i, ret in enumerate(run["result"]["returns"]):
        if ret >= FULL_RETURN:
            return lengths[:i], True
    return lengths, False


def _shape_of(runs: list[dict]) -> dict:
    """Per (agent, track): per seed, the longest episode before the first full one and how
    many grew (>= GROWN_STEPS); and whether that seed learnt gradually."""
    cells: dict = {}
    for run in runs:
        lengths, reached = episode_lengths(run)
        grown = sum(n >= GROWN_STEPS for n in lengths)
        cells.setdefault((run["agent"], run["track"]), []).append({
            "seed": run["seed"], "reached": reached, "longest": max(lengths, default=0),
            "grown": grown, "gradual": reached and grown >= GRADUAL_EPISODES})
    return {key: sorted(seeds, key=lambda c: c["seed"]) for key, seeds in cells.items()}


def shape_rows(shapes: dict[str, dict]) -> list[dict]:
    """Per agent and track, per look (label -> ``_shape_of``): the longest earlier episode
    (median over the seeds that got there) and each seed's "longest / grown" pair."""
    keys = sorted({k for s in shapes.values() for k in s})
    rows = []
    for agent, track in keys:
        looks = {}
        for label, shape in shapes.items():
            seeds = shape.get((agent, track))
            if not seeds:
                looks[label] = "-"
                continue
            got = [c["longest"] for c in seeds if c["reached"]]
            med = "never" if not got else _num(float(np.median(got)))
            each = ", ".join(f"{c['longest']}/{c['grown']}" + ("" if c["reached"] else " never")
                             for c in seeds)
            looks[label] = f"{med} ({each})"
        rows.append({"agent": agent, "track": track, "looks": looks})
    return rows


def _stuck_of(runs: list[dict]) -> dict:
    """Per (agent, track): per seed, (longest stuck streak, median share of steps with the
    steering at its bound); runs from before ends were recorded are left out."""
    cells: dict = {}
    for run in runs:
        st = run["result"].get("stuck")
        if st:
            cells.setdefault((run["agent"], run["track"]), []).append(
                (run["seed"], st["longest_streak"], st["median_saturated_steering"]))
    return {key: sorted(seeds) for key, seeds in cells.items()}


def _stuck_text(streaks: list[int], saturated: list[float | None]) -> str:
    sat = [x for x in saturated if x is not None]
    bound = f"; steering at its bound {100 * float(np.median(sat)):.0f}%" if sat else ""
    return f"max {max(streaks)} ({', '.join(map(str, streaks))}){bound}"


def stuck_rows(stucks: dict[str, dict]) -> list[dict]:
    """Per agent and track: the real car's Dreamer runs (its logs) and each look's seeds, as
    the longest streak of episodes ending at the same spot (max, then each run) and the
    median episode's share of steps with the steering at its bound."""
    real = stuck.real_stuck()
    keys = sorted({k for s in stucks.values() for k in s} | {("dreamer", t) for t in real})
    rows = []
    for agent, track in keys:
        runs = real.get(track, []) if agent == "dreamer" else []
        looks: dict[str, str] = {}
        for label, cells in stucks.items():
            seeds = cells.get((agent, track))
            looks[label] = "-" if not seeds else _stuck_text(
                [s[1] for s in seeds], [s[2] for s in seeds])
        rows.append({"agent": agent, "track": track, "looks": looks,
                     REAL: _stuck_text([r["longest_streak"] for r in runs],
                                       [r["median_saturated_steering"] for r in runs])
                     if runs else "-"})
    return rows


def _gradual(v: dict) -> tuple:
    """Holds when most finished Dreamer and SAC runs of the look learnt gradually."""
    shape = v.get("shape")
    if not shape:
        return None, False, ""
    seeds = [c for (a, _), cs in shape.items() if a in paper.TASK2_COLUMN for c in cs
             if c["reached"]]
    if not seeds:
        return None, False, ""
    n = sum(c["gradual"] for c in seeds)
    complete = all((a, t) in shape for a in paper.TASK2_COLUMN for t in L2D_TRACKS)
    return 2 * n > len(seeds), complete, (f"{n} of {len(seeds)} runs had >= {GRADUAL_EPISODES} "
                                      f"episodes of >= {GROWN_STEPS} steps before the first "
                                      "full one")


# --- the paper's orderings, as checks on a "view" of one source (the real car or a look) ---

def _t1_view(summary: dict | None, seeds: dict[str, list[int]]) -> dict | None:
    if not summary or not summary.get("table"):
        return None
    return {(c["agent"], c["track"]): {
        "median": c["steps_to_first_full"]["median"],
        "reached": c["steps_to_first_full"]["reached"],
        "done": set(seeds.get(c["agent"], [])) <= set(c["seeds"])} for c in summary["table"]}


def _t2_view(summary: dict | None, seeds: dict[str, list[int]]) -> dict | None:
    if not summary or not summary.get("tables"):
        return None
    view = {}
    for agent, rows in summary["tables"].items():
        for train, cells in rows.items():
            tests = {t: c for t, c in cells.items() if t != "extra_episodes"}
            view[(agent, train)] = {
                "pct": {t: c["mean_pct"] for t, c in tests.items()},
                "done": set(tests) == set(L2D_TRACKS) and all(
                    set(seeds.get(agent, [])) <= set(c["seeds"]) for c in tests.values())}
    return view


def _t3_view(summary: dict | None) -> dict | None:
    if not summary or not summary.get("table"):
        return None
    return {row["driver"]: row["mean_lap_s"] for row in summary["table"]}


def real_view() -> dict:
    """The real car's numbers in the same shape as a look's, so one check reads both."""
    t1 = {(a, t): {"median": med, "reached": paper.RUNS - never, "done": True}
          for a, tracks in paper.TASK1_STEPS.items() for t, (med, _, _, never) in tracks.items()}
    t2 = {(a, train): {"pct": {t: pair[i] for t, pair in row.items()}, "done": True}
          for a, i in paper.TASK2_COLUMN.items() for train, row in paper.TASK2.items()}
    return {"t1": t1, "t2": t2, "t3": dict(paper.LAPS)}


def _inf(v: float | None) -> float:
    return float("inf") if v is None else v


def _dreamer_beats_sac(v: dict) -> tuple:
    t1 = v["t1"] or {}
    pairs = [(t, t1.get(("dreamer", t)), t1.get(("sac", t))) for t in L2D_TRACKS]
    have = [(t, d, s) for t, d, s in pairs if d and s]
    if not have:
        return None, False, _so_far(t1, ("dreamer", "sac"))
    holds = all(_inf(d["median"]) < _inf(s["median"]) for _, d, s in have)
    complete = len(have) == len(L2D_TRACKS) and all(d["done"] and s["done"] for _, d, s in have)
    return holds, complete, ", ".join(f"T{t} {_fmt(d['median'])} vs {_fmt(s['median'])}"
                                      for t, d, s in have)


def _so_far(t1: dict, agents: tuple[str, ...]) -> str:
    """What there is of the agents' cells while a check cannot decide yet ("": nothing)."""
    return ", ".join(f"{a} T{t} {_fmt(c['median'])}" for (a, t), c in sorted(t1.items())
                     if a in agents)


def _fmt(v: float | None) -> str:
    return "never" if v is None else _num(v)


def _track1_easiest(v: dict) -> tuple:
    t1 = v["t1"] or {}
    cells = {t: t1[("dreamer", t)] for t in L2D_TRACKS if ("dreamer", t) in t1}
    if "1" not in cells or len(cells) < 2:
        return None, False, _so_far(t1, ("dreamer",))
    holds = all(_inf(cells["1"]["median"]) < _inf(c["median"])
                for t, c in cells.items() if t != "1")
    complete = len(cells) == len(L2D_TRACKS) and all(c["done"] for c in cells.values())
    return holds, complete, ", ".join(f"T{t} {_fmt(c['median'])}" for t, c in cells.items())


def _pixels_never_learn(v: dict) -> tuple:
    """Definitive "no" as soon as one seed got there; "yes" only once every run is done."""
    cells = {t: c for (a, t), c in (v["t1"] or {}).items() if a == "sac-pixels"}
    if not cells:
        return None, False, ""
    learnt = sum(c["reached"] for c in cells.values())
    complete = learnt > 0 or (len(cells) == len(L2D_TRACKS)
                              and all(c["done"] for c in cells.values()))
    return learnt == 0, complete, f"{learnt} run(s) reached a full episode"


def _fails_off_track(v: dict) -> tuple:
    """Per paper agent, its lowest % off its training track; holds when every one is < 50."""
    t2 = v["t2"] or {}
    lowest = {}
    for agent in paper.TASK2_COLUMN:
        off = [(pct, train, t) for (a, train), c in t2.items() if a == agent
               for t, pct in c["pct"].items() if t != train]
        if off:
            lowest[agent] = min(off)
    if not lowest:
        return None, False, ""
    complete = len(lowest) == len(paper.TASK2_COLUMN) and all(
        (a, train) in t2 and t2[(a, train)]["done"]
        for a in paper.TASK2_COLUMN for train in L2D_TRACKS)
    return (all(p < 50 for p, _, _ in lowest.values()), complete,
            ", ".join(f"{a} {p:.0f} % (T{tr}→T{t})" for a, (p, tr, t) in lowest.items()))


def _sac_then_dreamer(v: dict) -> tuple:
    t3 = v["t3"]
    if not t3:
        return None, False, ""
    order = sorted(t3, key=lambda d: (_inf(t3[d]), d))
    holds = order[:2] == ["sac", "dreamer"]
    return holds, set(DRIVERS) <= set(t3), " < ".join(
        f"{d} {'no lap' if t3[d] is None else f'{t3[d]:.2f}'}" for d in order)


#: (the paper's statement, its check, the real column where the check cannot read it)
CHECKS: list[tuple[str, Callable[[dict], tuple], str | None]] = [
    ("Task 1: Dreamer needs fewer steps than SAC+VAE on every track", _dreamer_beats_sac, None),
    ("Task 1: Track 1 is the easiest for Dreamer (fewest steps)", _track1_easiest, None),
    ("Task 1: learning is gradual, episodes grow longer over many episodes before the first "
     f"full one (a run with >= {GRADUAL_EPISODES} episodes of >= {GROWN_STEPS} steps before "
     "it; most Dreamer and SAC runs)", _gradual,
     "yes (L2D_FACTS: the real car's episodes grow longer over many episodes)"),
    ("Task 1: SAC from pixels does not learn within the budget", _pixels_never_learn,
     "yes (the paper's sim finding; not tried on the real car)"),
    ("Task 2: a policy trained on one track fails on others (below 50 % somewhere off its "
     "training track; SAC+VAE and Dreamer)", _fails_off_track, None),
    ("Task 3: SAC+VAE is fastest, then Dreamer", _sac_then_dreamer, None),
]


def _verdict(result: tuple) -> str:
    holds, complete, detail = result
    if holds is None:  # nothing to read, or too little to decide
        return f"not yet (so far {detail})" if detail else "not run"
    word = "yes" if holds else "no"
    return f"{word} ({detail})" if complete else f"not yet (so far {word}: {detail})"


def checks(views: dict[str, dict]) -> list[dict]:
    """Each ordering, per source (views: label -> view, the real car's included)."""
    out = []
    for claim, check, real_text in CHECKS:
        row: dict[str, Any] = {"claim": claim,
                               REAL: real_text or _verdict(check(views[REAL])), "looks": {}}
        for label, view in views.items():
            if label != REAL:
                row["looks"][label] = _verdict(check(view))
        out.append(row)
    return out


def task2_rows(t2s: dict[str, dict | None], seeds: dict[str, list[int]]) -> list[dict]:
    """Per agent and training track: % of max return driven on T1 / T2 / T3, per source."""
    views = {label: _t2_view(s, seeds) for label, s in t2s.items()}
    agents = sorted(set(AGENTS) | {a for v in views.values() if v for a, _ in v})
    real = real_view()["t2"]
    rows = []
    for agent in agents:
        for train in L2D_TRACKS:
            looks = {label: _t2_text(v, agent, train, len(seeds.get(agent, [])))
                     for label, v in views.items()}
            r = real.get((agent, train))
            rows.append({"agent": agent, "train": train, "looks": looks,
                         REAL: " / ".join(f"{r['pct'][t]:g}" for t in L2D_TRACKS) if r
                         else "not run on the real car"})
    return rows


def _t2_text(view: dict | None, agent: str, train: str, n_seeds: int) -> str:
    if view is None:
        return "not run"
    cell = view.get((agent, train))
    if cell is None:
        return "-"
    text = " / ".join(f"{cell['pct'][t]:.0f}" if t in cell["pct"] else "-" for t in L2D_TRACKS)
    return text if cell["done"] else f"{text} (not all {n_seeds} seeds)"


def task3_rows(t3s: dict[str, dict | None]) -> list[dict]:
    """Per driver: the mean flying lap on Track 1, per source (paper's expert: a human)."""
    tables = {label: {r["driver"]: r for r in s["table"]} if s and s.get("table") else None
              for label, s in t3s.items()}
    drivers = list(DRIVERS) + sorted({d for t in tables.values() if t for d in t} - set(DRIVERS))
    rows = []
    for d in drivers:
        looks = {}
        for label, table in tables.items():
            row = (table or {}).get(d)
            looks[label] = "not run" if table is None else _t3_text(row)
        real = paper.LAPS.get(d)
        rows.append({"driver": d, "looks": looks, REAL: "-" if real is None else f"{real:.2f}"})
    return rows


def _t3_text(row: dict | None) -> str:
    if row is None:
        return "-"
    lap = "no lap" if row["mean_lap_s"] is None else f"{row['mean_lap_s']:.2f}"
    return f"{lap} ({row['completed']} runs did all their laps)"


def _runs(summary: dict | None) -> int | None:
    return None if summary is None else summary.get("runs", 0)


def compare(folders: dict[str, Path]) -> dict:
    """label -> results folder: every table and check of the comparison, as JSON-able data
    (``render_compare`` writes it as Markdown)."""
    folders = {label: Path(f) for label, f in folders.items()}
    notes: dict[str, list[str]] = {label: [] for label in folders}
    sums: dict[str, dict[str, dict | None]] = {}
    for suite in (task1, task2, task3):
        sums[suite.TASK] = {}
        for label, folder in folders.items():
            summary, note = _summary(folder, suite)
            sums[suite.TASK][label] = summary
            notes[label] += [note] if note else []
    seeds = _expected_seeds(sums["task1"])
    shapes = {label: _shape_of(_task1_runs(folder)) for label, folder in folders.items()}
    views = {REAL: real_view()} | {
        label: {"t1": _t1_view(sums["task1"][label], seeds),
                "t2": _t2_view(sums["task2"][label], seeds),
                "t3": _t3_view(sums["task3"][label]),
                "shape": shapes[label]} for label in folders}
    made = {label: _provenance(folder) for label, folder in folders.items()}
    sources = {label: {"folder": str(folder), "looks": made[label][0], "notes": notes[label],
                       "commits": made[label][1],
                       "runs": {task: _runs(by[label]) for task, by in sums.items()}}
               for label, folder in folders.items()}
    return {"sources": sources, "seeds": seeds, "task1": task1_rows(sums["task1"], seeds),
            "checks": checks(views), "shape": shape_rows(shapes),
            "stuck": stuck_rows({label: _stuck_of(_task1_runs(folder))
                                 for label, folder in folders.items()}),
            "task2": task2_rows(sums["task2"], seeds),
            "task3": task3_rows(sums["task3"])}


def _sources_text(result: dict) -> list[str]:
    """Which look each folder is, read from its run JSONs (not from its label)."""
    parts = []
    for label, src in result["sources"].items():
        looks = src["looks"]
        look = ("no runs yet" if not looks else
                ", ".join(f"{k} ({n} runs)" for k, n in sorted(looks.items())))
        mixed = " (mixed looks!)" if len(looks) > 1 else ""
        tasks = ", ".join(f"Task {t[-1]}: " + ("not run" if n is None else f"{n} runs")
                          for t, n in src["runs"].items())
        made = ", ".join(f"{a} at {' + '.join(c)}" for a, c in src["commits"].items())
        parts.append(f"**{label}** = `{src['folder']}`, sim look {look}{mixed}; {tasks}"
                     + (f" (commits: {made})" if made else ""))
    notes = [f"- {label}: {n}" for label, src in result["sources"].items()
             for n in src["notes"]]
    return ["The real car (the paper's public logs, L2D_FACTS \"Results to beat\": medians of "
            f"{paper.RUNS} runs per track) beside the simulator: " + "; ".join(parts) + ". "
            "A run JSON without a \"look\" key is from before the room look existed, so it "
            "drove the clean look.", "", *notes, *([""] if notes else [])]


def _table(head: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(head) + " |", "|" + "---|" * len(head),
            *("| " + " | ".join(r) + " |" for r in rows), ""]


def _task1_md(result: dict, labels: list[str]) -> list[str]:
    lines = ["## Task 1: to the first full episode", "",
             "Median over the seeds that got there (each seed in brackets: >N not within its "
             "N driving steps, - not run yet); look / real: the look's median over the real "
             "car's. The facts give no real-car disengagement counts (only: SAC+VAE needed "
             "about twice as many as Dreamer) and Dreamer's episodes only as 9-20 over all "
             "tracks.", ""]
    head = ["agent", "track", "real car"] + [h for lb in labels for h in (lb, f"{lb} / real")]
    for metric in METRICS:
        rows = [[r["agent"], f"T{r['track']}", r["real"]["text"]]
                + [x for lb in labels for x in (r["looks"][lb]["text"], r["looks"][lb]["ratio"])]
                for r in result["task1"] if r["metric"] == metric]
        lines += [f"### {metric} to the first full episode", "", *_table(head, rows)]
    labels_head = ["agent", "track", *labels]
    shape = [[r["agent"], f"T{r['track']}", *(r["looks"][lb] for lb in labels)]
             for r in result["shape"]]
    lines += ["### the shape of learning: episodes before the first full one", "",
              "The longest episode before the first full one, in driving steps (median over "
              "the seeds that got there); each seed as longest / how many episodes lasted "
              f">= {GROWN_STEPS} steps (10 s; a random policy lasts 52-87 steps on the real "
              "car). The real car's logs are not in the facts beyond their first 5 episodes; "
              "the facts say its episodes grow longer over many episodes before the first "
              "full one.", "", *_table(labels_head, shape)]
    stuck_md = [[r["agent"], f"T{r['track']}", r[REAL], *(r["looks"][lb] for lb in labels)]
                for r in result["stuck"]]
    lines += ["### stuck runs: episodes in a row ending at the same spot", "",
              "Per run, the longest streak of consecutive disengagements ending within "
              f"{ends.STEPS_APART} steps and {ends.METRES_APART} m of each other "
              "(`trainer/stuck.py`); max over the runs, then each run; and the median episode's "
              f"share of steps with the steering at its bound (|a| > {ends.SATURATED}). "
              "The real car: its Dreamer runs (the authors' logs), which steered at full lock "
              "on about half the steps of every episode, full ones too.", "",
              *_table(["agent", "track", "real car", *labels], stuck_md)]
    if result.get("figure"):
        lines += [f"![episode lengths vs driving steps, every run]({result['figure']})", ""]
    return lines


def render_compare(result: dict) -> str:
    """``compare``'s result as one Markdown page."""
    labels = list(result["sources"])
    checks_md = _table(["the paper's ordering", "real car", *labels],
                       [[c["claim"], c[REAL], *(c["looks"][lb] for lb in labels)]
                        for c in result["checks"]])
    t2 = _table(["agent", "trained on", "real car (SAC+VAE or Dreamer)", *labels],
                [[r["agent"], f"T{r['train']}", r[REAL], *(r["looks"][lb] for lb in labels)]
                 for r in result["task2"]])
    t3 = _table(["driver", "real car (expert: a human)", *labels],
                [[r["driver"], r[REAL], *(r["looks"][lb] for lb in labels)]
                 for r in result["task3"]])
    return "\n".join(
        ["# L2D: the real car and the sim looks side by side", "", *_sources_text(result),
         "## The paper's orderings", "", "yes / no once every cell it reads is finished; "
         "\"not yet\": some are still running (so far: what the finished ones say).", "",
         *checks_md, *_task1_md(result, labels),
         "## Task 2: % of the maximum return driven on T1 / T2 / T3", "",
         "Mean over the episodes of all seeds; the real car: the paper's SAC+VAE row for sac, "
         "Dreamer's for dreamer.", "", *t2,
         "## Task 3: mean flying lap on Track 1, seconds", "", *t3])


def curves_figure(folders: dict[str, Path], path: Path) -> Path | None:
    """Every Task 1 run's episode lengths against the driving steps before each (so a first
    full episode sits at its run's steps to the first full episode), one panel per
    agent and track, one colour per look, the real car's median (and range) of steps to the
    first full episode as a dashed line (and band). None: no Task 1 runs to draw."""
    runs = {label: _task1_runs(f) for label, f in folders.items()}
    agents = [a for a in AGENTS if any(r["agent"] == a for rs in runs.values() for r in rs)]
    if not agents:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(agents), len(L2D_TRACKS), dpi=100, squeeze=False,
                             figsize=(4.2 * len(L2D_TRACKS), 3.0 * len(agents)), sharey=True)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, agent in enumerate(agents):
        for j, track in enumerate(L2D_TRACKS):
            ax = axes[i][j]
            real = paper.TASK1_STEPS.get(agent, {}).get(track)
            if real:
                ax.axvspan(real[1] / 1000, real[2] / 1000, color="0.9")
                ax.axvline(real[0] / 1000, color="k", ls="--", lw=1)
            for c, (label, rs) in enumerate(runs.items()):
                for k, run in enumerate(r for r in rs if (r["agent"], r["track"]) == (agent,
                                                                                     track)):
                    lengths = _all_lengths(run)
                    ax.plot(np.cumsum([0, *lengths])[:-1] / 1000, lengths, ".-",
                            color=colours[c % len(colours)], lw=0.8, ms=3, alpha=0.8,
                            label=label if k == 0 else None)
            ax.axhline(GROWN_STEPS, color="0.6", lw=0.6, ls=":")
            ax.set_title(f"{agent}, Track {track}", fontsize=9)
            if i == len(agents) - 1:
                ax.set_xlabel("driving steps before the episode (k)")
            if j == 0:
                ax.set_ylabel("episode length (steps)")
    axes[0][0].legend(fontsize=8, title="sim look (dashed: real car median)",
                      title_fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def write_compare(folders: dict[str, Path], out_md: str | Path) -> dict:
    """Compare the folders and write the Markdown page (and its figure, beside it: the same
    name with ``_curves.png``) to ``out_md``; returns the data."""
    result = compare(folders)
    out_md = Path(out_md)
    out_md.parent.mkdir(parents=True, exist_ok=True)
    figure = curves_figure(folders, out_md.with_name(out_md.stem + "_curves.png"))
    if figure is not None:
        result["figure"] = figure.name
    out_md.write_text(render_compare(result))
    return result | {"out": str(out_md)}
