"""Track geometry: the three real L2D tracks and seeded random ones.

A track is a closed centerline (metres, CCW, starting at the projection of the start pose)
plus a width; the sim, the expert and the benchmarks all measure against the same object.
The real centerlines are the median *driven* lines of the L2D agents, fitted to the public
T265 logs (see ``data/l2d_tracks.json``), so sharp taped corners appear slightly rounded.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from importlib.resources.abc import Traversable

#: Width of the HSP 94186 Donkey car (L2D_FACTS: "a car about 0.2 m wide").
CAR_WIDTH_M = 0.20
#: The paper's tracks are twice as wide as the car.
DEFAULT_WIDTH_M = 2.0 * CAR_WIDTH_M

#: Paper numbering -> key in the data file, plus the log names users meet in the old code.
_ALIASES = {
    "1": "Track 1", "track1": "Track 1", "figure_8": "Track 1",
    "2": "Track 2", "track2": "Track 2", "track": "Track 2",
    "3": "Track 3", "track3": "Track 3", "square": "Track 3",
}
TRACK_NAMES = ("1", "2", "3", "random")


class TrackError(ValueError):
    """A track name, file or parameter that cannot make a drivable track."""


@dataclass(frozen=True)
class Pose:
    x: float
    y: float
    heading: float  # rad, CCW from +x


@dataclass(frozen=True)
class Projection:
    s: float  # arclength of the closest centerline point, [0, length)
    lateral: float  # signed distance, + = left of the driving direction
    heading: float  # centerline direction at s, rad


@dataclass
class Track:
    """A closed loop of dark track on a light floor.

    ``centerline`` is (N, 2) without the closing duplicate; the loop is driven in index order.
    """

    name: str
    centerline: np.ndarray
    start: Pose
    width: float = DEFAULT_WIDTH_M
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        pts = np.asarray(self.centerline, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 16:
            raise TrackError(f"track {self.name!r}: centerline must be (N>=16, 2), got {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise TrackError(f"track {self.name!r}: centerline has non-finite points")
        if not (math.isfinite(self.width) and 0.05 <= self.width <= 5.0):
            raise TrackError(f"track {self.name!r}: width {self.width!r} m outside [0.05, 5]")
        if np.allclose(pts[0], pts[-1]):
            pts = pts[:-1]
        self.centerline = pts
        seg = np.roll(pts, -1, axis=0) - pts
        self._seg = seg
        self._seg_len = np.hypot(seg[:, 0], seg[:, 1])
        if np.any(self._seg_len < 1e-9):
            raise TrackError(f"track {self.name!r}: centerline has repeated points")
        self._seg_len2 = self._seg_len**2
        self._cum_s = np.concatenate([[0.0], np.cumsum(self._seg_len)])
        self.length = float(self._cum_s[-1])
        self._seg_heading = np.arctan2(seg[:, 1], seg[:, 0])
        if self.self_intersects():
            raise TrackError(f"track {self.name!r}: centerline crosses itself")

    # --- geometry -----------------------------------------------------------------------
    def curvature(self, half_window: int = 3) -> np.ndarray:
        """Signed curvature at each vertex (1/m, + = left): heading change across
        ``2 * half_window`` segments over their length. The +-3 default (about 14 cm on the real
        tracks) reproduces the data file's peak curvature; a 1-segment stencil overshoots."""
        k = half_window
        h, seg_len = self._seg_heading, self._seg_len
        dh = np.angle(np.exp(1j * (np.roll(h, -(k - 1)) - np.roll(h, k))))
        ds = sum(np.roll(seg_len, -j) for j in range(-k + 1, k))
        return dh / ds

    def project(self, x: float, y: float) -> Projection:
        """Closest point of the centerline to (x, y) (global search: safe on any loop)."""
        from . import kernels  # compiled (the sim projects every step); not on a real car's path

        i, t, d2, dx, dy = kernels.nearest_segment(self.centerline, self._seg,
                                                   self._seg_len2, float(x), float(y))
        cross = self._seg[i, 0] * dy - self._seg[i, 1] * dx
        lateral = math.copysign(math.sqrt(d2), cross)
        s = float(self._cum_s[i] + t * self._seg_len[i])
        s = s - self.length if s >= self.length else s
        return Projection(s=s, lateral=lateral, heading=float(self._seg_heading[i]))

    def distances(self, points: np.ndarray) -> np.ndarray:
        """Unsigned distance of each of (M, 2) points to the centerline."""
        from . import kernels

        points = np.ascontiguousarray(points, dtype=np.float64)
        out = np.empty(len(points))
        kernels.distances(points, self.centerline, self._seg, self._seg_len2, out)
        return out

    def point_at(self, s: float) -> Pose:
        """Centerline point and direction at arclength ``s`` (wraps around)."""
        s = s % self.length
        i = int(np.searchsorted(self._cum_s, s, side="right") - 1)
        i = min(i, len(self._seg_len) - 1)
        t = (s - self._cum_s[i]) / self._seg_len[i]
        x, y = self.centerline[i] + t * self._seg[i]
        return Pose(float(x), float(y), float(self._seg_heading[i]))

    def self_intersects(self) -> bool:
        """True if any two non-adjacent segments of the closed centerline cross."""
        a = self.centerline
        b = np.roll(a, -1, axis=0)
        n = len(a)

        def orient(p: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
            return np.sign((q[..., 0] - p[..., 0]) * (r[..., 1] - p[..., 1])
                           - (q[..., 1] - p[..., 1]) * (r[..., 0] - p[..., 0]))

        A, B = a[:, None], b[:, None]
        C, D = a[None, :], b[None, :]
        hit = (orient(A, B, C) * orient(A, B, D) < 0) & (orient(C, D, A) * orient(C, D, B) < 0)
        idx = np.arange(n)
        gap = np.abs(idx[:, None] - idx[None, :])
        adjacent = (gap <= 1) | (gap == n - 1)
        return bool(np.any(hit & ~adjacent))

    def min_clearance(self, skip_m: float | None = None) -> float:
        """Closest approach of two centerline parts more than ``skip_m`` apart along the loop.

        Below ``width`` the two dark bands touch and the loop stops being one track.
        """
        skip = skip_m if skip_m is not None else 2.0 * self.width
        p = self.centerline
        s = self._cum_s[:-1]
        ds = np.abs(s[:, None] - s[None, :])
        ds = np.minimum(ds, self.length - ds)
        d = np.hypot(p[:, None, 0] - p[None, :, 0], p[:, None, 1] - p[None, :, 1])
        d[ds <= skip] = np.inf
        return float(d.min())

    def bounds(self, margin: float = 0.0) -> tuple[float, float, float, float]:
        lo = self.centerline.min(axis=0) - margin
        hi = self.centerline.max(axis=0) + margin
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


# --- loading -----------------------------------------------------------------------------
def _data_path(name: str) -> Traversable:
    return resources.files("donkey_l2d.sim").joinpath("data", name)


def load_track_file(path: str | Path | None = None) -> dict[str, Any]:
    """Read and check a track file in the ``l2d_tracks.json`` format."""
    source = _data_path("l2d_tracks.json") if path is None else Path(path)
    try:
        doc = json.loads(source.read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as e:
        raise TrackError(f"cannot read track file {source}: {e}") from e
    if not isinstance(doc, dict) or not isinstance(doc.get("tracks"), dict) or not doc["tracks"]:
        raise TrackError(f"track file {source}: expected an object with a non-empty 'tracks' map")
    return doc


def _track_from_entry(key: str, entry: Any, width: float) -> Track:
    if not isinstance(entry, dict):
        raise TrackError(f"track {key!r}: entry must be an object")
    try:
        pts = np.asarray(entry["centerline"], dtype=np.float64)
        sp = entry["start_pose"]
        start = Pose(float(sp["x"]), float(sp["y"]), float(sp["heading_rad"]))
    except (KeyError, TypeError, ValueError) as e:
        raise TrackError(
            f"track {key!r}: missing or malformed field ({e!r}); needs 'centerline' "
            "[[x, y], ...] and 'start_pose' {x, y, heading_rad}") from e
    if not all(math.isfinite(v) for v in (start.x, start.y, start.heading)):
        raise TrackError(f"track {key!r}: start pose is not finite")
    meta = {k: v for k, v in entry.items() if k != "centerline"}
    return Track(name=key, centerline=pts, start=start, width=width, meta=meta)


def load_track(name: str | int, width: float = DEFAULT_WIDTH_M, path: str | Path | None = None,
               seed: int | None = None) -> Track:
    """Track by name: ``1``/``2``/``3`` (or their log names), ``random`` (needs ``seed``,
    or ``random:<seed>``), ``file:PATH`` (a twin file's one track at its own width, see
    ``twin_track.py``), or any key of a custom track file given by ``path``."""
    key = str(name).strip()
    if key.startswith("file:"):
        from .twin_track import load_twin_track

        return load_twin_track(key)
    if key.lower().startswith("random"):
        from .trackgen import random_track

        _, _, tail = key.partition(":")
        try:
            rseed = int(tail) if tail else (0 if seed is None else int(seed))
        except ValueError as e:
            raise TrackError(f"random track seed must be an integer, got {tail!r}") from e
        return random_track(rseed, width=width)
    doc = load_track_file(path)
    tracks = doc["tracks"]
    if key not in tracks:
        key = _ALIASES.get(key.lower(), key)
    if key not in tracks:
        known = sorted(set(TRACK_NAMES) | set(tracks)) if path is None else sorted(tracks)
        raise TrackError(f"unknown track {name!r}; choose one of: {', '.join(known)}")
    return _track_from_entry(key, tracks[key], width)
