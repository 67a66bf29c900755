"""The simulator's compiled loops (``sim/kernels.py``) against the numpy and OpenCV
formulation they replaced: frames and projections must stay the same to the bit, or every
seeded result in ``results/`` would stop being reproducible."""

import math

import cv2
import numpy as np
import pytest

from donkey_l2d.sim import kernels
from donkey_l2d.sim.expert import ExpertDriver
from donkey_l2d.sim.room import RoomEffects
from donkey_l2d.sim.room_camera import (
    AE_TARGET_DN,
    AE_TAU_S,
    AWB_TAU_S,
    AZIMUTH_BINS,
    FRAME_S,
    GAIN_STEP,
    RoomRenderer,
)
from donkey_l2d.sim.tracks import Projection, load_track
from donkey_l2d.sim.world import SimConfig, SimWorld


def _remap(img, cols, rows, interpolation):
    return cv2.remap(img, cols.astype(np.float32)[None, :], rows.astype(np.float32)[None, :],
                     interpolation, borderMode=cv2.BORDER_REPLICATE).reshape(-1, 4)


class ArrayRoomRenderer(RoomRenderer):
    """The frame as whole-array numpy and OpenCV operations, as it was computed before the
    kernels (and the exposure's gains as numpy vectors)."""

    def _floor(self, x, y, c, s):
        a = self.floor.world_to_texel
        mx = c * self._Fx - s * self._Lx
        my = s * self._Fy + c * self._Ly
        out = np.empty((self._n_floor, 4), np.uint8)
        for k, a0, a1 in self._slices:
            sk = 2.0 ** -k
            mx[a0:a1] += np.float32((a[0, 0] * x + a[0, 2]) * sk - 0.5 + 0.5 * sk)
            my[a0:a1] += np.float32((a[1, 1] * y + a[1, 2]) * sk - 0.5 + 0.5 * sk)
            out[a0:a1] = _remap(self.floor.rgba[k], mx[a0:a1], my[a0:a1],
                                cv2.INTER_LINEAR if k < 2 else cv2.INTER_NEAREST)
        return out

    def _walls_and_gloss(self, floor, x, y, c, s):
        c0, nf = self._cand0, self._n_floor
        nfar = nf - c0
        inv_x, inv_y, kx, ky, px, qx, py, qy, wx, wy = self._dir_table
        tx = kx - np.float32(x) * inv_x
        ty = ky - np.float32(y) * inv_y
        d = np.minimum(tx, ty)
        u_x = px + qx * (np.float32(y - self.room.y0) + d * wy)
        u_y = py + qy * (np.float32(x - self.room.x0) + d * wx)
        table = np.stack([d, np.where(tx < ty, u_x, u_y)], axis=1)
        shift = int(round(math.atan2(s, c) * (AZIMUTH_BINS / math.tau)))
        du = np.take(table, (self._bin + shift) & (AZIMUTH_BINS - 1), axis=0)
        d, u = du[:, 0], du[:, 1]
        walls = _remap(self._walls4, u, self._row0 - d * self._row_slope, cv2.INTER_NEAREST)
        rows_r = self._row_floor - (d[:nfar] - self._rf[:nfar]) * self._row_refl
        spec = self._spec
        spec[c0:] = _remap(self._walls4_blur, u[:nfar], rows_r, cv2.INTER_NEAREST)
        gloss = np.ascontiguousarray(floor[:, 3])
        w = cv2.multiply(gloss, self._fresnel8, scale=1.0 / 255.0)
        glare = cv2.multiply(spec, cv2.merge([w, w, w, w]).reshape(-1, 4), scale=1.0 / 255.0)
        out = self._out
        cv2.add(floor, glare, dst=out[:nf])
        out[nf:] = walls[nfar:]
        np.copyto(out[c0:nf].view(np.uint32), walls[:nfar].view(np.uint32),
                  where=self._rf[:nfar, None] > d[:nfar, None])

    def new_episode(self, rng):
        lt = super().new_episode(rng)
        self._awb = np.asarray(lt.awb0, np.float32) if self.effects.auto_exposure \
            else np.ones(3, np.float32)
        return lt

    def _expose(self):
        gains = (2.0 ** self._ev) * self.lighting.level * self._awb * np.asarray(
            self.lighting.cast)
        if self._gains is None or np.abs(gains / self._gains - 1.0).max() > GAIN_STEP:
            self._gains, top = gains, float(gains.max())
            g4 = np.zeros(4, np.float32)
            g4[:3] = gains / top
            self._gain_img = (self._vignette[:, None] * g4).astype(np.uint8)
            self._gain_scale = top / 255.0
        img = cv2.multiply(self._out, self._gain_img, scale=self._gain_scale)
        if self.effects.auto_exposure:
            mean = np.array(cv2.mean(img.reshape(-1, 1, 4))[:3])
            grey = float(mean.mean())
            self._ev = min(max(self._ev + (1.0 - math.exp(-FRAME_S / AE_TAU_S)) * math.log2(
                AE_TARGET_DN / max(grey, 1.0)), -3.0), 3.0)
            cast = mean / max(grey, 1.0) / np.asarray(self.lighting.cast)
            awb = self._awb * (1.0 + (1.0 - math.exp(-FRAME_S / AWB_TAU_S)) * (
                1.0 / np.maximum(cast, 0.2) - 1.0) * 0.5)
            self._awb = awb / awb.mean()
        return img


