"""The "room" look's renderer: fisheye rays cast into the room, then the Pi camera's response.

Per frame (``RoomRenderer.render``, ~0.3 ms on one thread): the lens's rays (fixed in the car
frame, ``sim/lens.py``) are turned by the heading; rays that may reach a wall get the
distance to it (the room is a box, so that is two divisions); a ray hits the floor where its
floor distance is shorter. The floor is sampled from the track's floor texture (mip level per
pixel, fixed by the lens), the walls from the room's wall atlas, and the floor's gloss adds
the room's mirror image (a blurred atlas at the reflected ray's wall hit, times Schlick's
Fresnel term). Then the camera: auto-exposure and auto white balance adapting frame to frame,
its colour response, vignetting, motion blur, noise (``sim/room.py`` has each effect's
source). The per-ray loops are compiled (``sim/kernels.py``); OpenCV does the rest.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from . import kernels
from .camera import PoseLike, rgb_floats
from .lens import FisheyeLens
from .room import (
    FLOOR_PX_PER_M,
    MIP_LEVELS,
    WALL_HEIGHT_M,
    WALL_PX_PER_M,
    RoomEffects,
    RoomLayout,
    build_floor,
    build_walls,
    room_for,
)
from .tracks import Track

#: pixels whose floor point is nearer than this are floor whatever the pose: a car near the
#: track is never this close to a wall (the rooms keep 0.8 m or more), so they skip the wall
#: test
ALWAYS_FLOOR_M = 0.6
#: the real frame's mean grey level (``real_onboard_frame.png``): what the auto-exposure aims at
AE_TARGET_DN = 135.0
AE_TAU_S, AWB_TAU_S, FRAME_S = 0.25, 1.0, 0.05
#: the real frame's white wall, R 200 G 183 B 201: the camera's mean colour response
CAMERA_CAST = np.array([1.0, 183.0 / 200.5, 201.0 / 200.5])
CEILING_DN = 170  #: a ceiling is lit less than the walls the lamps face
CEILING_M = 2.0  #: ceiling rows above the walls in the atlas (rays that high end there)
R0_PLASTIC = 0.04  #: Fresnel reflectance at normal incidence, n = 1.5
NOISE_BANK_ROWS = 960
#: world directions the wall distance is tabulated at per frame (0.18 degrees apart; a pixel
#: spans ~0.8 degrees)
AZIMUTH_BINS = 2048
#: the exposure's gains move in steps of this, as a camera's exposure does (the step also kept
#: the gain image's rebuilds rare when numpy's took a tenth of the frame; it stays, and with it
#: the frames)
GAIN_STEP = 0.02


@dataclass(frozen=True)
class RoomLighting:
    """One episode's light and camera state at its start."""

    level: float = 1.0  #: room light (lamps, daylight), x reflectance
    ev0: float = 0.0  #: the auto-exposure's starting error, log2
    cast: tuple[float, float, float] = tuple(CAMERA_CAST)
    awb0: tuple[float, float, float] = (1.0, 1.0, 1.0)  #: white balance's starting error
    noise_sigma: float = 2.0
    regime: str = "nominal"

    @classmethod
    def sample(cls, rng: np.random.Generator) -> RoomLighting:
        jitter = rng.uniform(-0.04, 0.04, 3)
        awb = rng.uniform(-0.06, 0.06, 3)
        return cls(level=float(rng.uniform(0.75, 1.25)), ev0=float(rng.normal(0.0, 0.3)),
                   cast=rgb_floats(CAMERA_CAST * (1.0 + jitter - jitter.mean())),
                   awb0=rgb_floats(1.0 + awb - awb.mean()),
                   noise_sigma=float(rng.uniform(1.5, 3.0)))


