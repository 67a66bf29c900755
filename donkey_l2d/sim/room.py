"""The "room" look: the L2D tracks as the real car's camera sees them.

Each effect, its source and its switch (:class:`RoomEffects`):

- lens (``sim/lens.py``): equidistant fisheye, 160 degrees across the diagonal, 15 degree
  tilt, 0.17 m high; fitted to the real frame's wall-floor line (rows 46-50).
- floor (``parquet``): light oak parquet, planks 0.14 m x 1.2-2.2 m laid lengthwise with
  staggered ends, dark seams, grain along the plank, +-6 % plank-to-plank tone (the track
  photo, ``real_track_photo.jpg``; the facts file's far-floor row mean ~145).
- sheet (``sheet``): black plastic, 20-32 DN, wrinkled; grey tape pieces (5-8 cm) where sheets
  join (every ~1.5 m) and at the band's edges (the photo). Glossy: a mirror image of the room,
  blurred by the wrinkles and weighted by Schlick's Fresnel term with n = 1.5 (plastic), is
  added to every floor pixel (``gloss``; oak varnish gets a tenth of the sheet's), so the
  window and the white walls glare on the sheet and move with the view. The real frame's
  sheet reads ~100 DN where it starts far ahead and ~40 at the bottom: that is this
  reflection growing towards grazing angles.
- room (``room``): walls at 0.8-2.2 m from the track (per track, fixed by its name), white with
  baseboards, furniture (kitchen cabinets, a sofa, a cupboard, a door) and one window, all
  different around each track; a ceiling above 2.5 m. Furniture is painted on the walls (no
  depth of its own): a few cm of parallax error at these distances.
- light (``window_light``): a window's daylight pool on the floor in front of it (baked into
  the floor, ~+25 %), the window itself near saturation.
- camera (``auto_exposure``): the Pi camera's auto-exposure drives the frame's mean luminance
  towards its target with a ~0.25 s time constant, and its auto white balance (grey world)
  with ~1 s, from a per-episode start error; the real frame's colour response (its white wall
  reads R 200, G 183, B 201: green ~8 % low) is the mean of the per-episode cast; lens
  vignetting cos^4-like to 60 % at the corners; sensor noise 1.5-3 DN.
- motion blur (``motion_blur``): the exposure time (4-33 ms, longer as the scene darkens) times
  the yaw rate gives a horizontal blur; times the speed, a vertical one on the near floor.
- not modelled: the Pi camera's JPEG, because the car's policy reads the raw array and the
  trainer reads the tub's JPEG in the sim exactly as on the car (donkeycar's tub writer).
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field
from typing import cast

import cv2
import numpy as np

from .tracks import Track

FLOOR_PX_PER_M = 200.0  #: 5 mm texels: the bottom rows see ~3 mm per pixel
WALL_PX_PER_M = 60.0
WALL_HEIGHT_M = 2.5
MIP_LEVELS = 4
#: light oak, RGB reflectance x 255: the photo's hue; its level from the real frame, where
#: the far floor reads ~150 beside a white wall of ~200 (ratio ~0.7, with the wall lit more)
OAK = np.array([182.0, 146.0, 108.0])
WALL_WHITE = np.array([232.0, 230.0, 224.0])
SHEET_LEVEL = (14.0, 24.0)  #: the real frame's bottom rows read 30-40 with the reflection
TAPE_LEVEL = (150.0, 185.0)
#: the brightest wrinkle glints, DN: the real frame's sheet under the car varies by ~11 DN
#: (std of the bottom rows' middle), the flat sheet by ~2
GLINT_DN = 32.0


@dataclass(frozen=True)
class RoomEffects:
    """Switches for the room look's effects (module docstring: what and why)."""

    parquet: bool = True
    sheet: bool = True
    gloss: bool = True
    room: bool = True
    window_light: bool = True
    auto_exposure: bool = True
    motion_blur: bool = True
    noise: bool = True


@dataclass(frozen=True)
class RoomLayout:
    """An axis-aligned room around a track: its walls and what stands against them."""

    x0: float
    y0: float
    x1: float
    y1: float
    window: tuple[int, float, float]  #: (wall 0-3, start along it m, width m)
    furniture: tuple[tuple[int, float, float, float, str], ...] = field(default=())
    #: (wall, start m, width m, height m, kind)

    @property
    def perimeter(self) -> float:
        return 2.0 * ((self.x1 - self.x0) + (self.y1 - self.y0))

    def wall_start(self, wall: int) -> float:
        """Perimeter coordinate where wall 0 (y = y0), 1 (x = x1), 2 (y = y1), 3 (x = x0)
        starts, walking the room counter-clockwise."""
        w, h = self.x1 - self.x0, self.y1 - self.y0
        return (0.0, w, w + h, 2 * w + h)[wall]

    def wall_length(self, wall: int) -> float:
        return (self.x1 - self.x0) if wall in (0, 2) else (self.y1 - self.y0)


