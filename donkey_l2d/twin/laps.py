"""The track's centerline from driven laps: split, drift-aligned, median, smoothed.

Why each step (the method of the shipped ``sim/data/l2d_tracks.json``):
- Laps are cut where the car crosses the start line (through the start, across the initial
  direction of travel) in the driving direction near the start, after most of a lap: a
  radius test around the start point alone misses laps whose line passes 0.2-0.5 m away.
- The T265 drifts 0.06-0.1 m a lap, so every lap is rigidly ICP-aligned to the median shape;
  a translation to the start point instead makes it worse (the crossings are the driven line).
- The frame is anchored so that the first laps of the episodes (least drift) need no
  correction on average: the start pose stays where the car stood.
- The median lateral offset per normalized arclength resists laps that cut a corner once;
  a closed Fourier series (order 12) keeps sharp bends and drops the laps' wiggles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .drives import Drive
from .geometry import (
    closed_length,
    fourier_smooth,
    icp,
    left_normals,
    project,
    resample_closed,
    travelled,
)
from .jackknife import jackknife_se

#: start-line crossings farther than this from the start are another part of the loop
LAP_RADIUS_M = 0.8
#: the shortest lap a first pass accepts (a full-lock circle of the L2D car is ~3.1 m)
MIN_LAP_M = 2.0
#: the second pass needs this share of the first pass's median lap before a crossing counts
MIN_LAP_SHARE = 0.6
#: laps whose length is off the median by more than this share are not laps of the track
LAP_LENGTH_TOL = 0.2
#: a pose step longer than this (m, 20 Hz) is a tracker jump, not driving
JUMP_M = 0.3
SAMPLES = 256
FOURIER_ORDER = 12
ALIGN_ROUNDS = 3
#: the fewest laps a centerline is fitted from
MIN_LAPS = 2


@dataclass(frozen=True)
class Lap:
    episode: int  #: index of its drive
    index: int  #: 0 = the episode's first lap (from the start)
    points: np.ndarray  #: (n, 2), start-line crossing to start-line crossing


def start_heading(xy: np.ndarray) -> float | None:
    """Direction of travel between 0.05 m and 0.30 m driven (the shipped definition):
    the car's heading at rest is not in every tub, and the first centimetres are noise."""
    s = travelled(xy)
    if s[-1] < 0.3:
        return None
    i0, i1 = int(np.argmax(s >= 0.05)), int(np.argmax(s >= 0.30))
    d = xy[i1] - xy[i0]
    return math.atan2(d[1], d[0]) if np.isfinite(d).all() else None


def _crossings(xy: np.ndarray, heading: float) -> list[tuple[float, np.ndarray]]:
    """(index, point) where the car crosses the start line forwards within LAP_RADIUS_M."""
    fwd = np.array([math.cos(heading), math.sin(heading)])
    rel = xy - xy[0]
    a, side = rel @ fwd, rel @ np.array([-fwd[1], fwd[0]])
    out = []
    for i in np.nonzero((a[:-1] < 0) & (a[1:] >= 0))[0]:
        w = -a[i] / (a[i + 1] - a[i])
        if abs(side[i] + w * (side[i + 1] - side[i])) <= LAP_RADIUS_M:
            out.append((i + w, xy[i] + w * (xy[i + 1] - xy[i])))
    return out


def split_laps(xy: np.ndarray, heading: float, min_lap: float) -> list[np.ndarray]:
    """The whole laps of one episode, the first from the start point."""
    s = travelled(xy)
    cuts: list[tuple[float, np.ndarray]] = [(0.0, xy[0])]
    for at, point in _crossings(xy, heading):
        if np.interp(at, np.arange(len(s)), s) - np.interp(cuts[-1][0], np.arange(len(s)), s) \
                >= min_lap:
            cuts.append((at, point))
    laps = []
    for (a, pa), (b, pb) in zip(cuts[:-1], cuts[1:]):
        inner = xy[int(math.floor(a)) + 1: int(math.floor(b)) + 1]
        laps.append(np.vstack([pa, inner, pb]))
    return laps


def _clean(lap: np.ndarray) -> bool:
    return bool(np.isfinite(lap).all() and np.hypot(*np.diff(lap, axis=0).T).max() < JUMP_M)


