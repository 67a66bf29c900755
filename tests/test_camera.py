"""Behaviour of the camera renderer: geometry, what the frames show, lighting variation."""

from __future__ import annotations

import math

import numpy as np
import pytest

import donkey_l2d.sim.camera as camera
from donkey_l2d.sim.camera import CameraModel, CameraRenderer, Lighting
from donkey_l2d.sim.tracks import Pose, Track, load_track

MODEL = CameraModel()
STRIP_ROWS = slice(100, 120)
STRIP_COLS = slice(20, 140)
DARK_DN = 70


@pytest.fixture(scope="module")
def tracks() -> dict[str, Track]:
    return {n: load_track(n) for n in "123"}


@pytest.fixture(scope="module")
def clean(tracks) -> dict[str, CameraRenderer]:
    return {n: CameraRenderer(t, seed=0, lighting_variation=False, noise=False)
            for n, t in tracks.items()}


@pytest.fixture(scope="module")
def varied(tracks) -> dict[str, CameraRenderer]:
    return {n: CameraRenderer(t, seed=10 + int(n)) for n, t in tracks.items()}


def strip_dark_fraction(frame: np.ndarray) -> float:
    """The naive bottom-strip detector: a pixel is dark if R, G and B are all below 70."""
    strip = frame[STRIP_ROWS, STRIP_COLS]
    return float((strip < DARK_DN).all(axis=-1).mean())


def strip_floor_points(model: CameraModel, pose) -> np.ndarray:
    vv, uu = np.mgrid[STRIP_ROWS, STRIP_COLS]
    x, y = model.pixel_to_floor(uu.ravel(), vv.ravel(), pose)
    return np.c_[x, y]


def off_track_pose(track: Track, model: CameraModel) -> tuple[tuple[float, float, float], float]:
    """0.6 m to the side of the start pose, facing away from the track (the side whose strip
    sees the floor farthest from any part of the track)."""
    p = track.start
    best = None
    for side in (1.0, -1.0):
        pose = (p.x - side * 0.6 * math.sin(p.heading), p.y + side * 0.6 * math.cos(p.heading),
                p.heading + side * math.pi / 2)
        clearance = float(track.distances(strip_floor_points(model, pose)).min())
        if best is None or clearance > best[1]:
            best = (pose, clearance)
    return best


# --- frames ------------------------------------------------------------------------------
def test_frame_is_donkeycar_image_array(varied, tracks):
    cam, p = varied["1"], tracks["1"].start
    a = cam.render(p.x, p.y, p.heading, np.random.default_rng(0))
    b = cam.render(p.x + 0.05, p.y, p.heading, np.random.default_rng(1))
    assert a.shape == (120, 160, 3) and a.dtype == np.uint8 and a.flags.c_contiguous
    assert b is not a and not np.shares_memory(a, b)
    a_copy = a.copy()
    cam.render(p.x, p.y, p.heading + 1.0)
    np.testing.assert_array_equal(a, a_copy)  # returned frames are not reused buffers
    clean = CameraRenderer(tracks["1"], seed=0, lighting_variation=False, noise=False)
    f = clean.render_pose(p)
    assert f.shape == (120, 160, 3) and f.dtype == np.uint8


@pytest.mark.parametrize("name", ["1", "2", "3"])
def test_band_is_dark_and_floor_light_at_start(name, tracks, clean):
    track, cam = tracks[name], clean[name]
    p = track.start
    frame = cam.render(p.x, p.y, p.heading).astype(int)
    r0 = cam.wall_row
    vv, uu = np.mgrid[r0:MODEL.height, 0:MODEL.width]
    x, y = MODEL.pixel_to_floor(uu.ravel(), vv.ravel(), p)
    d = track.distances(np.c_[x, y])
    px = frame[r0:].reshape(-1, 3)
    inside = d < track.width / 2 - 0.02
    outside = d > track.width / 2 + 0.03
    assert inside.sum() > 2000 and outside.sum() > 1000  # both are really in view
    brightest = px[inside].max(axis=1)
    darkest = px[outside].min(axis=1)
    assert brightest.mean() < 70 and (brightest < 90).mean() >= 0.95
    assert darkest.mean() > 110 and (darkest > 90).mean() >= 0.95


def test_far_away_floor_is_uniform_floor(clean):
    cam = clean["2"]
    f = cam.render(100.0, -50.0, 0.7)[cam.wall_row:].astype(int)
    assert f.min() > 90 and np.ptp(f[60:, 60:100].mean(axis=(0, 1))) < 30