class RoomRenderer:
    """Same interface as :class:`~donkey_l2d.sim.camera.CameraRenderer`; not thread-safe."""

    def __init__(self, track: Track, lens: FisheyeLens | None = None, seed: int = 0, *,
                 lighting_variation: bool = True, noise: bool = True,
                 effects: RoomEffects | None = None) -> None:
        self.track, self.model = track, lens or FisheyeLens()
        self.effects = effects = effects or RoomEffects()
        self._lighting_variation = bool(lighting_variation)
        self._noise = bool(noise) and effects.noise
        tex_ss, ep_ss, noise_ss = np.random.SeedSequence(seed).spawn(3)
        tex_rng = np.random.default_rng(tex_ss)
        self.room = room_for(track)
        self.floor = build_floor(track, self.room, effects, tex_rng)
        self.walls = build_walls(self.room, effects, tex_rng)
        self._walls4 = cv2.GaussianBlur(_with_ceiling(self.walls), (0, 0), 0.7)
        self._walls4_blur = cv2.GaussianBlur(self._walls4, (0, 0), 0.12 * WALL_PX_PER_M)
        # the kernels look texels up as one uint32 each
        self._floor32 = [_texels32(t) for t in self.floor.rgba]
        self._walls32, self._walls_blur32 = _texels32(self._walls4), _texels32(self._walls4_blur)
        self._setup_rays()
        self._setup_camera(np.random.default_rng(noise_ss))
        self.new_episode(np.random.default_rng(ep_ss))

    @property
    def lighting_variation(self) -> bool:
        return self._lighting_variation

    @property
    def noise(self) -> bool:
        return self._noise

    # --- fixed per lens -------------------------------------------------------------------
    def _setup_rays(self) -> None:
        """Per-pixel constants, in an order where every per-frame operation is on one
        contiguous slice: [near floor | far floor by mip level | above the horizon]; the near
        floor is floor whatever the pose, the rest may be a wall. ``self._perm`` maps it back
        to image order."""
        lens, h = self.model, self.model.height_m
        rays = lens.rays.reshape(-1, 3)
        f, l_, z = rays[:, 0], rays[:, 1], rays[:, 2]
        down = z < -1e-6
        t = np.where(down, h / np.maximum(-z, 1e-9), 0.0)
        rho = np.maximum(np.hypot(f, l_), 1e-9)
        near = down & (rho * t < ALWAYS_FLOOR_M)
        level = self._mip_levels(rays, t, down)
        group = np.where(near, 0, np.where(down, 1 + level, 1 + MIP_LEVELS))
        self._perm = np.argsort(group, kind="stable")
        self._unperm = np.argsort(self._perm)
        g = group[self._perm]
        self._n_floor = int(np.count_nonzero(g <= MIP_LEVELS))
        self._cand0 = int(np.count_nonzero(g == 0))
        a = self.floor.world_to_texel
        self._texel_affine = (float(a[0, 0]), float(a[0, 2]), float(a[1, 1]), float(a[1, 2]))
        p = self._perm
        self._slices = []
        for k in range(MIP_LEVELS):
            # level 0 holds the near floor and the far floor of level 0
            sel = np.nonzero((g == 0) | (g == 1) if k == 0 else g == 1 + k)[0]
            if len(sel):
                self._slices.append((k, int(sel[0]), int(sel[-1]) + 1))
        sk = np.ones(len(p))
        for k, a0, a1 in self._slices:
            sk[a0:a1] = 2.0 ** -k
        F, L = (f * t)[p], (l_ * t)[p]
        nf = self._n_floor
        self._Fx = (a[0, 0] * sk * F)[:nf].astype(np.float32)
        self._Lx = (a[0, 0] * sk * L)[:nf].astype(np.float32)
        self._Fy = (a[1, 1] * sk * F)[:nf].astype(np.float32)
        self._Ly = (a[1, 1] * sk * L)[:nf].astype(np.float32)
        cos_i = -z[p][:nf]
        self._fresnel = (R0_PLASTIC + (1 - R0_PLASTIC) * (1 - cos_i) ** 5).astype(np.float32)
        c0 = self._cand0
        azimuth = np.arctan2(l_, f)[p][c0:]  # left of straight ahead, rad
        self._bin = np.rint(azimuth * (AZIMUTH_BINS / math.tau)).astype(np.int32)
        self._slope = (z / rho)[p][c0:].astype(np.float32)  # tan(elevation)
        self._rf = np.where(down, rho * t, np.inf)[p][c0:].astype(np.float32)
        # atlas rows: (top of the ceiling band - height) * px/m, heights along the rays
        top = (WALL_HEIGHT_M + CEILING_M) * WALL_PX_PER_M
        self._row0 = np.float32(top - h * WALL_PX_PER_M)
        self._row_slope = (self._slope * WALL_PX_PER_M).astype(np.float32)
        self._row_floor = np.float32(top)
        self._row_refl = (-self._slope[:self._n_floor - c0] * WALL_PX_PER_M).astype(np.float32)
        self._fresnel8 = np.rint(self._fresnel * 255).astype(np.uint8)
        # per-frame buffers; the near floor mirrors the ceiling, the kernels fill the rest
        self._spec = np.full((self._n_floor, 4), CEILING_DN, np.uint8)
        self._out = np.empty((len(p), 4), np.uint8)
        self._floor_px = np.empty((self._n_floor, 4), np.uint8)
        mx, my = np.empty(nf, np.float32), np.empty(nf, np.float32)
        #: per mip level, its rays' constants, coordinates and texels as views of their own
        self._floor_slices = [(k, self._Fx[a0:a1], self._Lx[a0:a1], self._Fy[a0:a1],
                               self._Ly[a0:a1], mx[a0:a1], my[a0:a1], self._floor_px[a0:a1])
                              for k, a0, a1 in self._slices]
        self._walls_px = np.empty(len(p) - c0, np.uint32)
        self._behind = np.empty(nf - c0, np.bool_)

    def _mip_levels(self, rays: np.ndarray, t: np.ndarray, down: np.ndarray) -> np.ndarray:
        """Per pixel, the mip level its footprint on the floor needs (fixed by the lens: the
        distance along the ray depends on the pixel only)."""
        H, W = self.model.height, self.model.width
        pts = (rays * t[:, None])[:, :2].reshape(H, W, 2)
        du = np.linalg.norm(np.gradient(pts, axis=1), axis=-1)
        dv = np.linalg.norm(np.gradient(pts, axis=0), axis=-1)
        fp = np.sqrt(du * dv).ravel() * FLOOR_PX_PER_M
        lod = np.floor(np.log2(np.maximum(fp, 1e-6) / 2.0)) + 1
        return np.where(down, np.clip(lod, 0, MIP_LEVELS - 1), 0).astype(int)

    def _setup_camera(self, rng: np.random.Generator) -> None:
        self._dir_table = _direction_constants(
            self.room, np.arange(AZIMUTH_BINS) * (math.tau / AZIMUTH_BINS))
        lens = self.model
        v, u = np.mgrid[0:lens.height, 0:lens.width].astype(np.float64)
        r2 = ((u - lens.cx) ** 2 + (v - lens.cy) ** 2) / (lens.cx ** 2 + lens.cy ** 2)
        self._vignette = ((1.0 - 0.4 * r2).ravel()[self._perm] * 255.0 + 0.5).astype(
            np.float32)  # + 0.5: the gain image's cast to uint8 rounds
        self._gain_img = np.empty((len(self._perm), 4), np.uint8)
        self._bank = rng.standard_normal((NOISE_BANK_ROWS, lens.width, 3)).astype(np.float32)

    # --- episodes ---------------------------------------------------------------------------
    def new_episode(self, rng: np.random.Generator) -> RoomLighting:
        self.lighting = RoomLighting.sample(rng) if self.lighting_variation else RoomLighting()
        lt = self.lighting
        self._ev = lt.ev0 if self.effects.auto_exposure else 0.0
        # white balance in float32 until its first update, as the episode's state comes
        self._awb = tuple(_f32(v) for v in lt.awb0) if self.effects.auto_exposure \
            else (1.0, 1.0, 1.0)
        self._awb_f32 = True
        self._frame_rng = np.random.default_rng(int(rng.integers(2**63)))
        self._gains: tuple[float, ...] | None = None  #: what _gain_img holds (see GAIN_STEP)
        self._prev_heading: float | None = None
        sigma = np.float32(lt.noise_sigma)
        self._noise_pos = np.clip(np.rint(self._bank * sigma), 0, 255).astype(np.uint8)
        self._noise_neg = np.clip(np.rint(-self._bank * sigma), 0, 255).astype(np.uint8)
        return lt

    # --- frames -----------------------------------------------------------------------------
    def wall_distance(self, x: float, y: float, heading: float) -> float:
        """Horizontal distance (m) from the lens to the wall straight ahead."""
        dist, col = np.empty(1, np.float32), np.empty(1, np.float32)
        kernels.wall_table(_direction_constants(self.room, np.array([heading])), float(x),
                           float(y), self.room.x0, self.room.y0, dist, col)
        return float(dist[0])

    def render(self, x: float, y: float, heading: float, rng: np.random.Generator | None = None,
               speed: float = 0.0, yaw_rate: float | None = None) -> np.ndarray:
        """Frame (H, W, 3) RGB uint8 from pose (x, y, heading); ``speed`` (m/s) and
        ``yaw_rate`` (rad/s; None: from the last frame's heading) give the motion blur."""
        lens = self.model
        H, W = lens.height, lens.width
        x, y, heading = float(x), float(y), float(heading)
        c, s = np.float32(math.cos(heading)), np.float32(math.sin(heading))
        floor = self._floor(x, y, c, s)
        self._walls_and_gloss(floor, x, y, c, s)
        if yaw_rate is None:
            prev = self._prev_heading
            yaw_rate = 0.0 if prev is None else math.remainder(heading - prev, math.tau) / FRAME_S
        self._prev_heading = heading
        lit = self._expose().reshape(-1).view(np.uint32)
        img = cv2.cvtColor(lit[self._unperm].view(np.uint8).reshape(H, W, 4),
                           cv2.COLOR_RGBA2RGB)
        if self.effects.motion_blur:
            img = self._blur(img, speed, yaw_rate)
        if not self.noise:
            return img
        r = int((rng if rng is not None else self._frame_rng).integers(NOISE_BANK_ROWS - H + 1))
        cv2.add(img, self._noise_pos[r:r + H], dst=img)
        return cv2.subtract(img, self._noise_neg[r:r + H], dst=img)

    def render_pose(self, pose: PoseLike, rng: np.random.Generator | None = None) -> np.ndarray:
        # the ignore: mypy's hasattr(pose, "x") narrowing vouches for .x only, not .y, .heading
        x, y, heading = (pose.x, pose.y, pose.heading) if hasattr(pose, "x") else pose  # type: ignore[union-attr]
        return self.render(float(x), float(y), float(heading), rng=rng)

    def _floor(self, x: float, y: float, c: np.float32, s: np.float32) -> np.ndarray:
        """(n_floor, 4) uint8: RGB reflectance and gloss of the floor pixels (lens order)."""
        ax, bx, ay, by = self._texel_affine
        for k, fx, lx, fy, ly, mx, my, out in self._floor_slices:
            sk = 2.0 ** -k
            ox = np.float32((ax * x + bx) * sk - 0.5 + 0.5 * sk)
            oy = np.float32((ay * y + by) * sk - 0.5 + 0.5 * sk)
            if k < 2:
                kernels.floor_coords(c, s, fx, lx, fy, ly, ox, oy, mx, my)
                cv2.remap(self.floor.rgba[k], mx[None], my[None], cv2.INTER_LINEAR,
                          dst=out[None], borderMode=cv2.BORDER_REPLICATE)
            else:
                kernels.floor_nearest(c, s, fx, lx, fy, ly, ox, oy, self._floor32[k],
                                      out.view(np.uint32)[:, 0])
        return self._floor_px

    def _walls_and_gloss(self, floor: np.ndarray, x: float, y: float, c: np.float32,
                         s: np.float32) -> None:
        """Into ``self._out`` (uint8 RGBx, lens order): the floor plus its mirror image of the
        room (gloss x Fresnel), and the walls (and ceiling) where a ray meets a wall before
        the floor."""
        c0, nf = self._cand0, self._n_floor
        nfar = nf - c0
        shift = int(round(math.atan2(s, c) * (AZIMUTH_BINS / math.tau)))
        walls, spec, behind = self._walls_px, self._spec, self._behind
        kernels.wall_rays(self._dir_table, x, y, self.room.x0, self.room.y0, shift, self._bin,
                          self._row0, self._row_slope, self._row_floor, self._rf,
                          self._row_refl, self._walls32, self._walls_blur32, walls,
                          spec.view(np.uint32)[c0:, 0], behind)
        gloss = cv2.extractChannel(floor.reshape(-1, 1, 4), 3)
        w = cv2.multiply(gloss, self._fresnel8, scale=1.0 / 255.0)
        glare = cv2.multiply(spec, cv2.merge([w, w, w, w]).reshape(-1, 4), scale=1.0 / 255.0)
        out = self._out
        cv2.add(floor, glare, dst=out[:nf])
        out32 = out.view(np.uint32)[:, 0]
        out32[nf:] = walls[nfar:]
        np.copyto(out32[c0:nf], walls[:nfar], where=behind)

    # --- the camera -----------------------------------------------------------------------
    def _expose(self) -> np.ndarray:
        """Light level, vignetting, colour response, auto-exposure and white balance on the
        lens-ordered frame, one multiply by a per-pixel gain image that is rebuilt when the
        gains move by GAIN_STEP; the controls act on the frame they measured (one frame's lag, as
        a camera's control loop does). The three gains are plain floats: as numpy arrays
        their bookkeeping cost a tenth of the frame."""
        k = (2.0 ** self._ev) * self.lighting.level
        if self._awb_f32:  # a float32 product, as the numpy original computed it
            k = _f32(k)
            gains = tuple(_f32(k * a) * c for a, c in zip(self._awb, self.lighting.cast))
        else:
            gains = tuple(k * a * c for a, c in zip(self._awb, self.lighting.cast))
        old = self._gains
        if old is None or max(abs(g / o - 1.0) for g, o in zip(gains, old)) > GAIN_STEP:
            self._gains, top = gains, max(gains)
            g4 = np.zeros(4, np.float32)
            g4[:3] = np.array(gains) / top
            kernels.gain_image(self._vignette, g4, self._gain_img)
            self._gain_scale = top / 255.0
        img = cv2.multiply(self._out, self._gain_img, scale=self._gain_scale)
        if self.effects.auto_exposure:
            self._adapt(cv2.mean(img.reshape(-1, 1, 4))[:3])
        return img

    def _adapt(self, mean: Sequence[float]) -> None:
        grey = (mean[0] + mean[1] + mean[2]) / 3
        a_e = 1.0 - math.exp(-FRAME_S / AE_TAU_S)
        self._ev = min(max(self._ev + a_e * math.log2(AE_TARGET_DN / max(grey, 1.0)), -3.0),
                       3.0)
        a_w = 1.0 - math.exp(-FRAME_S / AWB_TAU_S)
        g = max(grey, 1.0)
        awb = [a * (1.0 + a_w * (1.0 / max(m / g / c, 0.2) - 1.0) * 0.5)
               for a, m, c in zip(self._awb, mean, self.lighting.cast)]
        mean_awb = (awb[0] + awb[1] + awb[2]) / 3
        self._awb, self._awb_f32 = tuple(a / mean_awb for a in awb), False

    def exposure_s(self) -> float:
        """Exposure time: ~12 ms at the target, longer as the auto-exposure opens up."""
        return min(max(0.012 * 2.0 ** self._ev, 0.004), 0.033)

    def _blur(self, img: np.ndarray, speed: float, yaw_rate: float) -> np.ndarray:
        t = self.exposure_s()
        k = int(round(abs(yaw_rate) * t * self.model.f))
        if k >= 2:
            img = cv2.blur(img, (k, 1))
        kv = int(round(abs(speed) * t / 0.004))  # near floor: ~4 mm a pixel
        if kv >= 2:
            img[80:] = cv2.blur(img[80:], (1, kv))
        return img