def find_laps(drives: list[Drive]) -> tuple[list[Lap], dict[str, Any]]:
    """Every clean whole lap of the drives, and how many were found and rejected why."""
    heads = [start_heading(d.xy) for d in drives]
    def cut(min_lap: float) -> list[Lap]:
        return [Lap(e, i, lap) for e, (d, h) in enumerate(zip(drives, heads)) if h is not None
                for i, lap in enumerate(split_laps(d.xy, h, min_lap))]
    first = [lap for lap in cut(MIN_LAP_M) if _clean(lap.points)]
    if not first:
        return [], {"n_laps_found": 0}
    found = cut(MIN_LAP_SHARE * float(np.median([travelled(x.points)[-1] for x in first])))
    clean = [lap for lap in found if _clean(lap.points)]
    lengths = np.array([travelled(lap.points)[-1] for lap in clean])
    median = float(np.median(lengths)) if len(lengths) else math.nan
    kept = [lap for lap, n in zip(clean, lengths) if abs(n / median - 1.0) <= LAP_LENGTH_TOL]
    return kept, {"n_laps_found": len(found), "n_laps_used": len(kept),
                  "rejected": {"pose_jump_or_gap": len(found) - len(clean),
                               "length": len(clean) - len(kept)},
                  "lap_length_median_m": round(median, 4)}


def _profile(lap: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """The lap's lateral offset from ``ref`` at each of ref's (evenly spaced) points."""
    sigma, lateral = project(lap, ref)
    order = np.argsort(sigma)
    grid = np.arange(len(ref)) / len(ref)
    return np.interp(grid, sigma[order], lateral[order], period=1.0)


def _median_curve(ref: np.ndarray, profiles: np.ndarray) -> np.ndarray:
    return ref + np.median(profiles, axis=0)[:, None] * left_normals(ref)


@dataclass
class _Aligned:
    laps: list[np.ndarray]  #: resampled, aligned
    transforms: list[tuple[np.ndarray, np.ndarray]]  #: each lap's correction (rotation, shift)

    @property
    def rotations(self) -> list[float]:
        return [math.atan2(rot[1, 0], rot[0, 0]) for rot, _ in self.transforms]

    @property
    def shifts(self) -> list[np.ndarray]:
        return [shift for _, shift in self.transforms]


def _align(laps: list[np.ndarray], ref: np.ndarray, before: _Aligned | None) -> _Aligned:
    dense = resample_closed(ref, 4 * len(ref))
    starts = before.transforms if before else [None] * len(laps)
    moves = [icp(lap, dense, start) for lap, start in zip(laps, starts)]
    return _Aligned([lap @ rot.T + shift for lap, (rot, shift) in zip(laps, moves)], moves)


def _anchor(aligned: _Aligned, first: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """The mean correction of the first laps, as (rotation, shift), to undo."""
    angle = float(np.mean([aligned.rotations[i] for i in first]))
    shift = np.mean([aligned.shifts[i] for i in first], axis=0)
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]]), shift


def _start_at_origin(curve: np.ndarray) -> np.ndarray:
    """Evenly resampled, starting at the projection of the start pose (the origin)."""
    dense = resample_closed(curve, 8 * len(curve))
    sigma, _ = project(np.zeros((1, 2)), dense)
    return resample_closed(np.roll(dense, -int(round(sigma[0] * len(dense))), axis=0),
                           len(curve))


@dataclass
class Centerline:
    points: np.ndarray  #: (SAMPLES, 2), from the start's projection, driving direction
    laps: list[np.ndarray]  #: the laps, aligned, in the centerline's frame
    corrections: dict[str, Any]
    jackknife_m: np.ndarray  #: standard error of each centerline point
    length_se_m: float


def fit_centerline(laps: list[Lap], order: int = FOURIER_ORDER) -> Centerline:
    """The centerline of the laps (see the module's docstring for why each step)."""
    if len(laps) < MIN_LAPS:
        raise ValueError(f"found {len(laps)} whole lap(s); a centerline needs at least "
                         f"{MIN_LAPS}: drive two or three laps from the start at a steady speed")
    raw = [resample_closed(lap.points, SAMPLES) for lap in laps]
    ref = fourier_smooth(np.median(np.stack(raw), axis=0), order)
    aligned = None
    for _ in range(ALIGN_ROUNDS):
        aligned = _align(raw, resample_closed(ref, SAMPLES), aligned)
        base = resample_closed(ref, SAMPLES)
        profiles = np.stack([_profile(lap, base) for lap in aligned.laps])
        ref = fourier_smooth(_median_curve(base, profiles), order)
    assert aligned is not None, "ALIGN_ROUNDS >= 1"
    first = [i for i, lap in enumerate(laps) if lap.index == 0] or list(range(len(laps)))
    rot, shift = _anchor(aligned, first)

    def undo(p: np.ndarray) -> np.ndarray:  # inverse of p -> rot p + shift
        return (p - shift) @ rot

    jack, jack_len = _jackknife(base, profiles, [lap.episode for lap in laps], order)
    return Centerline(points=_start_at_origin(undo(ref)), laps=[undo(p) for p in aligned.laps],
                      corrections=_corrections(aligned, laps), jackknife_m=jack,
                      length_se_m=jack_len)


