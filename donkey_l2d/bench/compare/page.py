"""The comparison put together: :func:`compare` reads the folders and builds every table and
check as JSON-able data; :func:`write_compare` writes it as a Markdown page with its figure
beside it."""

from __future__ import annotations

from pathlib import Path

from .. import task1, task2, task3
from .common import REAL
from .figure import curves_figure
from .orderings import checks, real_view, t1_view, t2_view, t3_view
from .render import render_compare
from .shape import shape_of, shape_rows, stuck_of, stuck_rows
from .sources import expected_seeds, provenance, read_summary, task1_runs
from .task1_cells import task1_rows
from .task2_task3 import task2_rows, task3_rows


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
            summary, note = read_summary(folder, suite)
            sums[suite.TASK][label] = summary
            notes[label] += [note] if note else []
    seeds = expected_seeds(sums["task1"])
    shapes = {label: shape_of(task1_runs(folder)) for label, folder in folders.items()}
    views = {REAL: real_view()} | {
        label: {"t1": t1_view(sums["task1"][label], seeds),
                "t2": t2_view(sums["task2"][label], seeds),
                "t3": t3_view(sums["task3"][label]),
                "shape": shapes[label]} for label in folders}
    made = {label: provenance(folder) for label, folder in folders.items()}
    sources = {label: {"folder": str(folder), "looks": made[label][0], "notes": notes[label],
                       "commits": made[label][1],
                       "runs": {task: _runs(by[label]) for task, by in sums.items()}}
               for label, folder in folders.items()}
    return {"sources": sources, "seeds": seeds, "task1": task1_rows(sums["task1"], seeds),
            "checks": checks(views), "shape": shape_rows(shapes),
            "stuck": stuck_rows({label: stuck_of(task1_runs(folder))
                                 for label, folder in folders.items()}),
            "task2": task2_rows(sums["task2"], seeds),
            "task3": task3_rows(sums["task3"])}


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
