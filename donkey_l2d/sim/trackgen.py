"""Seeded random closed tracks shaped like the three L2D tracks, for training variety.

A track is drawn from one of four shape families (``oval``, ``peanut``, ``kidney``,
``polygon``) with its sharpest bend at a random target curvature below ``max_curvature``,
scaled to a random length, resampled to evenly spaced points and checked; a shape that
fails a check is thrown away and another one is drawn (``meta["tries"]`` counts them).

What the real tracks look like (L2D_FACTS.md, "Tracks"): closed counter-clockwise loops of
5.96-7.12 m, peak centerline curvature 2.2-2.4 1/m (the car's full lock is about 2.0 1/m,
radius 0.5 m), mean |curvature| about 0.9-1.05 1/m, a 0.4 m wide band (twice the car).
Track 1 is a peanut (concave sides), Track 2 an irregular loop, Track 3 a rounded square.

The families:

* polar: ``r(t) = 1 + sum_k a_k cos(k t + phi_k) - d exp(kappa (cos(t - t0) - 1))``
  (k = 2..5; the last term is a smooth dent), then an area-preserving stretch and shear.
  ``oval``: small harmonics, strong stretch; ``peanut``: a large k = 2 term (two concave
  waists); ``kidney``: one deep dent (one concave side). A strength ``s`` in [0, 1] scales
  everything but the family's feature (the concave part), and is bisected so that the peak
  curvature at the drawn length meets the target.
* ``polygon``: 3-6 vertices at jittered angles around the origin (star-shaped, so simple),
  sometimes one pulled in (a notch, a right-hand bend); every corner is filleted with a
  circular arc of radius 1/target, then a light low-pass (~0.1 m) ramps the curvature in and
  out: straight sides joined by sharp bends, like Track 3.

The target is drawn in ``[0.65, 0.97] * max_curvature``, skewed towards the sharp end. The
curve is kept as a Fourier series, so curvature is evaluated spectrally and the final points
are taken from an 8x zero-padded (smooth) version of it.

Frame, as for the real tracks (``data/l2d_tracks.json``): the start point is the origin,
the start heading is +y (pi/2); the start is drawn among the straighter half of the loop.
"""

from __future__ import annotations

import math
import numbers
from collections import Counter
from collections.abc import Callable
from typing import Any

import numpy as np

from .tracks import DEFAULT_WIDTH_M, Pose, Track, TrackError

#: Length of the real tracks is 5.96-7.12 m (L2D_FACTS.md); a little margin either side.
DEFAULT_LENGTH_RANGE = (5.5, 7.5)
#: Peak |curvature| cap, 1/m: the real tracks peak at 2.2-2.4, the car's full lock is ~2.0.
DEFAULT_MAX_CURVATURE = 2.2
#: A track whose sharpest bend is gentler than this (1/m) is too easy to teach cornering.
MIN_PEAK_CURVATURE = 1.2
#: Two parts of the loop more than 2 widths apart along it stay this many widths apart
#: (centerline to centerline), so the dark bands leave a clear light gap between them.
CLEARANCE_FACTOR = 1.75
#: Skip distance along the loop for the clearance check, in track widths.
CLEARANCE_SKIP_WIDTHS = 2.0
DEFAULT_MAX_TRIES = 100

FAMILIES = ("oval", "peanut", "kidney", "polygon")
_FAMILY_P = (0.2, 0.25, 0.2, 0.35)
GENERATOR = "donkey_l2d.sim.trackgen/v1"

_M = 1024  # samples of the unit shape (Fourier modes)
_UPSAMPLE = 8  # zero-padding factor before the final linear resampling
_TARGET_HI = 0.97  # peak-curvature target as a fraction of max_curvature: margin for sampling
_TARGET_LO = 0.65
_BISECT_STEPS = 14