@pytest.mark.parametrize("name", ["1", "2", "3"])
def test_bottom_strip_detector_over_random_lighting(name, tracks, varied, capsys):
    """On-track at the start pose, off-track 0.6 m beside the track facing away, with noise."""
    track, cam = tracks[name], varied[name]
    off, clearance = off_track_pose(track, MODEL)
    assert clearance > track.width / 2 + 0.1  # the off pose's strip really sees bare floor
    p = track.start
    # the start poses are the real (off-centre) ones: most, not all, of the strip is on the band
    assert (track.distances(strip_floor_points(MODEL, p)) < track.width / 2).mean() > 0.6
    rng = np.random.default_rng(1000 + int(name))
    n, correct, regimes = 50, 0, []
    for _ in range(n):
        regimes.append(cam.new_episode(rng).regime)
        on = strip_dark_fraction(cam.render(p.x, p.y, p.heading)) >= 0.10
        off_ok = strip_dark_fraction(cam.render(*off)) < 0.10
        correct += int(on and off_ok)
    rate = correct / n
    with capsys.disabled():
        print(f"\n[track {name}] strip detector correct in {rate:.0%} of {n} episodes "
              f"(harsh episodes: {n - regimes.count('nominal')})")
    assert rate >= 0.95


# --- geometry ----------------------------------------------------------------------------
def test_pixel_floor_round_trip():
    rng = np.random.default_rng(3)
    pose = Pose(1.3, -0.7, 2.1)
    u = rng.uniform(-20, 180, 500)
    v = rng.uniform(MODEL.horizon_row + 0.5, 140, 500)
    x, y = MODEL.pixel_to_floor(u, v, pose)
    assert np.all(np.isfinite(x)) and np.all(np.isfinite(y))
    uv = MODEL.floor_to_pixel(np.c_[x, y], pose)
    np.testing.assert_allclose(uv[:, 0], u, atol=1e-6)
    np.testing.assert_allclose(uv[:, 1], v, atol=1e-6)
    # and from the floor side: points ahead of the car, within the view
    fwd, left = rng.uniform(0.05, 3.0, 300), rng.uniform(-0.5, 0.5, 300)
    c, s = math.cos(pose.heading), math.sin(pose.heading)
    pts = np.c_[pose.x + c * fwd - s * left, pose.y + s * fwd + c * left]
    uv = MODEL.floor_to_pixel(pts, (pose.x, pose.y, pose.heading))
    x, y = MODEL.pixel_to_floor(uv[:, 0], uv[:, 1], pose)
    np.testing.assert_allclose(np.c_[x, y], pts, atol=1e-9)


def test_unseen_points_are_nan():
    pose = (0.0, 0.0, 0.0)
    x, y = MODEL.pixel_to_floor(np.array([80.0, 80.0]), np.array([MODEL.horizon_row - 1, 0.0]),
                                pose)
    assert np.all(np.isnan(x)) and np.all(np.isnan(y))
    uv = MODEL.floor_to_pixel(np.array([[-1.0, 0.0], [-0.2, 0.3], [1.0, 0.0]]), pose)
    assert np.all(np.isnan(uv[:2])) and np.all(np.isfinite(uv[2]))


def test_documented_geometry():
    assert MODEL.horizon_row == pytest.approx(27.16, abs=0.01)

    def ahead(v):
        return MODEL.pixel_to_floor(MODEL.cx, float(v), (0.0, 0.0, 0.0))[0]

    assert ahead(119) == pytest.approx(0.040, abs=0.001)
    assert ahead(100) == pytest.approx(0.076, abs=0.001)
    _, y_left = MODEL.pixel_to_floor(0.0, 119.0, (0.0, 0.0, 0.0))
    assert y_left == pytest.approx(0.17, abs=0.005)  # left image edge = left of the car
    assert MODEL.row_for_distance(0.89) == pytest.approx(40.0, abs=0.1)


