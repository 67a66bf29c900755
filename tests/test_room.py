"""The room look: the fisheye lens's geometry against the real frame's, the room renderer's
frames, its switches, and the world's start jitter."""

import math

import numpy as np
import pytest

from donkey_l2d.parts.disengagement import dark_fraction
from donkey_l2d.sim.lens import FisheyeLens
from donkey_l2d.sim.room import RoomEffects, room_for
from donkey_l2d.sim.room_camera import RoomRenderer
from donkey_l2d.sim.tracks import load_track
from donkey_l2d.sim.world import SimConfig, SimWorld


def test_lens_rays_are_unit_and_project_back():
    lens = FisheyeLens()
    rays = lens.rays.reshape(-1, 3)
    assert np.allclose(np.linalg.norm(rays, axis=1), 1.0)
    v, u = np.divmod(np.arange(len(rays)), lens.width)
    assert np.allclose(lens.project(2.0 * rays), np.stack([u, v], 1), atol=1e-9)


def test_lens_puts_a_wall_base_where_the_real_frame_has_it():
    """real_onboard_frame.png: the baseboard of a wall ~1.5-2 m ahead at rows 46-50, the
    horizon near rows 40-45 (L2D_FACTS, "The real camera view")."""
    lens = FisheyeLens()
    for d in (1.5, 1.75, 2.0):
        assert 46.0 <= lens.floor_row(d) <= 50.0
    assert 40.0 <= lens.horizon_row <= 45.0
    # the fisheye bends straight lines: a vertical wall corner near the edge leans, one in
    # the middle stays upright (the real frame's corners bend near the left and right edges)
    heights = np.linspace(-lens.height_m, 1.2, 5)

    def bow(lateral):  # the corner's middle off the chord between its ends, px
        a, m, b = lens.project(np.stack([np.full(5, 1.5), np.full(5, lateral), heights], 1))[
            [0, 2, 4]]
        return abs(np.cross(b - a, m - a)) / np.linalg.norm(b - a)

    assert bow(1.5) > 1.5 and bow(0.0) < 1e-6


@pytest.fixture(scope="module")
def track():
    return load_track("1")


def test_each_track_has_its_own_room_around_it():
    rooms = [room_for(load_track(n)) for n in "123"]
    assert len({(r.x0, r.x1, r.window) for r in rooms}) == 3
    for name, room in zip("123", rooms):
        x0, y0, x1, y1 = load_track(name).bounds(0.2)
        assert room.x0 <= x0 - 0.6 and room.x1 >= x1 + 0.6
        assert room.y0 <= y0 - 0.6 and room.y1 >= y1 + 0.6
        assert room.furniture and room.window[2] > 0


def test_frames_on_the_band_read_dark_in_the_detector_strip(track):
    """The strip's dark fraction on the sheet, as on the real frame (97 %), and light on the
    floor beside it."""
    cam = RoomRenderer(track, seed=0)
    p = track.point_at(1.0)
    for _ in range(20):  # let the auto-exposure settle
        on = cam.render(p.x, p.y, p.heading)
    assert on.shape == (120, 160, 3) and on.dtype == np.uint8
    assert dark_fraction(on) > 0.9
    off_x, off_y = p.x - math.sin(p.heading) * 0.6, p.y + math.cos(p.heading) * 0.6
    for _ in range(20):
        off = cam.render(off_x, off_y, p.heading)
    assert dark_fraction(off) < 0.2


def test_auto_exposure_brings_a_dark_room_to_the_target(track):
    cam = RoomRenderer(track, seed=1)
    p = track.start
    first = cam.render(p.x, p.y, p.heading).mean()
    cam.lighting = type(cam.lighting)(level=0.5, ev0=0.0)
    cam._ev, cam._gains = 0.0, None
    dark = cam.render(p.x, p.y, p.heading).mean()
    for _ in range(60):  # 3 s
        settled = cam.render(p.x, p.y, p.heading).mean()
    assert dark < 0.75 * first and settled > 0.9 * first


def test_switches_turn_effects_off(track):
    plain = RoomEffects(parquet=False, sheet=False, gloss=False, room=False,
                        window_light=False, auto_exposure=False, motion_blur=False, noise=False)
    a = RoomRenderer(track, seed=0, effects=plain, lighting_variation=False)
    b = RoomRenderer(track, seed=5, effects=plain, lighting_variation=False)
    p = track.point_at(2.0)
    fa, fb = a.render(p.x, p.y, p.heading), b.render(p.x, p.y, p.heading)
    assert np.array_equal(fa, a.render(p.x, p.y, p.heading))  # deterministic: no noise, no AE
    full = RoomRenderer(track, seed=0, lighting_variation=False).render(p.x, p.y, p.heading)

    def texture(img):  # a patch of sheet under the car: wrinkles, gloss, noise or nothing
        return float(img[104:, 64:96].astype(float).mean(axis=2).std())

    assert max(texture(fa), texture(fb)) < 1.0 < 2.0 < texture(full)


def test_the_wall_ahead_is_where_the_room_says(track):
    cam = RoomRenderer(track, seed=0)
    r = cam.room
    x, y = 0.5 * (r.x0 + r.x1), 0.5 * (r.y0 + r.y1)
    assert cam.wall_distance(x, y, 0.0) == pytest.approx(r.x1 - x, rel=1e-5)
    assert cam.wall_distance(x, y, math.pi / 2) == pytest.approx(r.y1 - y, rel=1e-5)


def test_start_jitter_is_on_for_the_room_and_off_for_the_clean_look():
    room = SimWorld(SimConfig(look="room", seed=3))
    starts = []
    for _ in range(20):
        room.reset()
        starts.append((room.truth.x, room.truth.y, room.truth.heading))
    s = np.array(starts)
    start = room.track.start
    assert 0.01 < np.hypot(s[:, 0] - start.x, s[:, 1] - start.y).mean() < 0.08
    assert 1.0 < np.degrees(np.abs(s[:, 2] - start.heading)).mean() < 6.0
    clean = SimWorld(SimConfig(look="clean"))
    clean.reset()
    assert (clean.truth.x, clean.truth.y) == (start.x, start.y)
    assert SimWorld(SimConfig(look="clean", start_jitter=True)).config.jitters_start


def test_unknown_look_is_one_clear_error():
    with pytest.raises(ValueError, match="SimConfig.look must be one of clean, room"):
        SimConfig(look="marble")


def test_a_camera_of_the_other_look_is_one_clear_error():
    from donkey_l2d.sim.camera import CameraModel

    with pytest.raises(ValueError, match="room look's camera is a FisheyeLens"):
        SimWorld(SimConfig(look="room"), camera=CameraModel())
    with pytest.raises(ValueError, match="clean look's camera is a CameraModel"):
        SimWorld(SimConfig(look="clean"), camera=FisheyeLens())
    lens = FisheyeLens(tilt_deg=20.0)
    assert SimWorld(SimConfig(look="room"), camera=lens).renderer.model is lens
