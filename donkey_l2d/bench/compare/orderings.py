"""The paper's orderings (Dreamer beats SAC+VAE, Track 1 is the easiest, ...) as checks on a
"view" of one source, the real car or a look: "yes" / "no" once every cell a check reads is
finished, "not yet" while some are still running, "not run" with nothing to read."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from .. import paper
from ..suite import L2D_TRACKS
from .common import DRIVERS, REAL, num
from .shape import GRADUAL_EPISODES, GROWN_STEPS


def t1_view(summary: dict | None, seeds: dict[str, list[int]]) -> dict | None:
    if not summary or not summary.get("table"):
        return None
    return {(c["agent"], c["track"]): {
        "median": c["steps_to_first_full"]["median"],
        "reached": c["steps_to_first_full"]["reached"],
        "done": set(seeds.get(c["agent"], [])) <= set(c["seeds"])} for c in summary["table"]}


def t2_view(summary: dict | None, seeds: dict[str, list[int]]) -> dict | None:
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


def t3_view(summary: dict | None) -> dict | None:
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
    return "never" if v is None else num(v)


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