# --- argument checks ---------------------------------------------------------------------
def _check_args(seed: Any, width: Any, length_range: Any, max_curvature: Any,
                n_points: Any, max_tries: Any) -> tuple[int, float, float, float, float]:
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise TrackError(f"random track seed must be a non-negative integer, got {seed!r}")
    w = _finite(width, "width")
    if not 0.05 <= w <= 5.0:
        raise TrackError(f"random track width {w!r} m outside [0.05, 5]")
    try:
        lo, hi = (float(v) for v in length_range)
    except (TypeError, ValueError) as e:
        raise TrackError(f"length_range must be a pair (min_m, max_m), got {length_range!r}") from e
    if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo <= hi):
        raise TrackError(f"length_range {length_range!r} must satisfy 0 < min <= max (metres)")
    kmax = _finite(max_curvature, "max_curvature")
    if kmax <= 0.0:
        raise TrackError(f"max_curvature must be > 0 (1/m), got {kmax!r}")
    for name, v, least in (("n_points", n_points, 32), ("max_tries", max_tries, 1)):
        if isinstance(v, bool) or not isinstance(v, numbers.Integral) or v < least:
            raise TrackError(f"{name} must be an integer >= {least}, got {v!r}")
    if n_points > 2048:
        raise TrackError(f"n_points {n_points} too large (the checks are O(n^2)); use <= 2048")
    # Chord-arc bound: on any loop of length L the mean squared chord between points an arc s
    # apart is at most the circle's, (L / pi)^2 sin^2(pi s / L) (Fourier series + Wirtinger),
    # so no loop beats a circle of the longest length at the clearance check.
    skip, need = CLEARANCE_SKIP_WIDTHS * w, CLEARANCE_FACTOR * w
    x = min(math.pi * skip / hi, 0.5 * math.pi)
    if hi / math.pi * math.sin(x) < need:
        raise TrackError(f"width {w} m is too wide for loops of at most {hi} m: parts of the loop "
                         f"more than {skip:.2f} m apart along it must stay {need:.2f} m apart, "
                         "which not even a circle manages; use a narrower track or a longer "
                         "length_range")
    if kmax * hi < 2.0 * math.pi * 1.05:
        raise TrackError(f"max_curvature {kmax} 1/m cannot close a loop of at most {hi} m "
                         f"(a circle needs {2 * math.pi / hi:.2f} 1/m); raise either")
    return int(seed), w, lo, hi, kmax


def _finite(v: Any, name: str) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError) as e:
        raise TrackError(f"{name} must be a number, got {v!r}") from e
    if not math.isfinite(f):
        raise TrackError(f"{name} must be finite, got {v!r}")
    return f


