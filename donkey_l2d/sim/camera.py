"""Forward camera of the Donkey car: a fast renderer of 160x120 RGB frames.

The frame follows donkeycar's ``cam/image_array`` convention: RGB, uint8, shape (120, 160, 3).
The scene is what the L2D tracks look like from the car: a dark taped band of ``track.width``
on a light floor, a room wall far away, and lighting that changes from session to session.

How a frame is made (:meth:`CameraRenderer.render`, ~0.1-0.15 ms on one thread):

1. The floor is a top-down texture of the track area (built once per track and seed).  Seen
   through a pinhole the floor plane maps to the image by a homography, so
   ``cv2.warpPerspective`` renders it.  Far rows, where one output pixel covers many texels and
   plain bilinear sampling aliases (flickering grain, jagged track edges), are warped from
   2x/4x/8x area-downsampled copies of the texture: a few small warps, one per mip level and
   band of rows (area-footprint level of detail, chosen once from the camera geometry).
2. The texture holds the floor's *luminance*; the floor colour is a per-channel gain.  That is
   an RGB texture whose texels are all multiples of one colour (the floor's; the black tape gets
   the same faint tint), and it makes the warps single-channel, ~1.7x cheaper than RGB.
3. Lighting (exposure gain, contrast, gamma, flare) is a 256-entry LUT applied to the texture
   once per episode, not per frame; the per-channel part (white-balance cast, floor colour) and
   the lens vignetting are one precomputed per-pixel multiply per frame.  Sensor noise is a
   random slice of a precomputed noise bank, added and subtracted with saturation.
4. Rows above the floor (the horizon plus a margin where the floor would be more than
   ``WALL_DISTANCE_M`` away and the homography degenerates) are a per-episode wall panorama
   that scrolls with the heading.

Pixel convention (OpenCV's): pixel (u, v) = column u, row v, integer values at pixel centres,
so the optical centre of a 160x120 image is (79.5, 59.5).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import ClassVar

import cv2
import numpy as np

from .tracks import Pose, Track

PoseLike = Pose | Sequence[float]

#: Texture resolution.  At 200 px/m a texel is 5 mm: finer than a frame pixel's footprint on
#: the floor above row ~75; the rows below see 2-5 mm per pixel and show the texture slightly
#: magnified (bilinear, smooth), which the per-pixel sensor noise hides.
TEXTURE_PX_PER_M = 200.0
#: Floor around the track that gets a texture; beyond it the floor is its mean colour.
TEXTURE_MARGIN_M = 2.0
#: Floor farther than this is hidden behind the wall (the L2D room is a few metres across).
WALL_DISTANCE_M = 3.0
#: Mip levels 0..MIP_LEVELS-1 (1x, 2x, 4x, 8x downsampled).  A row uses level k >= 1 when its
#: area footprint (sqrt of the texel area one pixel covers) is at least 2**(k-1) *
#: MIP_SWITCH_TEXELS, i.e. level 0 up to 2x minification, then level = floor(log2(footprint)).
MIP_LEVELS = 4
MIP_SWITCH_TEXELS = 2.0
#: Rows of the noise bank (a frame takes a random contiguous slice of it).
NOISE_BANK_ROWS = 8 * 120
#: The per-pixel colour/vignetting gain is stored as uint8 in units of 1/GAIN_SCALE (max 1.33).
GAIN_SCALE = 192.0


# --- camera geometry ---------------------------------------------------------------------
@dataclass(frozen=True)
class CameraModel:
    """Pinhole model of the Donkey car's forward camera.

    The kit's camera is a Raspberry Pi camera with a ~160 deg wide-angle (fisheye) lens; a
    pinhole cannot show 160 deg, so the model is a pinhole of ``hfov_deg`` = 110 deg that
    approximates the central, less distorted part of that image (what the car mostly uses).
    ``height_m`` = 0.17 m is the lens above the floor on the Donkey roll cage, ``tilt_deg`` =
    30 deg the downward tilt of its optical axis.  Square pixels, principal point at the centre.

    Consequences for 160x120 (computed with this model):

    * focal length fx = fy = 80 / tan(55 deg) = 56.0 px, vertical FOV 93.9 deg;
    * horizon at row 27.2 (``horizon_row``), so the L2D preprocessing's 40-row top crop removes
      the horizon and the background; row 40 sees the floor 0.89 m ahead, row 60 0.29 m;
    * the bottom row (119) sees the floor 0.040 m ahead of the lens;
    * the bottom 20 rows (100-119) see 0.040-0.076 m ahead, and sideways +-0.17 m (row 119)
      to +-0.21 m (row 100) over the full width, +-0.13 to +-0.16 m over columns 20-139.

    The car's pose in the sim is this lens point projected on the floor.
    """

    width: int = 160
    height: int = 120
    hfov_deg: float = 110.0
    height_m: float = 0.17
    tilt_deg: float = 30.0

    def __post_init__(self) -> None:
        if not (isinstance(self.width, int) and isinstance(self.height, int)
                and 8 <= self.width <= 4096 and 8 <= self.height <= 4096):
            raise ValueError("camera size must be integers in [8, 4096], "
                             f"got {self.width}x{self.height}")
        if not (math.isfinite(self.hfov_deg) and 1.0 <= self.hfov_deg <= 170.0):
            raise ValueError(f"hfov_deg must be in [1, 170] (pinhole), got {self.hfov_deg!r}")
        if not (math.isfinite(self.height_m) and 0.01 <= self.height_m <= 5.0):
            raise ValueError(f"height_m must be in [0.01, 5], got {self.height_m!r}")
        if not (math.isfinite(self.tilt_deg) and -80.0 <= self.tilt_deg <= 89.0):
            raise ValueError(f"tilt_deg must be in [-80, 89], got {self.tilt_deg!r}")

    @property
    def fx(self) -> float:
        return 0.5 * self.width / math.tan(math.radians(0.5 * self.hfov_deg))

    @property
    def fy(self) -> float:
        return self.fx

    @property
    def cx(self) -> float:
        return 0.5 * (self.width - 1)

    @property
    def cy(self) -> float:
        return 0.5 * (self.height - 1)

    @property
    def vfov_deg(self) -> float:
        return math.degrees(2.0 * math.atan(0.5 * self.height / self.fy))

    @property
    def horizon_row(self) -> float:
        """Row (float) of the horizon: the image of floor points infinitely far ahead."""
        return self.cy - self.fy * math.tan(math.radians(self.tilt_deg))

    def row_for_distance(self, distance_m: float) -> float:
        """Row (float) that sees the floor ``distance_m`` ahead of the lens."""
        depression = math.atan2(self.height_m, distance_m)
        return self.cy + self.fy * math.tan(depression - math.radians(self.tilt_deg))

    @cached_property
    def pixel_homography(self) -> np.ndarray:
        """3x3 homography (u, v, 1) -> homogeneous floor point (forward, left, w), car frame.

        With a = (u - cx)/fx, b = (v - cy)/fy the pixel's ray in the car frame (forward f,
        left l, up z) is d = (cos t - b sin t) f - a l - (b cos t + sin t) z, which meets the
        floor (z = -h) at forward = h (cos t - b sin t)/w, left = -h a/w, w = b cos t + sin t.
        ``w <= 0``: the ray does not go down, the pixel is at or above the horizon.
        """
        t = math.radians(self.tilt_deg)
        h = self.height_m
        c, s = math.cos(t), math.sin(t)
        m = np.array([[0.0, -h * s, h * c], [-h, 0.0, 0.0], [0.0, c, s]])
        kinv = np.array([[1.0 / self.fx, 0.0, -self.cx / self.fx],
                         [0.0, 1.0 / self.fy, -self.cy / self.fy],
                         [0.0, 0.0, 1.0]])
        return m @ kinv

    @cached_property
    def _floor_homography(self) -> np.ndarray:
        return np.linalg.inv(self.pixel_homography)

    def pixel_to_floor(self, u: np.ndarray | float, v: np.ndarray | float,
                       pose: PoseLike) -> tuple[np.ndarray, np.ndarray]:
        """Floor point (x, y) in the track frame seen through pixel (u, v); NaN at or above
        the horizon.

        ``u`` and ``v`` broadcast together; values outside the image are accepted.
        """
        px, py, ph = _check_pose(pose)
        u, v = np.broadcast_arrays(np.asarray(u, dtype=np.float64), np.asarray(v, dtype=np.float64))
        hm = self.pixel_homography
        fwd = hm[0, 0] * u + hm[0, 1] * v + hm[0, 2]
        left = hm[1, 0] * u + hm[1, 1] * v + hm[1, 2]
        w = hm[2, 0] * u + hm[2, 1] * v + hm[2, 2]
        ok = w > 1e-12
        ws = np.where(ok, w, 1.0)
        fwd = np.where(ok, fwd / ws, np.nan)
        left = np.where(ok, left / ws, np.nan)
        c, s = math.cos(ph), math.sin(ph)
        return px + c * fwd - s * left, py + s * fwd + c * left

    def floor_to_pixel(self, points_xy: np.ndarray, pose: PoseLike) -> np.ndarray:
        """Pixel (u, v) of floor points (M, 2) in the track frame, as (M, 2) floats.

        Rows are NaN for points the camera cannot see: behind the image plane (behind the lens
        or beyond the horizon).  Visible-side points outside the frame get their out-of-range
        pixel, so callers can clip or test ``0 <= u < width`` themselves.
        """
        px, py, ph = _check_pose(pose)
        pts = np.asarray(points_xy, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise ValueError(f"points_xy must be (M, 2), got shape {pts.shape}")
        c, s = math.cos(ph), math.sin(ph)
        dx, dy = pts[:, 0] - px, pts[:, 1] - py
        fwd = c * dx + s * dy
        left = -s * dx + c * dy
        hm = self._floor_homography
        u = hm[0, 0] * fwd + hm[0, 1] * left + hm[0, 2]
        v = hm[1, 0] * fwd + hm[1, 1] * left + hm[1, 2]
        w = hm[2, 0] * fwd + hm[2, 1] * left + hm[2, 2]
        # Depth along the optical axis of a floor point (z = -h): > 0 in front of the camera.
        t = math.radians(self.tilt_deg)
        depth = math.cos(t) * fwd + math.sin(t) * self.height_m
        out = np.full((len(pts), 2), np.nan)
        ok = (depth > 1e-9) & (np.abs(w) > 1e-15)
        out[ok, 0] = u[ok] / w[ok]
        out[ok, 1] = v[ok] / w[ok]
        return out


def _check_pose(pose: PoseLike) -> tuple[float, float, float]:
    if isinstance(pose, Pose):
        return _finite_pose(pose.x, pose.y, pose.heading)
    try:
        x, y, h = (float(p) for p in pose)
    except (TypeError, ValueError) as e:
        raise ValueError(f"pose must be a Pose or (x, y, heading), got {pose!r}") from e
    return _finite_pose(x, y, h)


def _finite_pose(x: float, y: float, heading: float) -> tuple[float, float, float]:
    try:
        x, y, heading = float(x), float(y), float(heading)
    except (TypeError, ValueError) as e:
        raise ValueError(f"camera pose must be numbers, got {x!r}, {y!r}, {heading!r}") from e
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(heading)):
        raise ValueError(f"camera pose must be finite, got x={x!r}, y={y!r}, heading={heading!r}")
    return x, y, heading


# --- lighting ----------------------------------------------------------------------------
def rgb_floats(values: np.ndarray) -> tuple[float, float, float]:
    """A colour's three channels as plain floats, the triple the colour fields are typed as."""
    r, g, b = (float(v) for v in values)
    return r, g, b