_KINDS = ("cabinets", "sofa", "cupboard", "door", "shelf")


def room_for(track: Track) -> RoomLayout:
    """The room around ``track``: margins, window and furniture drawn from the track's name,
    so each track has its own room and it never changes."""
    rng = np.random.default_rng(zlib.crc32(track.name.encode()))
    bx0, by0, bx1, by1 = track.bounds(0.5 * track.width)
    m = rng.uniform(0.8, 2.2, size=4)
    layout_walls = []
    for wall in range(4):
        n = int(rng.integers(1, 3))
        for _ in range(n):
            layout_walls.append((wall, _KINDS[int(rng.integers(len(_KINDS)))]))
    room = RoomLayout(bx0 - m[3], by0 - m[0], bx1 + m[1], by1 + m[2], window=(0, 0.0, 0.0))
    furniture = []
    for wall, kind in layout_walls:
        length = room.wall_length(wall)
        width = float(min(length * 0.45, rng.uniform(0.6, 1.8)))
        start = float(rng.uniform(0.0, max(0.01, length - width)))
        height = {"cabinets": 0.9, "sofa": 0.8, "cupboard": 1.9, "door": 2.05,
                  "shelf": 1.5}[kind]
        furniture.append((wall, start, width, height, kind))
    wwall = int(rng.integers(4))
    wlen = room.wall_length(wwall)
    wwidth = float(min(1.4, 0.5 * wlen))
    window = (wwall, float(rng.uniform(0.1, max(0.11, wlen - wwidth - 0.1))), wwidth)
    return RoomLayout(room.x0, room.y0, room.x1, room.y1, window, tuple(furniture))


# --- textures ----------------------------------------------------------------------------
def _noise(rng: np.random.Generator, shape: tuple[int, int], cell: float,
           stretch: float = 1.0) -> np.ndarray:
    """Smooth ~unit noise; ``stretch`` > 1 elongates it along columns (wood grain)."""
    h, w = shape
    gh = max(2, int(math.ceil(h / cell)) + 1)
    gw = max(2, int(math.ceil(w / (cell * stretch))) + 1)
    coarse = rng.standard_normal((gh, gw)).astype(np.float32)
    return cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC)


def _parquet(rng: np.random.Generator, h: int, w: int, ppm: float, on: bool) -> np.ndarray:
    """Oak luminance (0-255 float) for an (h, w) texture whose columns run along x."""
    if not on:
        return np.full((h, w), float(OAK @ [0.299, 0.587, 0.114]), np.float32)
    plank_w, lum = int(round(0.14 * ppm)), float(OAK @ [0.299, 0.587, 0.114])
    tone = np.empty((h, w), np.float32)
    for r0 in range(0, h, plank_w):
        x = -int(rng.integers(int(2.2 * ppm)))
        while x < w:
            length = int(rng.uniform(1.2, 2.2) * ppm)
            tone[r0:r0 + plank_w, max(0, x):x + length] = lum * rng.uniform(0.94, 1.06)
            if 0 <= x < w:
                tone[r0:r0 + plank_w, x:x + 2] *= 0.72  # plank end joint
            x += length
        tone[r0:r0 + 2] *= 0.78  # seam between plank rows
    tone += 7.0 * _noise(rng, (h, w), 3.0, stretch=12.0)  # grain along the plank
    tone += 4.0 * _noise(rng, (h, w), 0.3 * ppm)
    return tone


def _glints(wrinkles: np.ndarray) -> np.ndarray:
    """Where a wrinkle's flank faces a lamp: the steepest 10-15 % of the wrinkle field, 0-1.
    Baked into the sheet (they do not move with the view); the view-dependent glare is the
    gloss term."""
    gy, gx = np.gradient(wrinkles)
    slope = np.hypot(gx, gy)
    return np.clip(slope / (2.0 * float(slope.std()) + 1e-9) - 0.6, 0.0, 1.0)


def _sheet_mask(track: Track, a: np.ndarray, h: int, w: int) -> np.ndarray:
    pts = np.hstack([track.centerline, np.ones((len(track.centerline), 1))]) @ a[:2].T
    mask = np.zeros((h, w), np.uint8)
    # a scalar colour: OpenCV takes it, its stubs do not
    cv2.polylines(  # type: ignore[call-overload]
        mask, [np.rint(pts * 16).astype(np.int32).reshape(-1, 1, 2)], True, 255,
        max(1, int(round(track.width * FLOOR_PX_PER_M))), cv2.LINE_AA, 4)
    return mask.astype(np.float32) / 255.0


