"""Closed plane curves: resampling, projection, rigid alignment and Fourier smoothing.

Why numpy only: scipy is not a dependency of the package, and every step here is a few
array passes over a few hundred points.
"""

from __future__ import annotations

import numpy as np


def travelled(xy: np.ndarray) -> np.ndarray:
    """Distance driven up to each point (m); a missing pose adds nothing."""
    step = np.hypot(*np.diff(xy, axis=0).T)
    return np.concatenate([[0.0], np.cumsum(np.nan_to_num(step))])


def closed_length(pts: np.ndarray) -> float:
    return float(np.hypot(*(np.roll(pts, -1, axis=0) - pts).T).sum())


def resample_closed(pts: np.ndarray, n: int) -> np.ndarray:
    """``n`` points evenly spaced in arclength around the closed polyline ``pts``."""
    ring = np.vstack([pts, pts[:1]])
    s = travelled(ring)
    at = np.arange(n) * (s[-1] / n)
    return np.column_stack([np.interp(at, s, ring[:, 0]), np.interp(at, s, ring[:, 1])])


def project(points: np.ndarray, curve: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(normalized arclength in [0, 1), signed lateral offset, + = left of the driving
    direction) of each point's closest point on the closed polyline ``curve``."""
    seg = np.roll(curve, -1, axis=0) - curve
    seg_len2 = np.maximum((seg**2).sum(axis=1), 1e-18)
    dx = points[:, :1] - curve[None, :, 0]
    dy = points[:, 1:] - curve[None, :, 1]
    t = np.clip((dx * seg[:, 0] + dy * seg[:, 1]) / seg_len2, 0.0, 1.0)
    gx, gy = dx - t * seg[:, 0], dy - t * seg[:, 1]
    i = np.argmin(gx * gx + gy * gy, axis=1)
    rows = np.arange(len(points))
    seg_len = np.sqrt(seg_len2)
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    sigma = (cum[i] + t[rows, i] * seg_len[i]) / cum[-1]
    cross = seg[i, 0] * dy[rows, i] - seg[i, 1] * dx[rows, i]
    return sigma % 1.0, np.copysign(np.hypot(gx[rows, i], gy[rows, i]), cross)


def rigid_fit(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation and translation taking ``src`` onto the paired ``dst`` (least squares)."""
    ms, md = src.mean(axis=0), dst.mean(axis=0)
    u, _, vt = np.linalg.svd((src - ms).T @ (dst - md))
    fix = np.diag([1.0, np.sign(np.linalg.det(vt.T @ u.T))])
    rot = vt.T @ fix @ u.T
    return rot, md - rot @ ms


def _nearest(points: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """The point of ``ref`` nearest to each of ``points``."""
    d2 = (points**2).sum(axis=1)[:, None] - 2.0 * points @ ref.T + (ref**2).sum(axis=1)[None]
    return ref[np.argmin(d2, axis=1)]


def icp(src: np.ndarray, ref: np.ndarray, start: tuple[np.ndarray, np.ndarray] | None = None,
        iters: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """Rigid transform (rotation, translation) that aligns the points ``src`` to the dense
    points ``ref``, point-to-point from ``start`` (default the identity: the laps start close
    already; a previous round's transform converges in a few iterations)."""
    rot, shift = start or (np.eye(2), np.zeros(2))
    src = src[:: max(1, len(src) // 64)]  # a rigid motion has 3 parameters: 64 points hold it
    for _ in range(iters):
        nearest = _nearest(src @ rot.T + shift, ref)
        new_rot, new_shift = rigid_fit(src, nearest)
        done = np.allclose(new_rot, rot, atol=1e-5) and np.allclose(new_shift, shift, atol=1e-5)
        rot, shift = new_rot, new_shift
        if done:
            break
    return rot, shift


def fourier_smooth(pts: np.ndarray, order: int, n: int | None = None) -> np.ndarray:
    """The closed curve through the evenly spaced ``pts`` cut to harmonics 0..``order``,
    at ``n`` parameter values (default: the input's, so points stay paired)."""
    m = len(pts)
    n = n or m
    spec = np.fft.fft(pts[:, 0] + 1j * pts[:, 1])
    kept = np.zeros(n, dtype=complex)
    kept[: order + 1] = spec[: order + 1]
    kept[n - order:] = spec[m - order:]
    z = np.fft.ifft(kept) * (n / m)
    return np.column_stack([z.real, z.imag])


def left_normals(curve: np.ndarray) -> np.ndarray:
    """Unit normals to the left of the driving direction at each vertex of a closed curve."""
    tangent = np.roll(curve, -1, axis=0) - np.roll(curve, 1, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    return np.column_stack([-tangent[:, 1], tangent[:, 0]])