def test_horizon_is_where_the_model_says():
    # Far floor points converge on the horizon row.
    uv = MODEL.floor_to_pixel(np.array([[1e5, 0.0], [1e5, 300.0]]), (0.0, 0.0, 0.0))
    assert uv[:, 1] == pytest.approx(MODEL.horizon_row, abs=0.01)
    # In a render, the edges of a long straight band meet at (cx, horizon_row).
    n = 40
    straight = np.linspace(0.0, 12.0, n, endpoint=False)
    a1 = np.linspace(-math.pi / 2, math.pi / 2, n, endpoint=False)
    a2 = a1 + math.pi
    centre = np.concatenate([
        np.c_[straight, np.zeros(n)], np.c_[12.0 + 2.0 * np.cos(a1), 2.0 + 2.0 * np.sin(a1)],
        np.c_[12.0 - straight, np.full(n, 4.0)], np.c_[2.0 * np.cos(a2), 2.0 + 2.0 * np.sin(a2)]])
    track = Track("stadium", centre, Pose(0.5, 0.0, 0.0), width=0.4)
    cam = CameraRenderer(track, seed=1, lighting_variation=False, noise=False)
    f = cam.render(0.5, 0.0, 0.0).max(axis=-1).astype(float)
    rows = np.arange(50, 91)  # below ~row 95 the 0.4 m band fills the whole width
    left, right = [], []
    for v in rows:
        dark = f[v] < 100.0
        assert dark[80]
        cols = np.nonzero(~dark)[0]
        lo, hi = cols[cols < 80].max(), cols[cols > 80].min()  # last light / first light column
        # sub-pixel crossing of the threshold between the light and the dark neighbour
        left.append(lo + (f[v, lo] - 100.0) / (f[v, lo] - f[v, lo + 1]))
        right.append(hi - (f[v, hi] - 100.0) / (f[v, hi] - f[v, hi - 1]))
    bl, al = np.polyfit(rows, left, 1)
    br, ar = np.polyfit(rows, right, 1)
    v_meet = (ar - al) / (bl - br)
    assert v_meet == pytest.approx(MODEL.horizon_row, abs=1.0)
    assert al + bl * v_meet == pytest.approx(MODEL.cx, abs=1.0)
    # the band edge is where floor_to_pixel puts the taped edge (0.2 m left) 0.3 m ahead
    u_edge, v_edge = MODEL.floor_to_pixel(np.array([[0.8, 0.2]]), (0.5, 0.0, 0.0))[0]
    assert al + bl * v_edge == pytest.approx(u_edge, abs=1.0)


def test_wall_above_the_floor(clean, tracks):
    cam, p = clean["3"], tracks["3"].start
    assert cam.wall_row == math.ceil(MODEL.row_for_distance(camera.WALL_DISTANCE_M))
    assert MODEL.horizon_row < cam.wall_row < 40  # hidden by the 40-row top crop
    a = cam.render(p.x, p.y, p.heading)
    b = cam.render(p.x + 0.3, p.y - 0.2, p.heading)
    c = cam.render(p.x, p.y, p.heading + 0.5)
    np.testing.assert_array_equal(a[: cam.wall_row], b[: cam.wall_row])  # far away: no parallax
    assert not np.array_equal(a[cam.wall_row:], b[cam.wall_row:])
    assert not np.array_equal(a[: cam.wall_row], c[: cam.wall_row])  # but it turns with the car
    assert a[: cam.wall_row].min() > DARK_DN


def test_far_rows_use_mip_levels_and_flicker_less(tracks, monkeypatch):
    """Sub-texel moves should barely change the far rows; without the mip levels they alias."""
    track = tracks["1"]
    pose = off_track_pose(track, MODEL)[0]

    def flicker(cam):
        x, y, h = pose
        frames = [cam.render(x + math.cos(h) * d, y + math.sin(h) * d, h).astype(float)
                  for d in np.arange(0.0, 0.02, 0.0025)]
        rows = slice(cam.wall_row, 57)
        return np.mean([np.abs(a[rows] - b[rows]).mean() for a, b in zip(frames, frames[1:])])

    mip = CameraRenderer(track, seed=0, lighting_variation=False, noise=False)
    assert len(mip.mip_rows) == camera.MIP_LEVELS and mip.mip_rows[0][1] == MODEL.height - 1
    monkeypatch.setattr(camera, "MIP_LEVELS", 1)
    plain = CameraRenderer(track, seed=0, lighting_variation=False, noise=False)
    assert plain.mip_rows == {0: (plain.wall_row, MODEL.height - 1)}
    assert flicker(mip) < 0.6 * flicker(plain)