@dataclass(frozen=True)
class Lighting:
    """One episode's lighting and sensor state.

    A scene value x (DN: the floor texture's luminance, or a channel of the wall) becomes
    ``cast[c] * tone(x)`` in channel c, times the vignetting, plus noise, where
    ``tone(x) = 255 * clip(black + (1 - black) * gain * clip(0.5 + contrast * (x/255 - 0.5),
    0, 1) ** gamma, 0, 1)``.  The floor colour (set by the texture seed) is a further per-channel
    gain on the floor rows.

    Nominal episodes (``regime == "nominal"``, 94 %) model an indoor room under varying lamps
    and the Pi camera's auto-exposure / white-balance errors:

    ========= ============= ============================================================
    gain      0.85 - 1.15   exposure error
    contrast  0.90 - 1.10   scene contrast around mid-grey
    gamma     0.90 - 1.12   tone-curve differences
    cast      +-6 %/channel white-balance error (the three average to 1)
    black     0 - 0.025     flare / black-level lift (0 - 6 DN)
    vignette  0.15 - 0.35   relative fall-off at the image corners (wide-angle lens)
    noise     1.5 - 3.0 DN  sensor noise sigma per channel
    ========= ============= ============================================================

    What that does to the scene (``tests/test_camera.py::test_lighting_ranges``, 20000 draws;
    texture track 32 DN / floor 175 DN, channel mean, mid-image vignetting):

    * nominal: track 15-59 DN (median 34), floor 127-202 DN (median 162).  Even the worst
      combination -- brightest track (40 DN) in its strongest channel, darkest floor (150 DN)
      in its weakest channel at a bottom-strip corner -- keeps the track < 70 DN in 95 % of
      episodes and the floor >= 67 DN.  A fixed "R, G, B < 70" detector on the bottom strip is
      right in all nominal episodes at the start and off-track test poses.
    * ``"glare"`` (3 %): overexposed with veiling flare (a window, a lamp in view):
      gain 1.2-1.4, black 0.04-0.09, contrast 0.85-0.95 -- the track rises to 54-89 DN
      (median 69), the floor brightens to 185-235: the naive detector loses the track in
      0-45 % of these episodes at the test start poses, depending on the track.
    * ``"dim"`` (3 %): underexposed, gain 0.55-0.7, noise amplified by 1/gain (capped at
      8 DN) -- the floor drops to 84-119 DN (median 102), its weakest channel to ~45-70 DN in
      the vignetted strip corners, so some floor pixels pass for track (enough to flip the
      detector at the off-track test pose in ~3 % of these episodes).
    """

    gain: float = 1.0
    contrast: float = 1.0
    gamma: float = 1.0
    cast: tuple[float, float, float] = (1.0, 1.0, 1.0)
    black: float = 0.0
    vignette: float = 0.25
    noise_sigma: float = 2.0
    regime: str = "nominal"

    P_GLARE: ClassVar[float] = 0.03
    P_DIM: ClassVar[float] = 0.03

    @classmethod
    def sample(cls, rng: np.random.Generator) -> Lighting:
        """Draw one episode's lighting (ranges in the class docstring)."""
        r = float(rng.random())
        dc = rng.uniform(-0.06, 0.06, size=3)
        cast = rgb_floats(1.0 + dc - dc.mean())
        vignette = float(rng.uniform(0.15, 0.35))
        sigma = float(rng.uniform(1.5, 3.0))
        if r < cls.P_GLARE:
            return cls(gain=float(rng.uniform(1.2, 1.4)), contrast=float(rng.uniform(0.85, 0.95)),
                       gamma=float(rng.uniform(0.9, 1.05)), cast=cast,
                       black=float(rng.uniform(0.04, 0.09)), vignette=vignette,
                       noise_sigma=sigma, regime="glare")
        if r < cls.P_GLARE + cls.P_DIM:
            gain = float(rng.uniform(0.55, 0.7))
            return cls(gain=gain, contrast=float(rng.uniform(0.9, 1.1)),
                       gamma=float(rng.uniform(0.95, 1.1)), cast=cast,
                       black=float(rng.uniform(0.0, 0.015)), vignette=vignette,
                       noise_sigma=min(sigma / gain, 8.0), regime="dim")
        return cls(gain=float(rng.uniform(0.85, 1.15)), contrast=float(rng.uniform(0.9, 1.1)),
                   gamma=float(rng.uniform(0.9, 1.12)), cast=cast,
                   black=float(rng.uniform(0.0, 0.025)), vignette=vignette,
                   noise_sigma=sigma, regime="nominal")

    def tone(self, values: np.ndarray | float) -> np.ndarray:
        """The shared tone curve on scene values in DN, as float DN (before cast/vignetting)."""
        x = np.asarray(values, dtype=np.float64) / 255.0
        t = np.clip(0.5 + self.contrast * (x - 0.5), 0.0, 1.0) ** self.gamma
        return np.clip(self.black + (1.0 - self.black) * self.gain * t, 0.0, 1.0) * 255.0

    def lut(self) -> np.ndarray:
        """The tone curve as a 256-entry uint8 table for ``cv2.LUT``."""
        return np.rint(self.tone(np.arange(256.0))).astype(np.uint8)