def _drive(track_name, steps):
    """Camera poses and speeds of the expert driving, and a few from anywhere in the room."""
    world = SimWorld(SimConfig(track=track_name, seed=0, look="room"))
    expert = ExpertDriver(world.track, world.car.p)
    obs, poses = world.reset(), []
    for _ in range(steps):
        t = world.truth
        angle, setpoint = expert.act(t.x, t.y, t.heading, obs.speed)
        world.step(angle, 0.6 if setpoint > obs.speed else 0.0)
        cam = world.camera_pose()
        poses.append((cam.x, cam.y, cam.heading, world.car.speed))
        obs = world.observe()
    rng, room = np.random.default_rng(1), world.renderer.room
    for _ in range(20):
        poses.append((rng.uniform(room.x0 + 0.3, room.x1 - 0.3),
                      rng.uniform(room.y0 + 0.3, room.y1 - 0.3), rng.uniform(-4, 4), 1.0))
    return world.track, poses


@pytest.mark.parametrize("track_name", ["1", "2", "3"])
@pytest.mark.parametrize("effects", [RoomEffects(), RoomEffects(
    gloss=False, auto_exposure=False, motion_blur=False, noise=False)], ids=["all", "few"])
def test_frames_are_the_array_formulation_byte_for_byte(track_name, effects):
    track, poses = _drive(track_name, 120)
    new = RoomRenderer(track, seed=2, effects=effects)
    ref = ArrayRoomRenderer(track, seed=2, effects=effects)
    for episode in range(2):
        new.new_episode(np.random.default_rng(episode))
        ref.new_episode(np.random.default_rng(episode))
        rn, rr = np.random.default_rng(episode), np.random.default_rng(episode)
        for x, y, heading, speed in poses:
            a = new.render(x, y, heading, rn, speed=speed)
            b = ref.render(x, y, heading, rr, speed=speed)
            assert np.array_equal(a, b), (track_name, episode, x, y, heading)
        assert new._ev == ref._ev and new._awb == tuple(ref._awb)