# --- lighting ----------------------------------------------------------------------------
def test_lighting_varies_and_is_reproducible(tracks):
    track = tracks["2"]
    p = track.start
    cam = CameraRenderer(track, seed=5)
    rng = np.random.default_rng(42)
    lights = [cam.new_episode(rng) for _ in range(5)]
    assert len({(li.gain, li.gamma, li.cast) for li in lights}) == 5
    assert cam.lighting == lights[-1]
    f_last = cam.render(p.x, p.y, p.heading, np.random.default_rng(7))

    again = CameraRenderer(track, seed=5)
    rng = np.random.default_rng(42)
    lights2 = [again.new_episode(rng) for _ in range(5)]
    assert lights2 == lights
    f_again = again.render(p.x, p.y, p.heading, np.random.default_rng(7))
    np.testing.assert_array_equal(f_again, f_last)
    # no rng: the episode seeds the frames' noise, so episodes replay exactly
    replays = []
    for _ in range(2):
        again.new_episode(np.random.default_rng(9))
        replays.append([again.render(p.x, p.y, p.heading) for _ in range(3)])
    np.testing.assert_array_equal(np.array(replays[0]), np.array(replays[1]))
    assert not np.array_equal(replays[0][0], replays[0][1])  # but frames within one differ
    # different episodes look different on the same pose
    cam.new_episode(np.random.default_rng(1))
    g1 = cam.render(p.x, p.y, p.heading).astype(float)
    cam.new_episode(np.random.default_rng(2))
    g2 = cam.render(p.x, p.y, p.heading).astype(float)
    assert np.abs(g1 - g2).mean() > 3.0


def test_noise_is_per_frame_and_optional(tracks, clean):
    cam = CameraRenderer(tracks["1"], seed=0, lighting_variation=False)
    p = tracks["1"].start
    a = cam.render(p.x, p.y, p.heading).astype(float)
    b = cam.render(p.x, p.y, p.heading).astype(float)
    sd = (a - b).std() / math.sqrt(2.0)
    assert 1.0 < sd < 4.0 and cam.lighting == Lighting()
    c, d = (clean["1"].render(p.x, p.y, p.heading) for _ in range(2))
    np.testing.assert_array_equal(c, d)
    assert np.abs(a - c).mean() < 3.0  # noise is centred on the clean image


def test_lighting_ranges():
    rng = np.random.default_rng(0)
    lights = [Lighting.sample(rng) for _ in range(4000)]
    frac = {r: sum(li.regime == r for li in lights) / len(lights)
            for r in ("nominal", "glare", "dim")}
    assert 0.9 < frac["nominal"] < 0.97
    assert 0.01 < frac["glare"] < 0.06 and 0.01 < frac["dim"] < 0.06
    # typical texture track (32 DN) and floor (175 DN); and the worst combination: brightest
    # track (40 DN) in its strongest channel, darkest floor (150 DN) in its weakest channel
    # (wood's blue, 0.77 of the luminance) at the strip corner (vignetting at r^2 = 0.71)
    worst_track_nominal = []
    for li in lights:
        track = float(li.tone(32.0)) * np.mean(li.cast)
        floor = float(li.tone(175.0)) * np.mean(li.cast) * (1.0 - 0.3 * li.vignette)
        track_hi = float(li.tone(40.0)) * max(li.cast) * 1.15
        floor_lo = float(li.tone(150.0)) * min(li.cast) * 0.77 * (1.0 - 0.71 * li.vignette)
        if li.regime == "nominal":
            assert track < 62 and floor > 120 and floor_lo > 60
            worst_track_nominal.append(track_hi)
        elif li.regime == "glare":
            assert 50 < track < 95 and floor > 170
        else:
            assert 75 < floor < 125 and track < 40
        lut = li.lut()
        assert lut.dtype == np.uint8 and lut.shape == (256,)
        assert np.all(np.diff(lut.astype(int)) >= 0)
    assert np.mean(np.array(worst_track_nominal) < 70) > 0.95


def test_non_finite_pose_raises(clean):
    cam = clean["1"]
    for bad in [(math.nan, 0.0, 0.0), (0.0, math.inf, 0.0), (0.0, 0.0, -math.inf)]:
        with pytest.raises(ValueError, match="pose must be finite"):
            cam.render(*bad)
        with pytest.raises(ValueError, match="pose must be finite"):
            MODEL.pixel_to_floor(80.0, 100.0, bad)
        with pytest.raises(ValueError, match="pose must be finite"):
            MODEL.floor_to_pixel(np.zeros((1, 2)), bad)
    with pytest.raises(ValueError, match=r"\(M, 2\)"):
        MODEL.floor_to_pixel(np.zeros(3), (0.0, 0.0, 0.0))
    with pytest.raises(ValueError):
        CameraModel(hfov_deg=175.0)