def _jackknife(base: np.ndarray, profiles: np.ndarray, episodes: list[int], order: int
               ) -> tuple[np.ndarray, float]:
    """Delete-a-group jackknife standard errors of each centerline point and of the length;
    groups are episodes (laps of one episode share its drift) or, from under three, laps."""
    keys = np.array(episodes) if len(set(episodes)) >= 3 else np.arange(len(profiles))
    groups = np.array_split(np.unique(keys), min(10, len(np.unique(keys))))
    curves = np.stack([fourier_smooth(_median_curve(base, profiles[~np.isin(keys, g)]), order)
                       for g in groups])
    per_axis = jackknife_se(curves)  # (points, 2): the x and y errors of each point
    lengths = np.array([closed_length(c) for c in curves])
    return np.hypot(per_axis[:, 0], per_axis[:, 1]), float(jackknife_se(lengths))


def _corrections(aligned: _Aligned, laps: list[Lap]) -> dict[str, Any]:
    rot = np.degrees(np.abs(aligned.rotations))
    shift = np.linalg.norm(np.array(aligned.shifts), axis=1)
    return {"median_abs_rot_deg": round(float(np.median(rot)), 3),
            "p90_abs_rot_deg": round(float(np.percentile(rot, 90)), 3),
            "median_trans_m": round(float(np.median(shift)), 4),
            "p90_trans_m": round(float(np.percentile(shift, 90)), 4),
            "n_laps": len(laps)}


def residuals(line: Centerline) -> dict[str, Any]:
    """Each aligned lap's distance to the fitted line (median and p90 per lap, then their
    median and worst over laps) and the laps' signed lateral spread about it."""
    lateral = [project(lap, line.points)[1] for lap in line.laps]
    med = np.array([np.median(np.abs(x)) for x in lateral])
    p90 = np.array([np.percentile(np.abs(x), 90) for x in lateral])
    every = np.concatenate(lateral)
    mad = float(np.median(np.abs(every - np.median(every))))
    return {"lap_median_dist_m": {"median": _r(np.median(med)), "max": _r(med.max())},
            "lap_p90_dist_m": {"median": _r(np.median(p90)), "max": _r(p90.max())},
            "lateral_spread_m": {"std": _r(every.std()), "robust_sigma_mad": _r(1.4826 * mad),
                                 "mean": _r(every.mean()),
                                 "p99_abs": _r(np.percentile(np.abs(every), 99))}}


def start_pose(drives: list[Drive], line: np.ndarray) -> dict[str, Any]:
    """The start pose: the episodes' origin, facing their median direction of travel."""
    heads = np.array([h for d in drives if (h := start_heading(d.xy)) is not None])
    if not len(heads):
        raise ValueError("no drive moved 0.3 m from its start: no start pose")
    med = float(np.median(heads))
    _, off = project(np.zeros((1, 2)), line)
    tangent = line[1] - line[0]
    se = 1.2533 * float(heads.std(ddof=1)) / math.sqrt(len(heads)) if len(heads) > 1 else None
    return {"x": 0.0, "y": 0.0, "heading_rad": round(med, 4),
            "heading_deg": round(math.degrees(med), 2),
            "heading_iqr_deg": [round(math.degrees(v), 1) for v in np.percentile(heads, [25, 75])],
            "heading_se_rad": None if se is None else round(se, 4),
            "n_episodes": len(heads),
            "heading_definition": "median over episodes of the direction of travel between "
                                  "0.05 m and 0.30 m driven after start",
            "signed_offset_from_centerline_m": round(float(off[0]), 4),
            "offset_sign": "+ = start pose lies left of the centerline",
            "centerline_heading_at_start_projection_rad":
                round(math.atan2(tangent[1], tangent[0]), 4)}


def _r(x: float | np.floating) -> float:
    return round(float(x), 4)


