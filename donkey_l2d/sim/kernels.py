"""The simulator's per-step loops, compiled with numba: the room look's per-ray lookups
and the track projection every step makes.

Why compiled: a room frame turns 19 200 lens rays into floor-texture and wall-atlas
lookups. As numpy expressions that was ~35 array passes over a few thousand floats each, so
the frame paid more in call overhead and trips through memory than in arithmetic; here each
group of rays is one loop. Likewise the projection onto the 256-point centerline was a dozen
array operations of 256 elements. OpenCV stays where it beats a scalar loop (the bilinear
floor remap, the glare blend, exposure, blur, noise).

These loops reproduce the arithmetic they replaced bit for bit, so the frames, and with
them every seeded result in ``results/``, do not change: the same precision (float32 for
rays, float64 for the track), the operations in the same order (numba fuses no
multiply-adds without ``fastmath``), the first of equal minima, and a nearest-neighbour
lookup that rounds half to even and clamps, as ``cv2.remap`` with ``INTER_NEAREST`` and
``BORDER_REPLICATE`` does. ``tests/test_sim_kernels.py`` holds them against the numpy and
OpenCV formulation.

Compiled code is cached next to this file (``cache=True``): only the first run after an
install pays the few seconds of compiling.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def _nearest(v: float | np.float32, hi: int) -> int | np.int64:
    """Texel index of coordinate ``v`` in [0, hi]: round half to even, then clamp."""
    r = np.int64(np.rint(v))
    return 0 if r < 0 else (hi if r > hi else r)


@numba.njit(cache=True, nogil=True)
def _floor_point(c: np.float32, s: np.float32, fx: np.ndarray, lx: np.ndarray, fy: np.ndarray,
                 ly: np.ndarray, ox: np.float32, oy: np.float32,
                 j: int) -> tuple[np.float32, np.float32]:
    """Texture coordinates of floor ray ``j`` for heading (cos ``c``, sin ``s``): the ray's
    floor point in the car frame turned into the world, plus the pose's offset ``(ox, oy)``
    (texels, at the slice's mip level). One definition for both floor kernels: their texels
    must come from the same float32 arithmetic."""
    return (c * fx[j] - s * lx[j]) + ox, (s * fy[j] + c * ly[j]) + oy


@numba.njit(cache=True, nogil=True)
def floor_coords(c: np.float32, s: np.float32, fx: np.ndarray, lx: np.ndarray, fy: np.ndarray,
                 ly: np.ndarray, ox: np.float32, oy: np.float32, mx: np.ndarray,
                 my: np.ndarray) -> None:
    """``_floor_point`` of a slice of floor rays, for OpenCV's bilinear remap. The arrays
    are the slice's own views: a loop from 0 is one LLVM vectorises (from an offset it did
    not, 5x slower)."""
    for j in range(mx.shape[0]):
        mx[j], my[j] = _floor_point(c, s, fx, lx, fy, ly, ox, oy, j)


@numba.njit(cache=True, nogil=True)
def floor_nearest(c: np.float32, s: np.float32, fx: np.ndarray, lx: np.ndarray, fy: np.ndarray,
                  ly: np.ndarray, ox: np.float32, oy: np.float32, texels: np.ndarray,
                  out: np.ndarray) -> None:
    """``_floor_point`` and a nearest lookup in ``texels`` (a mip level as uint32 RGBA),
    into ``out``: the far mip levels, where bilinear filtering adds nothing."""
    hr, hc = texels.shape[0] - 1, texels.shape[1] - 1
    for j in range(out.shape[0]):
        mx, my = _floor_point(c, s, fx, lx, fy, ly, ox, oy, j)
        out[j] = texels[_nearest(my, hr), _nearest(mx, hc)]


@numba.njit(cache=True, nogil=True)
def wall_table(consts: tuple[np.ndarray, ...], x: float, y: float, x0: float, y0: float,
               dist: np.ndarray, col: np.ndarray) -> None:
    """Per tabulated world direction, the horizontal distance from (x, y) to the wall it
    meets (the room is a box: the nearer of the two walls it faces) and that point's wall
    atlas column. ``consts`` from ``room_camera._direction_constants``; (x0, y0) the room's
    corner; all four in float64, as the pose comes."""
    inv_x, inv_y, kx, ky, px, qx, py, qy, wx, wy = consts
    cx, cy = np.float32(x - x0), np.float32(y - y0)
    fx, fy = np.float32(x), np.float32(y)
    for i in range(inv_x.shape[0]):
        tx = kx[i] - fx * inv_x[i]  # (wall x - x) / wx
        ty = ky[i] - fy * inv_y[i]
        d = min(tx, ty)
        dist[i] = d
        if tx < ty:
            col[i] = px[i] + qx[i] * (cy + d * wy[i])
        else:
            col[i] = py[i] + qy[i] * (cx + d * wx[i])


@numba.njit(cache=True, nogil=True)
def wall_rays(consts: tuple[np.ndarray, ...], x: float, y: float, x0: float, y0: float,
              shift: int, bins: np.ndarray, row0: np.float32, row_slope: np.ndarray,
              row_floor: np.float32, rf: np.ndarray, row_refl: np.ndarray, atlas: np.ndarray,
              atlas_blur: np.ndarray, walls: np.ndarray, spec: np.ndarray,
              behind: np.ndarray) -> None:
    """For the rays that may meet a wall: the wall atlas's texel where they do (``walls``),
    and for the far-floor rays (the first ``len(spec)``) the blurred atlas's texel their
    mirror image meets (``spec``) and whether the wall is nearer than the floor
    (``behind``). A ray's world direction is its lens azimuth (``bins``) plus the heading
    (``shift``, in bins; a power of two of them), so the rays look their wall up in one
    table per frame instead of each meeting the room. Atlases as uint32 RGBA."""
    nb = consts[0].shape[0]
    dist = np.empty(nb, np.float32)
    col = np.empty(nb, np.float32)
    wall_table(consts, x, y, x0, y0, dist, col)
    hr, hc = atlas.shape[0] - 1, atlas.shape[1] - 1
    texel_col = np.empty(nb, np.int64)  # a direction's atlas column, once for all its rays
    for i in range(nb):
        texel_col[i] = _nearest(col[i], hc)
    nfar = spec.shape[0]
    for j in range(bins.shape[0]):
        k = (bins[j] + shift) & (nb - 1)
        d = dist[k]
        u = texel_col[k]
        walls[j] = atlas[_nearest(row0 - d * row_slope[j], hr), u]
        if j < nfar:
            spec[j] = atlas_blur[_nearest(row_floor - (d - rf[j]) * row_refl[j], hr), u]
            behind[j] = rf[j] > d


@numba.njit(cache=True, nogil=True)
def gain_image(vignette: np.ndarray, gains: np.ndarray, out: np.ndarray) -> None:
    """The exposure's per-pixel gain image: vignette x channel gain, cut to uint8 (numpy's
    broadcast of a column by 4 channels took 0.18 ms, a tenth of a frame, on every
    exposure step)."""
    for j in range(out.shape[0]):
        v = vignette[j]
        for ch in range(out.shape[1]):
            out[j, ch] = np.uint8(v * gains[ch])


@numba.njit(cache=True, nogil=True)
def nearest_segment(points: np.ndarray, seg: np.ndarray, seg_len2: np.ndarray, x: float,
                    y: float) -> tuple[int, float, float, float, float]:
    """The centerline segment nearest to (x, y) over the whole loop: its index, how far
    along it (0-1), the squared distance, and (x, y) minus its start point."""
    best, best_t, best_d2, best_dx, best_dy = 0, 0.0, np.inf, 0.0, 0.0
    for i in range(points.shape[0]):
        dx, dy = x - points[i, 0], y - points[i, 1]
        t = min(max((dx * seg[i, 0] + dy * seg[i, 1]) / seg_len2[i], 0.0), 1.0)
        ex, ey = dx - t * seg[i, 0], dy - t * seg[i, 1]
        d2 = ex * ex + ey * ey
        if d2 < best_d2:
            best, best_t, best_d2, best_dx, best_dy = i, t, d2, dx, dy
    return best, best_t, best_d2, best_dx, best_dy


@numba.njit(cache=True, nogil=True)
def distances(points: np.ndarray, centerline: np.ndarray, seg: np.ndarray,
              seg_len2: np.ndarray, out: np.ndarray) -> None:
    """Unsigned distance of each of (M, 2) points to the centerline: the car's outline,
    checked every step its centre is off the band."""
    for m in range(points.shape[0]):
        d2 = nearest_segment(centerline, seg, seg_len2, points[m, 0], points[m, 1])[2]
        out[m] = np.sqrt(d2)
