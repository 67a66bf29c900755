"""Random tracks: closed, simple, CCW, drivable, one readable band, like the real tracks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from donkey_l2d.sim.trackgen import random_track
from donkey_l2d.sim.tracks import DEFAULT_WIDTH_M, Track, TrackError, load_track

SEEDS = range(30)


@pytest.fixture(scope="module")
def tracks() -> list[Track]:
    return [random_track(s) for s in SEEDS]


def _signed_area(p: np.ndarray) -> float:
    x, y = p.T
    return float(0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def test_closed_evenly_spaced_and_sized(tracks):
    for t in tracks:
        seg = np.linalg.norm(np.roll(t.centerline, -1, axis=0) - t.centerline, axis=1)
        assert t.centerline.shape == (256, 2), t.name
        # the closing segment (last -> first point) is an ordinary one: no gap, no overlap
        assert abs(seg[-1] - seg.mean()) < 1e-3 * seg.mean(), (t.name, seg[-1], seg.mean())
        assert seg.std() < 1e-3 * seg.mean(), (t.name, seg.std(), seg.mean())
        assert 5.5 - 1e-6 <= t.length <= 7.5 + 1e-6, (t.name, t.length)


def test_simple_ccw_and_one_band(tracks):
    for t in tracks:
        assert not t.self_intersects(), t.name
        assert _signed_area(t.centerline) > 0.0, t.name
        clearance = t.min_clearance(skip_m=2.0 * t.width)
        assert clearance >= 1.75 * t.width, (t.name, clearance)
        assert t.meta["family"] in {"oval", "peanut", "kidney", "polygon"}, t.meta


def test_curvature_drivable_and_like_the_real_tracks(tracks):
    peaks = np.array([np.abs(t.curvature()).max() for t in tracks])
    means = np.array([np.abs(t.curvature()).mean() for t in tracks])
    assert peaks.min() >= 1.2 and peaks.max() <= 2.2, (peaks.min(), peaks.max())
    # real tracks: mean |curvature| ~0.9-1.05 1/m (L2D_FACTS.md), peaks 2.2-2.4
    assert 0.6 <= means.mean() <= 1.4, means.mean()
    real = [load_track(n) for n in ("1", "2", "3")]
    real_mean = np.mean([np.abs(t.curvature()).mean() for t in real])
    assert abs(means.mean() - real_mean) < 0.3, (means.mean(), real_mean)
    assert np.median(peaks) >= 1.6, np.median(peaks)
    # driven counter-clockwise like the real loops: the heading turns by +2 pi once round
    for t in tracks:
        seg = np.roll(t.centerline, -1, axis=0) - t.centerline
        h = np.arctan2(seg[:, 1], seg[:, 0])
        turning = float(np.angle(np.exp(1j * (h - np.roll(h, 1)))).sum())
        assert abs(turning - 2.0 * math.pi) < 1e-9, (t.name, turning)
        k = t.curvature()
        assert k[k > 0].sum() > 2.0 * -k[k < 0].sum(), t.name  # left turns dominate


def test_a_mix_of_shapes(tracks):
    families = {t.meta["family"] for t in tracks}
    assert families == {"oval", "peanut", "kidney", "polygon"}, families
    concave = sum(t.curvature().min() < -0.3 for t in tracks)
    assert 5 <= concave <= 25, concave  # some kidneys/peanuts with a right-hand bend, not all


def test_start_pose_is_first_point_along_the_centerline(tracks):
    for t in tracks:
        p0, p1, pm = t.centerline[0], t.centerline[1], t.centerline[-1]
        assert np.allclose([t.start.x, t.start.y], p0), (t.name, t.start, p0)
        tangent = math.atan2(p1[1] - pm[1], p1[0] - pm[0])
        assert abs(math.remainder(t.start.heading - tangent, 2 * math.pi)) < 1e-6, t.name
        s = t.project(t.start.x, t.start.y).s
        assert min(s, t.length - s) < 1e-6, (t.name, s)


def test_meta(tracks):
    for s, t in zip(SEEDS, tracks):
        assert t.name == f"random:{s}"
        assert t.meta["seed"] == s and t.meta["tries"] >= 1 and t.meta["generator"]
        assert t.width == DEFAULT_WIDTH_M


def test_deterministic_and_seed_dependent():
    a, b, c = random_track(3), random_track(3), random_track(4)
    assert np.array_equal(a.centerline, b.centerline) and a.start == b.start
    assert a.meta == b.meta
    assert not np.allclose(a.centerline, c.centerline)
    shapes = {random_track(s).centerline[::16].round(3).tobytes() for s in range(10)}
    assert len(shapes) == 10


def test_does_not_touch_global_random_state():
    np.random.seed(123)
    before = np.random.get_state()[1].copy()
    random_track(7)
    assert np.array_equal(np.random.get_state()[1], before)


def test_load_track_random_matches():
    for t in (load_track("random:5"), load_track("random", seed=5)):
        ref = random_track(5)
        assert t.name == ref.name and np.array_equal(t.centerline, ref.centerline)
        assert t.start == ref.start


def test_options_are_honoured():
    t = random_track(11, width=0.3, length_range=(9.0, 10.0), max_curvature=1.8, n_points=128)
    assert t.centerline.shape == (128, 2) and t.width == 0.3
    assert 9.0 - 1e-6 <= t.length <= 10.0 + 1e-6
    assert np.abs(t.curvature()).max() <= 1.8
    assert t.min_clearance(skip_m=0.6) >= 1.75 * 0.3
    fixed = random_track(2, length_range=(6.0, 6.0))
    assert abs(fixed.length - 6.0) < 1e-3


@pytest.mark.parametrize("kwargs, match", [
    ({"seed": -1}, "seed"),
    ({"seed": 1.5}, "seed"),
    ({"seed": "7"}, "seed"),
    ({"seed": True}, "seed"),
    ({"seed": 0, "width": math.nan}, "width"),
    ({"seed": 0, "width": math.inf}, "width"),
    ({"seed": 0, "width": 0.0}, "width"),
    ({"seed": 0, "width": 3.0}, "too wide"),
    ({"seed": 0, "length_range": ()}, "length_range"),
    ({"seed": 0, "length_range": (7.0, 6.0)}, "length_range"),
    ({"seed": 0, "length_range": (-1.0, 6.0)}, "length_range"),
    ({"seed": 0, "length_range": (6.0, math.nan)}, "length_range"),
    ({"seed": 0, "max_curvature": math.inf}, "max_curvature"),
    ({"seed": 0, "max_curvature": 0.5}, "max_curvature"),
    ({"seed": 0, "n_points": 8}, "n_points"),
    ({"seed": 0, "max_tries": 0}, "max_tries"),
])
def test_bad_inputs_raise_track_error(kwargs, match):
    with pytest.raises(TrackError, match=match):
        random_track(**kwargs)


def test_unmeetable_constraints_raise_after_max_tries():
    # 0.8 m wide: a 1.4 m gap is needed, which only near-circles of 7.5 m manage, too gentle
    with pytest.raises(TrackError, match="no shape met the constraints in 5 tries"):
        random_track(0, width=0.8, max_tries=5)


def test_load_track_bad_random_seed():
    with pytest.raises(TrackError, match="seed"):
        load_track("random:abc")
    with pytest.raises(TrackError, match="seed"):
        load_track("random:-3")