def test_nearest_lookup_rounds_and_clamps_as_opencv_does():
    """Half-texel coordinates (round half to even) and coordinates off the texture (clamped,
    as BORDER_REPLICATE), which a drive on the track hardly meets."""
    rng = np.random.default_rng(0)
    tex = rng.integers(0, 256, (37, 53, 4), dtype=np.uint8)
    n = 4000
    fx = np.concatenate([rng.uniform(-80, 130, n - 8), np.arange(8) * 0.5 - 1.5]).astype(
        np.float32)
    fy = np.concatenate([rng.uniform(-60, 100, n - 8), np.arange(8) * 0.5 + 30]).astype(
        np.float32)
    zeros = np.zeros(n, np.float32)
    c, s, ox, oy = np.float32(1.0), np.float32(0.0), np.float32(0.25), np.float32(-0.5)
    out = np.empty(n, np.uint32)
    kernels.floor_nearest(c, s, fx, zeros, zeros, fy, ox, oy,
                          tex.view(np.uint32).reshape(37, 53), out)
    want = _remap(tex, fx + ox, fy + oy, cv2.INTER_NEAREST)
    assert np.array_equal(out.view(np.uint8).reshape(n, 4), want)


def test_wall_distance_uses_the_same_table_as_the_frame():
    cam = RoomRenderer(load_track("2"), seed=0)
    r = cam.room
    x, y = r.x0 + 0.7, r.y0 + 1.1
    dist = np.empty(AZIMUTH_BINS, np.float32)
    col = np.empty(AZIMUTH_BINS, np.float32)
    kernels.wall_table(cam._dir_table, x, y, r.x0, r.y0, dist, col)
    heading = 3 * math.tau / AZIMUTH_BINS * 100  # a tabulated direction
    assert cam.wall_distance(x, y, heading) == pytest.approx(dist[300], rel=1e-6)
    assert cam.wall_distance(x, y, math.pi) == pytest.approx(0.7, rel=1e-5)


def _array_project(track, x, y):
    p, seg = track.centerline, track._seg
    dx, dy = x - p[:, 0], y - p[:, 1]
    t = np.clip((dx * seg[:, 0] + dy * seg[:, 1]) / track._seg_len2, 0.0, 1.0)
    ex, ey = dx - t * seg[:, 0], dy - t * seg[:, 1]
    d2 = ex * ex + ey * ey
    i = int(np.argmin(d2))
    lateral = math.copysign(math.sqrt(d2[i]), seg[i, 0] * dy[i] - seg[i, 1] * dx[i])
    s = float(track._cum_s[i] + t[i] * track._seg_len[i])
    s = s - track.length if s >= track.length else s
    return Projection(s=s, lateral=lateral, heading=float(track._seg_heading[i]))


@pytest.mark.parametrize("track_name", ["1", "2", "3"])
def test_projection_is_the_array_formulation_to_the_bit(track_name):
    """Anywhere in the room, and on the vertices themselves (where two segments tie)."""
    track = load_track(track_name)
    x0, y0, x1, y1 = track.bounds(1.0)
    rng = np.random.default_rng(int(track_name))
    points = np.vstack([np.column_stack([rng.uniform(x0, x1, 3000), rng.uniform(y0, y1, 3000)]),
                        track.centerline])
    for x, y in points:
        assert track.project(float(x), float(y)) == _array_project(track, float(x), float(y))


@pytest.mark.parametrize("track_name", ["1", "2", "3"])
def test_distances_are_the_array_formulation_to_the_bit(track_name):
    track = load_track(track_name)
    x0, y0, x1, y1 = track.bounds(0.5)
    rng = np.random.default_rng(10 + int(track_name))
    points = np.column_stack([rng.uniform(x0, x1, 2000), rng.uniform(y0, y1, 2000)])
    p, seg = track.centerline, track._seg
    d = points[:, None, :] - p[None, :, :]
    t = np.clip((d * seg[None]).sum(-1) / track._seg_len2[None], 0.0, 1.0)
    e = d - t[..., None] * seg[None]
    want = np.sqrt((e * e).sum(-1).min(axis=1))
    assert np.array_equal(track.distances(points), want)
    assert track.distances(points[:0]).shape == (0,)