def _tape(track: Track, a: np.ndarray, rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """Grey tape pieces: across the band every ~1.5 m (sheet joins), at both edges."""
    tape = np.zeros((h, w), np.uint8)
    s = float(rng.uniform(0.0, 1.5))
    while s < track.length:
        p = track.point_at(s)
        nx, ny = -math.sin(p.heading), math.cos(p.heading)
        for side in (-0.5, 0.5):
            cx = p.x + side * track.width * nx + rng.normal(0.0, 0.01)
            cy = p.y + side * track.width * ny + rng.normal(0.0, 0.01)
            size = rng.uniform(0.05, 0.08) * FLOOR_PX_PER_M
            centre = a[:2] @ np.array([cx, cy, 1.0])
            box = cv2.boxPoints(((float(centre[0]), float(centre[1])), (size, size * 0.6),
                                 math.degrees(-p.heading) + rng.normal(0.0, 10.0)))
            # a scalar colour: OpenCV takes it, its stubs do not
            cv2.fillConvexPoly(  # type: ignore[call-overload]
                tape, np.rint(box).astype(np.int32), 255, cv2.LINE_AA)
        s += float(rng.uniform(1.2, 1.8))
    return tape.astype(np.float32) / 255.0


@dataclass(frozen=True, eq=False)
class FloorTextures:
    rgba: list  #: mip levels of (H, W, 4) uint8: R, G, B reflectance x 255, gloss 0-255
    world_to_texel: np.ndarray  #: (3, 3) affine, world metres -> level-0 texel
    sheet_level: float


def build_floor(track: Track, room: RoomLayout, fx: RoomEffects,
                rng: np.random.Generator) -> FloorTextures:
    ppm = FLOOR_PX_PER_M
    x0, y0, x1, y1 = room.x0, room.y0, room.x1, room.y1
    q = 2 ** (MIP_LEVELS - 1)
    w = (int(math.ceil((x1 - x0) * ppm)) // q + 1) * q
    h = (int(math.ceil((y1 - y0) * ppm)) // q + 1) * q
    a = np.array([[ppm, 0.0, -x0 * ppm], [0.0, -ppm, y1 * ppm], [0.0, 0.0, 1.0]])
    lum = _parquet(rng, h, w, ppm, fx.parquet)
    if fx.window_light:
        lum *= _window_pool(room, a, h, w)
    rgb = lum[..., None] * (OAK / float(OAK @ [0.299, 0.587, 0.114]))[None, None, :]
    gloss = np.full((h, w), 12.0, np.float32)  # varnished oak: a tenth of the sheet's
    sheet_level = float(rng.uniform(*SHEET_LEVEL))
    band = _sheet_mask(track, a, h, w)
    # images with the sheet; without it plain numbers (and the tape unused)
    sheet: np.ndarray | float
    sheet_gloss: np.ndarray | float
    tape: np.ndarray | float
    if fx.sheet:
        wrinkles = _noise(rng, (h, w), 0.06 * ppm) + 0.5 * _noise(rng, (h, w), 0.015 * ppm)
        sheet = sheet_level * (1.0 + 0.12 * wrinkles) + GLINT_DN * _glints(wrinkles)
        sheet_gloss = np.clip(120.0 + 90.0 * wrinkles, 20.0, 255.0)
        tape = _tape(track, a, rng, h, w)
        tape_level = float(rng.uniform(*TAPE_LEVEL))
    else:
        sheet, sheet_gloss, tape, tape_level = sheet_level, 120.0, 0.0, 0.0
    sheet_rgb = np.broadcast_to(np.asarray(sheet, np.float32)[..., None], (h, w, 3))
    rgb = rgb + band[..., None] * (sheet_rgb - rgb)
    gloss = gloss + band * (sheet_gloss - gloss)
    if fx.sheet:
        rgb = rgb + cast(np.ndarray, tape)[..., None] * (tape_level - rgb)
        gloss = gloss * (1.0 - tape) + 25.0 * tape
    if not fx.gloss:
        gloss[:] = 0.0
    level0 = np.dstack([np.clip(rgb, 0, 255), np.clip(gloss, 0, 255)])
    mips = [np.rint(level0).astype(np.uint8)]
    for _ in range(1, MIP_LEVELS):
        t = mips[-1]
        mips.append(cv2.resize(t, (t.shape[1] // 2, t.shape[0] // 2),
                               interpolation=cv2.INTER_AREA))
    return FloorTextures(mips, a, sheet_level)


def _window_pool(room: RoomLayout, a: np.ndarray, h: int, w: int) -> np.ndarray:
    """Daylight on the floor in front of the window: +25 % at the wall, fading over ~1.5 m."""
    wall, start, width = room.window
    inv = np.linalg.inv(a)
    jj, ii = np.meshgrid(np.arange(0, w, 8), np.arange(0, h, 8))
    xs = inv[0, 0] * jj + inv[0, 2]
    ys = inv[1, 1] * ii + inv[1, 2]
    along, dist = _wall_coords(room, wall, xs, ys)
    inside = np.clip(1.0 - np.abs(along - (start + 0.5 * width)) / (0.5 * width + 0.6), 0, 1)
    pool = 1.0 + 0.25 * inside * np.exp(-np.maximum(dist, 0.0) / 1.5)
    return cv2.resize(pool.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)


def _wall_coords(room: RoomLayout, wall: int, xs: np.ndarray,
                 ys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(position along the wall from its start, distance from it) of floor points."""
    if wall == 0:
        return xs - room.x0, ys - room.y0
    if wall == 1:
        return ys - room.y0, room.x1 - xs
    if wall == 2:
        return room.x1 - xs, room.y1 - ys
    return room.y1 - ys, xs - room.x0


def build_walls(room: RoomLayout, fx: RoomEffects, rng: np.random.Generator) -> np.ndarray:
    """The four walls unrolled counter-clockwise into one RGB atlas, (rows: height from the
    top down, columns: perimeter), WALL_PX_PER_M; the first metre repeated at the end."""
    ppm = WALL_PX_PER_M
    rows, cols = int(WALL_HEIGHT_M * ppm), int(math.ceil(room.perimeter * ppm))
    atlas = np.empty((rows, cols, 3), np.float32)
    atlas[:] = WALL_WHITE * np.linspace(1.0, 0.9, rows)[:, None, None]  # lit from above
    if fx.room:
        atlas += 3.0 * _noise(rng, (rows, cols), 0.4 * ppm)[..., None]
        for wall, start, width, height, kind in room.furniture:
            _paint_furniture(atlas, room, wall, start, width, height, kind, rng)
        for wall in range(4):  # corners: the side wall is in shade
            c = int(room.wall_start(wall) * ppm)
            atlas[:, max(0, c - 3):c + 3] *= 0.88
    base = int(0.08 * ppm)
    atlas[rows - base:] = WALL_WHITE * 0.86
    atlas[rows - base:rows - base + 1] *= 0.7
    if fx.window_light:
        wall, start, width = room.window
        c0 = int((room.wall_start(wall) + start) * ppm)
        c1 = c0 + int(width * ppm)
        r0, r1 = int((WALL_HEIGHT_M - 2.2) * ppm), int((WALL_HEIGHT_M - 0.9) * ppm)
        atlas[r0:r1, c0:c1] = np.array([250.0, 252.0, 255.0])  # daylight: saturates
        atlas[r0:r1, c0 - 3:c0] = atlas[r0:r1, c1:c1 + 3] = 200.0  # frame
    atlas = np.clip(atlas, 0, 255)
    wrap = int(ppm)
    return np.ascontiguousarray(np.rint(np.concatenate([atlas, atlas[:, :wrap]], 1))
                                .astype(np.uint8))


_COLOURS = {"cabinets": (236.0, 236.0, 232.0), "sofa": (70.0, 72.0, 84.0),
            "cupboard": (150.0, 112.0, 80.0), "door": (222.0, 220.0, 214.0),
            "shelf": (120.0, 90.0, 66.0)}


def _paint_furniture(atlas: np.ndarray, room: RoomLayout, wall: int, start: float, width: float,
                     height: float, kind: str, rng: np.random.Generator) -> None:
    ppm = WALL_PX_PER_M
    rows = atlas.shape[0]
    c0 = int((room.wall_start(wall) + start) * ppm)
    c1 = c0 + int(width * ppm)
    r0 = rows - int(height * ppm)
    colour = np.asarray(_COLOURS[kind]) * rng.uniform(0.9, 1.08)
    atlas[r0:rows, c0:c1] = colour
    atlas[r0:r0 + 2, c0:c1] *= 1.1  # lit top edge
    atlas[rows - int(0.1 * ppm):rows, c0:c1] *= 0.55  # shadow at the floor
    if kind in ("cabinets", "cupboard", "door"):  # door gaps and handles
        step = max(8, int(0.45 * ppm))
        for c in range(c0 + step, c1, step):
            atlas[r0:rows, c:c + 1] *= 0.6
            atlas[r0 + int(0.2 * ppm):r0 + int(0.25 * ppm), c - 4:c - 2] *= 0.5
