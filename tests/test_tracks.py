"""The three real L2D tracks load as the data file describes them; bad input fails clearly."""

import json
import math

import numpy as np
import pytest

from donkey_l2d.sim.tracks import (
    CAR_WIDTH_M,
    DEFAULT_WIDTH_M,
    Track,
    TrackError,
    load_track,
    load_track_file,
)

REAL = ["1", "2", "3"]


@pytest.fixture(scope="module")
def doc():
    return load_track_file()


@pytest.mark.parametrize("name", REAL)
def test_length_matches_data_file(name, doc):
    t = load_track(name)
    expected = doc["tracks"][t.name]["length_m"]
    assert abs(t.length - expected) / expected < 0.05, (t.length, expected)
    assert 5.5 < t.length < 7.5


@pytest.mark.parametrize("name", REAL)
def test_peak_curvature_matches_data_file(name, doc):
    t = load_track(name)
    expected = doc["tracks"][t.name]["curvature"]["max_abs_1pm"]
    peak = float(np.abs(t.curvature()).max())
    assert abs(peak - expected) / expected < 0.08, (peak, expected)
    # CCW loop: total turning is +2 pi
    assert math.isclose(float(np.sum(t.curvature(1) * t._seg_len)), 2 * math.pi, rel_tol=0.02)


@pytest.mark.parametrize("name", REAL)
def test_start_pose_offset_is_kept(name, doc):
    """The real start pose lies off the driven line; the sim keeps it (L2D_FACTS, Tracks)."""
    t = load_track(name)
    p = t.project(t.start.x, t.start.y)
    expected = doc["tracks"][t.name]["start_pose"]["signed_offset_from_centerline_m"]
    assert p.lateral == pytest.approx(expected, abs=0.01)
    assert min(p.s, t.length - p.s) < 0.02  # the centerline starts at the start's projection


@pytest.mark.parametrize("name", REAL)
def test_width_is_twice_the_car_and_fits_the_real_lateral_spread(name, doc):
    """Real laps (p99 |lateral| 0.23-0.27 m) must count as on-track under our rule (some of the
    car's footprint on the band: |lateral| < w/2 + car/2), and the band must be narrow enough
    that the spread uses it (std of a uniform band w/sqrt(12) below the measured std)."""
    t = load_track(name)
    assert t.width == pytest.approx(2 * CAR_WIDTH_M) == DEFAULT_WIDTH_M
    spread = doc["tracks"][t.name]["lateral_spread_m"]["raw_start_frame_no_alignment"]
    assert spread["p99_abs"] < t.width / 2 + CAR_WIDTH_M / 2
    assert spread["p95_abs"] > 0.3 * t.width / 2
    assert t.min_clearance() > t.width  # the loop never touches itself


def test_aliases_and_custom_width():
    assert load_track("figure_8").name == "Track 1"
    assert load_track("square").name == "Track 3"
    assert load_track(2, width=0.5).width == 0.5


def test_projection_signs():
    t = load_track("1")
    p0 = t.point_at(1.0)
    left = (p0.x - 0.1 * math.sin(p0.heading), p0.y + 0.1 * math.cos(p0.heading))
    p = t.project(*left)
    assert p.lateral == pytest.approx(0.1, abs=0.005)
    assert p.s == pytest.approx(1.0, abs=0.01)


def test_unknown_track_name_lists_choices():
    with pytest.raises(TrackError, match="unknown track 'moon'.*1, 2, 3"):
        load_track("moon")


@pytest.mark.parametrize("content, match", [
    ("not json at all {", "cannot read track file"),
    ('{"tracks": {}}', "non-empty 'tracks'"),
    ('{"tracks": {"a": {"start_pose": {"x": 0, "y": 0, "heading_rad": 0}}}}',
     "missing or malformed"),
    ('{"tracks": {"a": {"centerline": [[0, 0], [1, 1]], '
     '"start_pose": {"x": 0, "y": 0, "heading_rad": 0}}}}', "must be"),
])
def test_malformed_track_file(tmp_path, content, match):
    f = tmp_path / "bad.json"
    f.write_text(content)
    with pytest.raises(TrackError, match=match):
        load_track("a", path=f)


def _circle(n=64, r=1.0):
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.column_stack([r * np.cos(a), r * np.sin(a)])


def test_non_finite_and_self_intersecting_centerlines(tmp_path):
    pts = _circle()
    pts[5, 0] = np.nan
    with pytest.raises(TrackError, match="non-finite"):
        Track("nan", pts, start=load_track("1").start)
    a = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    eight = np.column_stack([np.sin(a), np.sin(a) * np.cos(a)])  # a real figure eight
    f = tmp_path / "eight.json"
    f.write_text(json.dumps({"tracks": {"eight": {
        "centerline": eight.tolist(), "start_pose": {"x": 0, "y": 0, "heading_rad": 0}}}}))
    with pytest.raises(TrackError, match="crosses itself"):
        load_track("eight", path=f)
    with pytest.raises(TrackError, match="width"):
        Track("w", _circle(), start=load_track("1").start, width=float("inf"))