# --- spectral curve tools ----------------------------------------------------------------
_K = np.fft.fftfreq(_M, 1.0 / _M)
_K[_M // 2] = 0.0  # drop the Nyquist mode from derivatives
_T = np.arange(_M) * (2.0 * math.pi / _M)


def _curvature_and_length(Z: np.ndarray) -> tuple[np.ndarray, float]:
    """Signed curvature at the samples and total length of the curve with spectrum ``Z``."""
    dz = np.fft.ifft(1j * _K * Z)
    ddz = np.fft.ifft(-(_K * _K) * Z)
    speed = np.abs(dz)
    kappa = (np.conj(dz) * ddz).imag / speed**3
    return kappa, float(speed.mean() * 2.0 * math.pi)


def _peak_at_length(Z: np.ndarray, length: float) -> float:
    kappa, unit_len = _curvature_and_length(Z)
    return float(np.abs(kappa).max() * unit_len / length)


def _tune(make: Callable[[float], np.ndarray], length: float, target: float,
          lo: float, hi: float) -> tuple[np.ndarray, float] | None:
    """Bisect the knob of ``make`` (peak curvature rising from ``lo`` to ``hi``) onto ``target``."""
    Z = make(hi)
    if _peak_at_length(Z, length) <= target:
        return Z, hi
    if _peak_at_length(make(lo), length) > target:
        return None
    for _ in range(_BISECT_STEPS):
        mid = 0.5 * (lo + hi)
        if _peak_at_length(make(mid), length) > target:
            hi = mid
        else:
            lo = mid
    return make(lo), lo


# --- shape families ----------------------------------------------------------------------
def _polar_params(rng: np.random.Generator, family: str) -> dict[str, Any]:
    """Shape parameters; ``*_floor`` is the part of the family's feature the tuning keeps."""
    u = rng.uniform
    kappa = u(1.5, 4.0)
    # r = 1 + a cos 2t is concave at its waists for a > 0.2; r = 1 - d exp(kappa (cos t - 1))
    # is concave at the dent for d > 1 / (1 + kappa) (sign of r^2 + 2 r'^2 - r r'').
    a2_floor = 0.22 if family == "peanut" else 0.0
    dent_floor = 1.1 / (1.0 + kappa) if family == "kidney" else 0.0
    if family == "oval":
        a = [u(0, .08), u(0, .04), u(0, .03), 0.0]
        stretch, shear, dent = u(.25, .55), u(-.2, .2), 0.0
    elif family == "peanut":
        a = [u(.24, .40), u(0, .06), u(0, .05), u(0, .02)]
        stretch, shear, dent = u(0, .2), u(-.15, .15), 0.0
    else:  # kidney
        a = [u(0, .12), u(0, .05), u(0, .03), 0.0]
        stretch, shear, dent = u(.1, .4), u(-.2, .2), dent_floor + u(.02, .2)
    return {"a": a, "phi": list(u(0, 2 * math.pi, 4)), "stretch": stretch, "shear": shear,
            "dent": dent, "dent_kappa": kappa, "dent_at": u(0, 2 * math.pi),
            "a2_floor": a2_floor, "dent_floor": dent_floor, "rotation": u(0, 2 * math.pi)}


def _polar_maker(p: dict[str, Any]) -> Callable[[float], np.ndarray] | None:
    """``make(s)``: spectrum of the polar shape at strength ``s`` in [0, 1]; at 0 only the
    family's feature floor is left (a circle for ovals). None if r(t) gets too small."""
    fixed = np.ones(_M)  # r = fixed + s * varying
    varying = np.zeros(_M)
    for k, (a, phi) in enumerate(zip(p["a"], p["phi"]), start=2):
        floor = p["a2_floor"] if k == 2 else 0.0
        wave = np.cos(k * _T + phi)
        fixed += floor * wave
        varying += (a - floor) * wave
    bump = np.exp(p["dent_kappa"] * (np.cos(_T - p["dent_at"]) - 1.0))
    fixed -= p["dent_floor"] * bump
    varying -= (p["dent"] - p["dent_floor"]) * bump
    if min(fixed.min(), (fixed + varying).min()) < 0.2:  # r is linear in s
        return None
    cos_t, sin_t, rot = np.cos(_T), np.sin(_T), np.exp(1j * p["rotation"])

    def make(s: float) -> np.ndarray:
        r = fixed + s * varying
        x, y = r * cos_t, r * sin_t
        e = math.exp(s * p["stretch"])
        x, y = e * (x + s * p["shear"] * y), y / e  # det = 1 > 0: stays CCW
        return np.fft.fft((x + 1j * y) * rot)

    return make


def _polygon_params(rng: np.random.Generator) -> dict[str, Any]:
    n = int(rng.choice([3, 4, 4, 5, 5, 6]))
    step = 2.0 * math.pi / n
    ang = np.arange(n) * step + rng.uniform(-0.25, 0.25, n) * step + rng.uniform(0, 2 * math.pi)
    rad = rng.uniform(0.75, 1.25, n)
    notch = n >= 5 and rng.uniform() < 0.4
    if notch:
        rad[int(rng.integers(n))] *= rng.uniform(0.35, 0.6)
    return {"n_vertices": n, "angles": [float(v) for v in ang], "radii": [float(v) for v in rad],
            "notch": bool(notch), "stretch": float(rng.uniform(0.0, 0.3)),
            "blend_m": float(rng.uniform(0.06, 0.12))}


def _rounded_polygon(p: dict[str, Any], length: float, radius: float) -> np.ndarray | None:
    """Spectrum of the polygon with every corner filleted at ``radius`` (m), ``length`` m long,
    sampled evenly along its arclength; None if an edge is too short for its two fillets."""
    e = math.exp(p["stretch"])
    v = np.asarray(p["radii"]) * np.exp(1j * np.asarray(p["angles"]))
    v = v.real * e + 1j * v.imag / e
    edge = np.roll(v, -1) - v  # edge i runs from vertex i to vertex i + 1
    elen = np.abs(edge)
    u = edge / elen
    turn = np.angle(u / np.roll(u, 1))  # signed turn at vertex i, + = left
    cut = np.tan(0.5 * np.abs(turn))  # fillet tangent points lie radius * cut from the vertex
    scale = (length + radius * np.sum(2.0 * cut - np.abs(turn))) / elen.sum()
    v, elen = v * scale, elen * scale
    straight = elen - radius * (cut + np.roll(cut, -1))
    if straight.min() < 0.0:
        return None
    # pieces: arc at vertex i, then the straight part of edge i
    a = v - radius * cut * np.roll(u, 1)  # where the arc at vertex i begins
    sgn = np.sign(turn)
    centre = a + 1j * sgn * radius * np.roll(u, 1)
    b = v + radius * cut * u  # where it ends
    plen = np.column_stack([radius * np.abs(turn), straight]).ravel()
    cum = np.concatenate([[0.0], np.cumsum(plen)])
    s = np.arange(_M) * (cum[-1] / _M)
    k = np.minimum(np.searchsorted(cum, s, side="right") - 1, len(plen) - 1)
    i, w = k // 2, s - cum[k]
    arc = centre[i] + (a[i] - centre[i]) * np.exp(1j * sgn[i] * w / radius)
    z = np.where(k % 2 == 0, arc, b[i] + u[i] * w)
    # a light low-pass blends straight and arc (curvature ramps over ~blend_m, no steps)
    sigma_t = p["blend_m"] * 2.0 * math.pi / cum[-1]
    return np.fft.fft(z) * np.exp(-0.5 * (_K * sigma_t) ** 2)


def _draw_shape(rng: np.random.Generator, family: str, length: float,
                target: float) -> tuple[np.ndarray, dict[str, Any]] | None:
    if family == "polygon":
        p = _polygon_params(rng)
        p["corner_radius_m"] = 1.0 / target
        Z = _rounded_polygon(p, length, p["corner_radius_m"])
        return None if Z is None else (Z, p)
    p = _polar_params(rng, family)
    make_polar = _polar_maker(p)
    if make_polar is None:
        return None
    tuned = _tune(make_polar, length, target, 0.0, 1.0)
    if tuned is None:
        return None
    p["strength"] = tuned[1]
    return tuned[0], p


# --- from spectrum to track --------------------------------------------------------------
def _resample(Z: np.ndarray, length: float, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` evenly spaced points of the curve scaled to ``length``, from a straightish start."""
    kappa, unit_len = _curvature_and_length(Z)
    Z = Z * (length / unit_len)
    U = _UPSAMPLE * _M
    Zp = np.zeros(U, dtype=complex)
    Zp[: _M // 2], Zp[-(_M // 2):] = Z[: _M // 2], Z[-(_M // 2):]
    zu = np.fft.ifft(Zp) * (U / _M)
    seg = np.abs(np.roll(zu, -1) - zu)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    straight = np.flatnonzero(np.abs(kappa) <= np.median(np.abs(kappa)))
    s0 = cum[_UPSAMPLE * int(rng.choice(straight))]
    s = (s0 + np.arange(n) * (cum[-1] / n)) % cum[-1]
    i = np.minimum(np.searchsorted(cum, s, side="right") - 1, U - 1)
    z = zu[i] + (np.roll(zu, -1)[i] - zu[i]) * ((s - cum[i]) / seg[i])
    z = z - z[0]
    heading = np.angle(z[1] - z[-1])  # central difference: tangent at the start point
    z = z * np.exp(1j * (0.5 * math.pi - heading))
    return np.column_stack([z.real, z.imag])


def _fast_clearance(pts: np.ndarray, length: float, skip: float) -> float:
    """``Track.min_clearance`` for evenly spaced points, erring low at the skip boundary."""
    n = len(pts)
    first = int(math.floor(skip * (1.0 - 1e-3) / (length / n))) + 1  # first index gap counted
    if first > n // 2:
        return math.inf
    z = pts[:, 0] + 1j * pts[:, 1]
    d = z[(np.arange(n)[:, None] + np.arange(first, n // 2 + 1)[None, :]) % n] - z[:, None]
    return float(np.sqrt((d.real**2 + d.imag**2).min()))


def _shape_reject_reason(pts: np.ndarray, length: float, width: float) -> str | None:
    """Cheap checks before building the ``Track`` (which tests for self-intersection)."""
    x, y = pts.T
    if np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) <= 0.0:
        return "clockwise"
    need = CLEARANCE_FACTOR * width + 1e-9  # fast clearance errs low: Track's is >= need
    if _fast_clearance(pts, length, CLEARANCE_SKIP_WIDTHS * width) < need:
        return "clearance"
    return None


def _stats(track: Track) -> dict[str, float]:
    k = track.curvature()
    x, y = track.centerline.T
    return {"length_m": track.length, "max_abs_curvature": float(np.abs(k).max()),
            "min_curvature": float(k.min()), "mean_abs_curvature": float(np.abs(k).mean()),
            "min_clearance_m": track.min_clearance(CLEARANCE_SKIP_WIDTHS * track.width),
            "signed_area_m2": float(0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))}


def random_track(seed: int, width: float = DEFAULT_WIDTH_M, *,
                 length_range: tuple[float, float] = DEFAULT_LENGTH_RANGE,
                 max_curvature: float = DEFAULT_MAX_CURVATURE, n_points: int = 256,
                 max_tries: int = DEFAULT_MAX_TRIES) -> Track:
    """A random closed CCW track, the same for the same arguments.

    Args:
        seed: non-negative integer; the only source of randomness (``numpy.random.default_rng``).
        width: track (dark band) width, m.
        length_range: (min, max) centerline length in m; the length is drawn uniformly in it.
        max_curvature: cap on the peak |curvature| of the centerline, 1/m.
        n_points: number of evenly spaced centerline points, starting at the start point.
        max_tries: shapes drawn before giving up.

    Returns a ``Track`` named ``random:<seed>`` whose peak |curvature| lies in
    ``[min(1.2, 0.8 * max_curvature), max_curvature]``, whose parts more than two widths apart
    along the loop stay 1.75 widths apart, starting at (0, 0) heading +y. ``meta`` records the
    seed, generator, tries, family, shape parameters and the measured statistics.

    Raises:
        TrackError: on bad arguments, or when no shape passed the checks in ``max_tries``.
    """
    seed, width, lo, hi, kmax = _check_args(seed, width, length_range, max_curvature,
                                            n_points, max_tries)
    kmin = min(MIN_PEAK_CURVATURE, 0.8 * kmax)
    clearance = CLEARANCE_FACTOR * width
    rng = np.random.default_rng(seed)
    failures: Counter[str] = Counter()
    for tries in range(1, max_tries + 1):
        family = str(rng.choice(FAMILIES, p=_FAMILY_P))
        length = float(rng.uniform(lo, hi))
        # skewed towards sharp: the real tracks peak at (or above) the car's full lock
        target = max(kmin, kmax * (_TARGET_HI - (_TARGET_HI - _TARGET_LO) * rng.uniform() ** 2))
        drawn = _draw_shape(rng, family, length, target)
        if drawn is None:
            failures["shape cannot meet the curvature target"] += 1
            continue
        Z, params = drawn
        pts = _resample(Z, length, n_points, rng)
        # the smooth curve's own peak (spectral), then the Track's estimate below, both capped
        spectral_peak = _peak_at_length(Z, length)
        reason = "peak curvature" if spectral_peak > kmax else None
        reason = reason or _shape_reject_reason(pts, length, width)
        if reason is None:
            try:  # validates again, and checks for self-intersection
                track = Track(name=f"random:{seed}", centerline=pts,
                              start=Pose(0.0, 0.0, 0.5 * math.pi), width=width)
            except TrackError:
                reason = "self-intersection"
        if reason is None and not kmin <= np.abs(track.curvature()).max() <= kmax:
            reason = "peak curvature"  # the Track's own curvature estimate is the one that counts
        if reason is not None:
            failures[reason] += 1
            continue
        stats = _stats(track)
        track.meta = {"seed": seed, "generator": GENERATOR, "tries": tries, "family": family,
                      "width_m": width, "target_peak_curvature": target,
                      "spectral_peak_curvature": spectral_peak, **stats,
                      "params": _jsonable(params)}
        return track
    raise TrackError(f"random track {seed}: no shape met the constraints in {max_tries} tries "
                     f"(width {width} m, length {lo}-{hi} m, peak curvature {kmin:.2f}-{kmax} 1/m,"
                     f" clearance {clearance:.2f} m); failures: {dict(failures)}. "
                     "Use a narrower width, a longer length_range or a larger max_curvature")


def _jsonable(p: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in p.items():
        if isinstance(v, (list, tuple, np.ndarray)):
            out[k] = [float(x) for x in v]
        elif isinstance(v, (bool, np.bool_)):
            out[k] = bool(v)
        elif isinstance(v, (int, np.integer)):
            out[k] = int(v)
        else:
            out[k] = float(v)
    return out
