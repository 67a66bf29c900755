"""The sim world: ground truth, the expert's laps, sensors, and clear errors for bad actions."""

import json
import math

import numpy as np
import pytest

from donkey_l2d.parts.speed_controller import PDSpeedController
from donkey_l2d.sim.expert import ExpertDriver
from donkey_l2d.sim.tracks import CAR_WIDTH_M, Pose, load_track_file
from donkey_l2d.sim.world import SimConfig, SimWorld


def _expert_run(world, steps, speed=0.5, lateral_accel=None, max_throttle=0.5):
    expert = ExpertDriver(world.track, world.car.p, speed=speed, lateral_accel=lateral_accel)
    pd = PDSpeedController(max_throttle=max_throttle)
    world.reset()
    off = 0
    for _ in range(steps):
        t = world.truth
        measured = world.odometry()[0]
        angle, setpoint = expert.act(t.x, t.y, t.heading, measured)
        t = world.step(angle, pd.run(setpoint, measured))
        off += t.off_track
    return world.truth, off


@pytest.mark.parametrize("track", ["1", "2", "3", "random:3", "random:8"])
def test_expert_drives_three_laps_without_leaving(track):
    world = SimWorld(SimConfig(track=track, seed=11))
    truth, off = _expert_run(world, 1000)
    assert off == 0
    assert truth.laps >= 3, truth
    assert abs(truth.lateral) < world.track.width / 2


@pytest.mark.parametrize("track", ["1", "2", "3"])
def test_flying_laps_take_as_long_as_on_the_real_car(track):
    """At 0.5 m/s the sim's flying laps match the real logs' median within 6 %."""
    world = SimWorld(SimConfig(track=track, seed=2))
    truth, _ = _expert_run(world, 1000)
    doc = load_track_file()["tracks"][world.track.name]
    real = doc["laps"]["flying_lap_time_s"]["median"]
    flying = np.median(truth.lap_times[1:])
    assert flying == pytest.approx(real, rel=0.06), (truth.lap_times, real)
    assert len(truth.lap_times) == truth.laps
    assert truth.lap_times[0] > flying  # the first lap starts from standstill


def _place(world, lateral, along=1.0, yaw=0.0):
    p = world.track.point_at(along)
    x = p.x - lateral * math.sin(p.heading)
    y = p.y + lateral * math.cos(p.heading)
    world.reset(start=Pose(x, y, p.heading + yaw))
    return world.truth


def test_off_track_means_no_part_of_the_car_on_the_band():
    world = SimWorld(SimConfig(track="1", seed=0))
    half = world.track.width / 2
    assert not _place(world, 0.0).off_track
    assert not _place(world, half + 0.05).off_track  # centre off the band, body still on it
    assert not _place(world, -(half + 0.05)).off_track
    assert _place(world, half + CAR_WIDTH_M / 2 + 0.04).off_track
    assert _place(world, -(half + CAR_WIDTH_M / 2 + 0.04)).off_track
    # across the band, nose out: the rear corners are still on it
    assert not _place(world, half + 0.01, yaw=math.pi / 2).off_track


def test_leaving_the_track_is_detected_while_driving():
    world = SimWorld(SimConfig(track="2", seed=0))
    world.reset()
    for _ in range(300):  # full right lock on a CCW track: out within seconds
        t = world.step(1.0, 0.21)
        if t.off_track:
            break
    assert t.off_track and t.step < 300
    assert abs(t.lateral) > world.track.width / 2


def test_sensors_at_reset():
    world = SimWorld(SimConfig(track="3", seed=4))
    obs = world.reset()
    assert obs.image.shape == (120, 160, 3) and obs.image.dtype == np.uint8
    assert (obs.x, obs.y) == pytest.approx((0.0, 0.0), abs=1e-9)
    assert obs.speed < 0.06  # at rest: sensor noise only
    assert world.truth.progress == 0.0 and world.truth.laps == 0


def test_seeded_worlds_are_reproducible_and_seeds_differ():
    def run(seed):
        w = SimWorld(SimConfig(track="1", seed=seed))
        for _ in range(50):
            w.step(0.0, 0.2)
        return w.truth, w.observe().image

    (a, ia), (b, ib), (c, _) = run(5), run(5), run(6)
    assert a == b and np.array_equal(ia, ib)
    assert a != c


@pytest.mark.parametrize("look", ["clean", "room"])
def test_an_episode_does_not_depend_on_how_long_the_car_waited(look):
    """A car waiting for weights keeps rendering and stepping (the room's auto-exposure
    adapting meanwhile) for as long as the trainer takes: the next episode must not care."""
    def next_episode(waiting_loops):
        w = SimWorld(SimConfig(track="1", seed=3, look=look))
        for _ in range(waiting_loops):
            w.observe()
            w.step(0.0, 0.0)
        w.reset()
        for _ in range(30):
            w.step(0.1, 0.3)
        return w.truth, w.observe().image

    (a, ia), (b, ib) = next_episode(0), next_episode(7)
    assert a.progress > 0.1 and a == b and np.array_equal(ia, ib)


def test_camera_sees_a_slightly_older_pose():
    world = SimWorld(SimConfig(track="1", seed=0, obs_latency_ms=(25.0, 25.0),
                               timing_jitter=False))
    world.reset()
    for _ in range(40):
        world.step(0.114, 0.22)
    cam, now = world.camera_pose(), world.truth
    lag = math.hypot(now.x - cam.x, now.y - cam.y)
    assert lag == pytest.approx(0.025 * now.speed, rel=0.15)


@pytest.mark.parametrize("action", [(float("nan"), 0.2), (0.0, float("-inf")), ("left", 0.1),
                                    (None, 0.1)])
def test_bad_action_is_a_clear_error(action):
    world = SimWorld(SimConfig(track="1", seed=0))
    with pytest.raises(ValueError, match="non-finite action|two numbers"):
        world.step(*action)
    assert world.truth.step == 0  # nothing was applied


def test_truth_is_json_friendly():
    world = SimWorld(SimConfig(track="1", seed=0))
    t = world.step(0.0, 0.2)
    json.dumps(t.__dict__)