def _f32(v: float) -> float:
    """``v`` rounded to float32."""
    return struct.unpack("f", struct.pack("f", v))[0]


def _texels32(rgba: np.ndarray) -> np.ndarray:
    """A (rows, cols, 4) uint8 image as (rows, cols) uint32, one texel per word."""
    rgba = np.ascontiguousarray(rgba)
    return rgba.view(np.uint32).reshape(rgba.shape[:2])


def _with_ceiling(walls: np.ndarray) -> np.ndarray:
    """The wall atlas as RGBx with CEILING_M of ceiling above it: a ray over the walls' top
    samples ceiling without a test of its own."""
    band = np.full((int(CEILING_M * WALL_PX_PER_M), walls.shape[1], 3), CEILING_DN, np.uint8)
    rgb = np.concatenate([band, walls], axis=0)
    return np.ascontiguousarray(np.dstack([rgb, np.zeros(rgb.shape[:2], np.uint8)]))


def _direction_constants(room: RoomLayout, angles: np.ndarray) -> tuple[np.ndarray, ...]:
    """Per world direction (rad): 1/w and (wall coordinate)/w for the walls it faces, and
    the atlas-column offsets and signs of those walls (``RoomLayout.wall_start`` order)."""
    wx, wy = np.cos(angles), np.sin(angles)
    wxs = np.where(np.abs(wx) < 1e-6, 1e-6, wx)
    wys = np.where(np.abs(wy) < 1e-6, 1e-6, wy)
    inv_x, inv_y = 1.0 / wxs, 1.0 / wys
    kx = np.where(wxs > 0, room.x1, room.x0) * inv_x
    ky = np.where(wys > 0, room.y1, room.y0) * inv_y
    w, h, ppm = room.x1 - room.x0, room.y1 - room.y0, WALL_PX_PER_M
    px = np.where(wxs > 0, w, 2 * w + 2 * h) * ppm  # wall 1 runs up from y0; wall 3 down
    qx = np.where(wxs > 0, 1.0, -1.0) * ppm
    py = np.where(wys > 0, 2 * w + h, 0.0) * ppm  # wall 2 runs from x1 back; wall 0 from x0
    qy = np.where(wys > 0, -1.0, 1.0) * ppm
    return tuple(v.astype(np.float32) for v in (inv_x, inv_y, kx, ky, px, qx, py, qy, wx, wy))