# --- scene -------------------------------------------------------------------------------
#: Light floor types (RGB): grey concrete, light wood, beige linoleum, warm tiles.
_FLOOR_PALETTE = np.array([[178, 176, 170], [196, 174, 142], [188, 184, 170], [198, 190, 176]],
                          dtype=np.float64)
_LUMA = np.array([0.299, 0.587, 0.114])


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, int], cell_px: float) -> np.ndarray:
    """Smooth random field of ~unit amplitude: normals on a coarse grid, cubic-upsampled."""
    h, w = shape
    gh, gw = max(2, int(math.ceil(h / cell_px)) + 1), max(2, int(math.ceil(w / cell_px)) + 1)
    coarse = rng.standard_normal((gh, gw)).astype(np.float32)
    return cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC)


@dataclass(frozen=True, eq=False)
class FloorTexture:
    """Top-down floor luminance with the track band, and how to place and colour it.

    Texel (i, j) centre = world (x0 + j/ppm, y1 - i/ppm): rows go towards -y so the image reads
    as a map.  The RGB floor is ``luminance * chroma``.
    """

    luminance: np.ndarray  # (H, W) uint8, H and W multiples of 2**(MIP_LEVELS-1)
    world_to_texel: np.ndarray  # (3, 3) affine
    chroma: tuple[float, float, float]  # floor colour / its luminance
    floor_level: float  # mean floor luminance (DN), also used beyond the texture
    track_level: float  # mean track luminance (DN)

    @property
    def floor_rgb(self) -> np.ndarray:
        return self.floor_level * np.asarray(self.chroma)

    def rgb(self) -> np.ndarray:
        """The texture as RGB uint8 (for plots)."""
        return np.clip(np.rint(self.luminance[..., None] * np.asarray(self.chroma, np.float32)),
                       0, 255).astype(np.uint8)


