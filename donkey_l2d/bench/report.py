"""``donkey-l2d bench report``: a results folder -> one Markdown page with the L2D tables and
figures, rendered from the JSON the suites wrote (never typed by hand). With ``--readme`` it
also replaces the README's block between the two ``l2d-results`` markers, so the README shows
the numbers of the committed results files; a test checks they agree.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from . import paper
from .meta import run_origins

BEGIN, END = "<!-- l2d-results:begin -->", "<!-- l2d-results:end -->"


def _load(out: Path, task: str) -> dict | None:
    path = out / task / f"{task}.json"
    return json.loads(path.read_text()) if path.exists() else None


def _fmt_counts(stats: dict, driven: list[int | None] | None = None) -> str:
    """Median (every seed); a seed that stopped at its budget shows as > its driven steps."""
    vals = stats["values"]
    if not vals:
        return "–"
    driven = driven or [None] * len(vals)
    shown = ", ".join((f">{d}" if d is not None else "–") if v is None else f"{v:g}"
                      for v, d in zip(vals, driven, strict=True))
    if stats["median"] is None:
        return f"none reached ({shown})"
    return f"**{stats['median']:g}** ({shown})"


def task1_section(out: Path, link: str) -> list[str]:
    t1 = _load(out, "task1")
    if not t1 or not t1["table"]:
        return []
    tracks = sorted({c["track"] for c in t1["table"]})
    agents = sorted({c["agent"] for c in t1["table"]})
    cells = {(c["agent"], c["track"]): c for c in t1["table"]}
    lines = ["### Task 1: driving steps to the first full episode (sim)", "",
             "Median over the seeds that got there (each seed's value in brackets; >N: not "
             "within the run's budget, after N steps). Episodes and disengagements before it "
             "below. Real car (paper logs) for comparison.", "",
             "| agent | " + " | ".join(f"Track {t}" for t in tracks)
             + " | real car, paper (T1 / T2 / T3) |",
             "|---|" + "---|" * len(tracks) + "---|"]
    for a in agents:
        row = [_fmt_counts(cells[(a, t)]["steps_to_first_full"],
                           cells[(a, t)].get("driving_steps")) if (a, t) in cells else "–"
               for t in tracks]
        lines.append(f"| {a} | " + " | ".join(row) + f" | {paper.task1_medians(a)} |")
    lines += ["", "| agent | " + " | ".join(f"T{t} episodes / disengagements" for t in tracks)
              + " |", "|---|" + "---|" * len(tracks)]
    for a in agents:
        row = []
        for t in tracks:
            c = cells.get((a, t))
            row.append("–" if c is None else
                       f"{_med(c['episodes_to_first_full'])} / "
                       f"{_med(c['disengagements_to_first_full'])}")
        lines.append(f"| {a} | " + " | ".join(row) + " |")
    lines += ["", f"![Task 1 return vs driving minutes]({link}task1/task1_returns.png)", ""]
    return lines


def _med(stats: dict) -> str:
    return "–" if stats["median"] is None else f"{stats['median']:g}"


def task2_section(out: Path, link: str) -> list[str]:
    t2 = _load(out, "task2")
    if not t2 or not t2["tables"]:
        return []
    lines = ["### Task 2: generalisation, % of the maximum return (sim)", "",
             "Each Task 1 policy, fixed and without exploration, drives 5 episodes per track; "
             "mean ± std over the episodes of all seeds. Before that, a run trains on (extra "
             "episodes, per seed) until its fixed policy drives a full episode on its own track "
             "(\"not yet\": still not after the most allowed). Paper (real car) as SAC+VAE / "
             "Dreamer.", "",
             "| agent | trained on | driven on T1 | driven on T2 | driven on T3 | extra episodes "
             "| paper T1 | paper T2 | paper T3 |", "|---|---|---|---|---|---|---|---|---|"]
    for agent, rows in sorted(t2["tables"].items()):
        for train, cells in sorted(rows.items()):
            got = [f"{cells[c]['mean_pct']:.0f} ± {cells[c]['std_pct']:.0f}" if c in cells
                   else "–" for c in ("1", "2", "3")]
            real = [f"{paper.TASK2[train][c][0]:g} / {paper.TASK2[train][c][1]:g}"
                     for c in ("1", "2", "3")]
            extra = ", ".join("not yet" if x is None else str(x)
                              for x in cells.get("extra_episodes", []))
            lines.append(f"| {agent} | T{train} | " + " | ".join(got) + f" | {extra} | "
                         + " | ".join(real) + " |")
    lines += ["", f"![Task 2 generalisation]({link}task2/task2_generalisation.png)", ""]
    return lines


def task3_section(out: Path, link: str) -> list[str]:
    t3 = _load(out, "task3")
    if not t3 or not t3["table"]:
        return []
    lines = ["### Task 3: mean flying lap time on Track 1, seconds (sim)", "",
             "5 flying laps with exploration off; the RL agents start from their Task 1 Track 1 "
             "weights and train with Task 3's reward until converged (3 full-length episodes "
             "within 5 %) or a budget. Our expert is the sim's scripted driver at Task 3's top "
             "speed (the paper's row is a human); imitation learnt from 10k of its steps.", "",
             "| driver | mean lap (s) | runs completing 5 laps | per run | Task 3 training | "
             "paper, real car |", "|---|---|---|---|---|---|"]
    for row in t3["table"]:
        mean = "–" if row["mean_lap_s"] is None else (
            f"**{row['mean_lap_s']:.2f}**" + (f" ± {row['std_lap_s']:.2f}"
                                              if row["std_lap_s"] is not None else ""))
        per = ", ".join("off" if r["mean_lap_s"] is None else f"{r['mean_lap_s']:.2f}"
                        for r in row["runs"])
        real = "" if row["paper_s"] is None else f"{row['paper_s']:.2f}"
        trained = "; ".join(r["training"] for r in row["runs"] if r.get("training")) or "–"
        lines.append(f"| {row['driver']} | {mean} | {row['completed']} | {per} | {trained} | "
                     f"{real} |")
    return lines + ["", f"![Task 3 training and lap times]({link}task3/task3.png)", ""]


def provenance(out: Path) -> list[str]:
    origins = [o for o in run_origins(out) if o is not None]
    commits = {o.commit for o in origins if o.commit}
    machines = {o.machine for o in origins if o.machine}
    return [f"Runs from commits {', '.join(sorted(commits)) or 'unknown'}; machines: "
            f"{'; '.join(sorted(machines)) or 'unknown'}.", ""]


COMMANDS = ["donkey-l2d bench task1 --agents dreamer,sac,sac-pixels --tracks 1,2,3 --seeds 3",
            "donkey-l2d bench task2 --agents dreamer,sac,sac-pixels --tracks 1,2,3 --seeds 3",
            "donkey-l2d bench task3 --agents sac,dreamer --seeds 1",
            "donkey-l2d bench report --readme README.md"]


def render(out: str | Path, link: str = "") -> str:
    """The Markdown of every suite found under ``out``; figure links prefixed by ``link``."""
    out = Path(out)
    body = task1_section(out, link) + task2_section(out, link) + task3_section(out, link)
    if not body:
        raise ValueError(f"no suite results under {out} (run `donkey-l2d bench task1` first)")
    cmds = ["Reproduce (a results folder per run; `--seeds 1 --max-steps 2000` for a quick "
            "look):", "", "```", *COMMANDS, "```", ""]
    return "\n".join(body + provenance(out) + cmds)


def write_report(out: str | Path, readme: str | Path | None = None) -> Path:
    from . import task1, task2, task3

    out = Path(out)
    for suite in (task1, task2, task3):  # the tables from the run files as they are now
        if (out / suite.TASK / "runs").is_dir():
            suite.aggregate(out)
    page = out / "REPORT.md"
    page.write_text("# L2D benchmark results\n\n" + render(out))
    if readme is not None:
        readme = Path(readme)
        text = readme.read_text()
        rel = _relative(out, readme.parent)
        block = f"{BEGIN}\n{render(out, link=rel)}\n{END}"
        if BEGIN not in text or END not in text:
            raise ValueError(f"{readme} has no {BEGIN} ... {END} block to fill")
        readme.write_text(re.sub(re.escape(BEGIN) + ".*?" + re.escape(END),
                                 lambda _: block, text, flags=re.S))
    return page


def readme_block(readme: str | Path) -> str:
    text = Path(readme).read_text()
    m = re.search(re.escape(BEGIN) + "\n(.*?)\n" + re.escape(END), text, flags=re.S)
    if m is None:
        raise ValueError(f"{readme} has no results block")
    return m.group(1)


def _relative(out: Path, base: Path) -> str:
    try:
        return str(out.resolve().relative_to(base.resolve())) + "/"
    except ValueError:
        return str(out.resolve()) + "/"
