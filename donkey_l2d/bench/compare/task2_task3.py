"""Task 2 (% of the maximum return driven on each track, per training track) and Task 3 (the
mean flying lap on Track 1) rows, per source: the real car's (the paper's) beside each look's."""

from __future__ import annotations

from .. import paper
from ..suite import L2D_TRACKS
from .common import AGENTS, DRIVERS, REAL
from .orderings import real_view, t2_view


def task2_rows(t2s: dict[str, dict | None], seeds: dict[str, list[int]]) -> list[dict]:
    """Per agent and training track: % of max return driven on T1 / T2 / T3, per source."""
    views = {label: t2_view(s, seeds) for label, s in t2s.items()}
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
