"""``compare``'s result as one Markdown page: where each column comes from, the orderings,
Task 1 (with the shape of learning and stuck runs), Task 2 and Task 3; "-" for a missing cell,
"not run" for a missing task, "not yet" for an ordering whose cells are not all finished."""

from __future__ import annotations

from ...trainer import stuck as ends
from .. import paper
from .common import REAL
from .shape import GROWN_STEPS
from .task1_cells import METRICS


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
