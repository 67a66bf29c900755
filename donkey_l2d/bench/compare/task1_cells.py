"""Task 1 to the first full episode, per agent, track and metric: the real car's cell (the
paper's facts) beside each look's median and per-seed values, and look / real."""

from __future__ import annotations

from .. import paper
from ..suite import L2D_TRACKS
from .common import AGENTS, num

METRICS = {"steps": "steps_to_first_full", "episodes": "episodes_to_first_full",
           "disengagements": "disengagements_to_first_full"}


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
            shown.append(num(by_seed[s][0]))
    med = stats["median"]
    done = len(set(cell["seeds"]) & set(seeds))
    head = "never" if med is None else num(med)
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