def build_floor_texture(track: Track, rng: np.random.Generator,
                        px_per_m: float = TEXTURE_PX_PER_M,
                        margin_m: float = TEXTURE_MARGIN_M) -> FloorTexture:
    """A light, mottled floor with the track as a dark band of exactly ``track.width``.

    Floor: a per-seed floor type and brightness, low-frequency blotches (wear, dirt, light
    pools, +-9 DN over ~1 m), mottling (+-5 DN over ~15 cm), faint scuffs and 4 DN grain.
    Track: 25-40 DN with +-3 DN mottling and grain, drawn anti-aliased with ``cv2.polylines``.
    """
    x0, y0, x1, y1 = track.bounds(margin_m)
    q = 2 ** (MIP_LEVELS - 1)
    w = (int(math.ceil((x1 - x0) * px_per_m)) // q + 1) * q
    h = (int(math.ceil((y1 - y0) * px_per_m)) // q + 1) * q
    a = np.array([[px_per_m, 0.0, -x0 * px_per_m], [0.0, -px_per_m, y1 * px_per_m],
                  [0.0, 0.0, 1.0]])

    colour = _FLOOR_PALETTE[rng.integers(len(_FLOOR_PALETTE))] + rng.uniform(-5.0, 5.0, size=3)
    luma = float(colour @ _LUMA)
    chroma = rgb_floats(colour / luma)
    floor_level = luma * float(rng.uniform(0.86, 1.04))  # ~150-200 DN

    grain = rng.standard_normal((h, w), dtype=np.float32)
    floor = floor_level + 9.0 * _smooth_noise(rng, (h, w), 1.0 * px_per_m)
    floor += 5.0 * _smooth_noise(rng, (h, w), 0.15 * px_per_m)
    floor += 4.0 * grain
    scuffs = np.zeros((h, w), np.float32)
    for _ in range(int(6.0 * (x1 - x0) * (y1 - y0))):
        centre = (int(rng.integers(w)), int(rng.integers(h)))
        # a scalar colour: OpenCV takes it, its stubs do not
        cv2.circle(  # type: ignore[call-overload]
            scuffs, centre, int(rng.integers(2, 9)), float(rng.uniform(8.0, 18.0)), -1,
            cv2.LINE_AA)
    floor -= cv2.GaussianBlur(scuffs, (0, 0), 2.0)

    track_level = float(rng.uniform(25.0, 40.0))
    band = track_level + 3.0 * _smooth_noise(rng, (h, w), 0.1 * px_per_m) + 2.0 * grain

    shift = 4
    pts = np.hstack([track.centerline, np.ones((len(track.centerline), 1))]) @ a[:2].T
    pts_fixed = np.rint(pts * (1 << shift)).astype(np.int32).reshape(-1, 1, 2)
    mask = np.zeros((h, w), np.uint8)
    thickness = max(1, int(round(track.width * px_per_m)))
    # a scalar colour: OpenCV takes it, its stubs do not
    cv2.polylines(  # type: ignore[call-overload]
        mask, [pts_fixed], True, 255, thickness, cv2.LINE_AA, shift)
    m = mask.astype(np.float32) * np.float32(1.0 / 255.0)
    tex = floor + m * (band - floor)
    lum = np.clip(np.rint(tex), 0, 255).astype(np.uint8)
    return FloorTexture(lum, a, chroma, floor_level, track_level)


def build_wall_panorama(rng: np.random.Generator | None, rows: int, width: int,
                        period: int) -> np.ndarray:
    """Cylindrical RGB wall strip (rows, period + width, 3): ``period`` columns = 360 deg, the
    first ``width`` repeated at the end so that any heading is one contiguous slice.

    A wall colour with a vertical gradient, a few vertical bands (doors, furniture, windows)
    and a skirting board, all within 90-235 DN: never as dark as the track.  ``rng=None``
    gives a fixed plain wall.
    """
    if rows == 0:
        return np.zeros((0, period + width, 3), np.uint8)
    if rng is None:
        base, top_gain = np.array([170.0, 168.0, 160.0]), 1.1
        bands = [(int(f * period), bw, top, base * g) for f, bw, top, g in
                 ((0.1, 20, 4, 0.8), (0.35, 8, 0, 1.15), (0.6, 30, 8, 0.7), (0.85, 12, 2, 1.1))]
    else:
        base = rng.uniform(120.0, 210.0) + rng.uniform(-15.0, 15.0, size=3)
        top_gain = float(rng.uniform(0.95, 1.2))
        bands = [(int(rng.integers(period)), int(rng.integers(3, 40)),
                  int(rng.integers(0, max(1, rows // 2))),
                  base * rng.uniform(0.65, 1.25) + rng.uniform(-25.0, 25.0, size=3))
                 for _ in range(int(rng.integers(3, 11)))]
    grad = np.linspace(top_gain, 0.92, rows)
    pano: np.ndarray = np.empty((rows, period, 3), np.float32)
    pano[:] = (base[None, :] * grad[:, None])[:, None, :]
    for c0, bw, top, colour in bands:
        pano[top:, np.arange(c0, c0 + bw) % period] = colour.astype(np.float32)
    pano[-2:] *= 0.85  # skirting board where the wall meets the floor
    pano = cv2.GaussianBlur(np.clip(pano, 90.0, 235.0), (0, 0), 0.7)
    pano = np.rint(pano).astype(np.uint8)
    return np.ascontiguousarray(np.concatenate([pano, pano[:, :width]], axis=1))


# --- renderer ----------------------------------------------------------------------------
class CameraRenderer:
    """Renders the car's camera frames on one track.

    The floor texture is built once from ``track`` and ``seed`` (~0.1 s); :meth:`new_episode`
    re-draws lighting, vignetting, noise level and the wall (~4 ms); :meth:`render` makes a
    frame.  ``lighting_variation=False`` pins the nominal :class:`Lighting` and a plain wall,
    ``noise=False`` turns the sensor noise off: both off give a clean, deterministic image.

    Not thread-safe (it reuses internal buffers); each returned frame is a fresh array.
    """

    lighting: Lighting

    def __init__(self, track: Track, model: CameraModel = CameraModel(), seed: int = 0, *,
                 lighting_variation: bool = True, noise: bool = True) -> None:
        self.track = track
        self.model = model
        self._lighting_variation = bool(lighting_variation)
        self._noise = bool(noise)
        tex_ss, ep_ss, noise_ss = np.random.SeedSequence(seed).spawn(3)
        self.floor = build_floor_texture(track, np.random.default_rng(tex_ss))

        W, H = model.width, model.height
        self.wall_row = int(min(H, max(0, math.ceil(model.row_for_distance(WALL_DISTANCE_M)))))
        # Mip pyramid (exact 2x2 area averages) and the rows each level renders.
        self._mips = [self.floor.luminance]
        for _ in range(1, MIP_LEVELS):
            t = self._mips[-1]
            self._mips.append(cv2.resize(t, (t.shape[1] // 2, t.shape[0] // 2),
                                         interpolation=cv2.INTER_AREA))
        self._mips_lit = [np.empty_like(t) for t in self._mips]
        levels = self._row_levels()
        self._gray = np.zeros((H, W), np.uint8)
        self._scene = np.empty((H, W, 3), np.uint8)
        self._bands: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]] = []
        hp = model.pixel_homography
        for k in range(MIP_LEVELS):
            rows = np.nonzero(levels == k)[0]
            if len(rows) == 0:
                continue
            r0, r1 = int(rows[0]), int(rows[-1]) + 1  # levels decrease monotonically downwards
            sk = 2.0 ** -k
            # full texel -> level-k texel: level-k texel j covers texels 2^k j .. 2^k j + 2^k - 1
            to_level = np.array([[sk, 0.0, -0.5 + 0.5 * sk], [0.0, sk, -0.5 + 0.5 * sk],
                                 [0.0, 0.0, 1.0]])
            row_shift = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, float(r0)], [0.0, 0.0, 1.0]])
            self._bands.append((k, to_level, hp @ row_shift, self._gray[r0:r1]))
        #: mip level -> (first row, last row) it renders
        self.mip_rows = {k: (int(np.nonzero(levels == k)[0][0]),
                             int(np.nonzero(levels == k)[0][-1]))
                         for k in range(MIP_LEVELS) if np.any(levels == k)}
        self._pano_period = max(W, int(round(2.0 * math.pi * model.fx)))
        self._flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP

        # Unit-sigma noise bank, scaled per episode into saturating +/- uint8 parts.
        self._bank_rows = max(NOISE_BANK_ROWS, 2 * H)
        self._unit_noise = np.random.default_rng(noise_ss).standard_normal(
            (self._bank_rows, W, 3), dtype=np.float32)
        self._noise_pos = np.zeros((self._bank_rows, W, 3), np.uint8)
        self._noise_neg = np.zeros((self._bank_rows, W, 3), np.uint8)
        self._noise_sigma_built = -1.0

        yy, xx = np.mgrid[0:H, 0:W].astype(np.float64)
        self._r2 = ((xx - model.cx) ** 2 + (yy - model.cy) ** 2) / (model.cx ** 2 + model.cy ** 2)
        self.new_episode(np.random.default_rng(ep_ss))

    @property
    def lighting_variation(self) -> bool:
        """Whether episodes draw lighting and walls (fixed at construction)."""
        return self._lighting_variation

    @property
    def noise(self) -> bool:
        """Whether frames get sensor noise (fixed at construction: the bank is built for it)."""
        return self._noise

    def _row_levels(self) -> np.ndarray:
        """Mip level per row from the area footprint at the centre column (-1: wall rows)."""
        m = self.model
        v = np.arange(m.height, dtype=np.float64)
        c = np.full_like(v, m.cx)
        pose = (0.0, 0.0, 0.0)
        xa, ya = m.pixel_to_floor(c, v - 0.5, pose)
        xb, yb = m.pixel_to_floor(c, v + 0.5, pose)
        xl, yl = m.pixel_to_floor(c - 0.5, v, pose)
        xr, yr = m.pixel_to_floor(c + 0.5, v, pose)
        with np.errstate(invalid="ignore"):
            area = np.sqrt(np.hypot(xb - xa, yb - ya) * np.hypot(xr - xl, yr - yl))
            area *= TEXTURE_PX_PER_M
            lod = np.log2(np.maximum(area, 1e-9) / MIP_SWITCH_TEXELS) + 1.0
            lod = np.where(np.isfinite(area), lod, np.inf)
        levels = np.clip(np.floor(lod), 0, MIP_LEVELS - 1).astype(int)
        levels[: self.wall_row] = -1
        return levels

    # --- episodes ---------------------------------------------------------------------------
    def new_episode(self, rng: np.random.Generator) -> Lighting:
        """Draw a new lighting state and wall from ``rng`` (reproducible for a seeded rng).

        With ``lighting_variation=False`` the lighting and wall stay nominal; ``rng`` still
        seeds the per-frame noise of the episode.
        """
        if self.lighting_variation:
            lighting = Lighting.sample(rng)
            pano = build_wall_panorama(rng, self.wall_row, self.model.width, self._pano_period)
        else:
            lighting = Lighting()
            pano = build_wall_panorama(None, self.wall_row, self.model.width, self._pano_period)
        self._frame_rng = np.random.default_rng(int(rng.integers(2**63)))
        self._apply_lighting(lighting, pano)
        return lighting

    def _apply_lighting(self, lighting: Lighting, pano: np.ndarray) -> None:
        self.lighting = lighting
        lut = lighting.lut()
        for src, dst in zip(self._mips, self._mips_lit):
            cv2.LUT(src, lut, dst=dst)
        self._border = float(lut[int(round(self.floor.floor_level))])
        self._pano_lit = np.ascontiguousarray(np.rint(lighting.tone(pano)).astype(np.uint8))
        vig = np.clip(1.0 - lighting.vignette * self._r2, 0.0, 1.0)[..., None]
        gain = vig * np.asarray(lighting.cast)[None, None, :]
        gain[self.wall_row:] *= np.asarray(self.floor.chroma)[None, None, :]
        self._gain = np.clip(np.rint(gain * GAIN_SCALE), 0, 255).astype(np.uint8)
        if self.noise and lighting.noise_sigma != self._noise_sigma_built:
            for sign, dst in ((1.0, self._noise_pos), (-1.0, self._noise_neg)):
                s = self._unit_noise * np.float32(sign * lighting.noise_sigma)
                np.clip(s, 0.0, 255.0, out=s)
                np.rint(s, out=s)
                dst[...] = s
            self._noise_sigma_built = lighting.noise_sigma

    # --- frames -----------------------------------------------------------------------------
    def render(self, x: float, y: float, heading: float,
               rng: np.random.Generator | None = None, speed: float = 0.0) -> np.ndarray:
        """Frame (H, W, 3) RGB uint8 seen from pose (x, y, heading) (lens point on the floor).
        ``speed`` is accepted for the room look's interface; this look has no motion blur.

        ``rng`` draws this frame's sensor noise; without it the renderer uses its own
        generator, seeded by the last :meth:`new_episode`.
        """
        x, y, heading = _finite_pose(x, y, heading)
        m = self.model
        W, H = m.width, m.height
        c, s = math.cos(heading), math.sin(heading)
        a = self.floor.world_to_texel
        # world->texel affine composed with car->world (rotate by heading, move to x, y)
        ap = np.array([[a[0, 0] * c, -a[0, 0] * s, a[0, 0] * x + a[0, 2]],
                       [a[1, 1] * s, a[1, 1] * c, a[1, 1] * y + a[1, 2]],
                       [0.0, 0.0, 1.0]])
        for k, to_level, pix, dst in self._bands:
            # a scalar border value: OpenCV takes it, its stubs do not
            cv2.warpPerspective(  # type: ignore[call-overload]
                self._mips_lit[k], to_level @ ap @ pix, (W, dst.shape[0]), dst=dst,
                flags=self._flags, borderMode=cv2.BORDER_CONSTANT, borderValue=self._border)
        scene = self._scene
        cv2.cvtColor(self._gray, cv2.COLOR_GRAY2RGB, dst=scene)
        if self.wall_row:
            # Turning left (heading up) moves the wall to the right in the image.
            off = int(round(-heading * m.fx)) % self._pano_period
            scene[: self.wall_row] = self._pano_lit[:, off:off + W]
        cv2.multiply(scene, self._gain, dst=scene, scale=1.0 / GAIN_SCALE)
        if not self.noise:
            return scene.copy()
        r = int((rng if rng is not None else self._frame_rng).integers(self._bank_rows - H + 1))
        out = cv2.add(scene, self._noise_pos[r:r + H])
        cv2.subtract(out, self._noise_neg[r:r + H], dst=out)
        return out

    def wall_distance(self, x: float, y: float, heading: float) -> float:
        """Horizontal distance (m) from the lens to the wall straight ahead: this look's
        wall is a panorama at infinity that hides the floor beyond WALL_DISTANCE_M."""
        _finite_pose(x, y, heading)
        return WALL_DISTANCE_M

    def render_pose(self, pose: PoseLike, rng: np.random.Generator | None = None) -> np.ndarray:
        """:meth:`render` for a :class:`Pose` or an (x, y, heading) sequence."""
        return self.render(*_check_pose(pose), rng=rng)
