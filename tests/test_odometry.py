"""Odometry parts: the T265 frame and yaw, its thread in a real Vehicle, its safety and errors
(with a fake pyrealsense2), wheel dead reckoning, and the factory."""

import collections
import logging
import math
import sys
import threading
import time
import types

import pytest

from donkey_l2d import channels as ch
from donkey_l2d._donkeycar import import_donkeycar, new_vehicle
from donkey_l2d.parts import odometry as od
from donkey_l2d.parts.odometry import OdometryError, T265Odometry, WheelOdometry, make_odometry
from donkey_l2d.parts.speed_controller import PDSpeedController

# --- a fake pyrealsense2: the subset T265Odometry uses, with scripted poses ------------------


def V(x=0.0, y=0.0, z=0.0):
    return types.SimpleNamespace(x=x, y=y, z=z)


def Q(x=0.0, y=0.0, z=0.0, w=1.0):
    return types.SimpleNamespace(x=x, y=y, z=z, w=w)


def q_axis(axis, angle):
    """Quaternion (x, y, z, w) for a rotation of ``angle`` about a T265 axis (right-handed)."""
    s = math.sin(angle / 2)
    return tuple(s * a for a in axis) + (math.cos(angle / 2),)


def q_mul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz)


def rotate(q, v):
    """Rotate vector v by quaternion q (body -> world), independently of the part's formula."""
    qx, qy, qz, qw = q
    p = q_mul(q_mul(q, (*v, 0.0)), (-qx, -qy, -qz, qw))
    return p[:3]


UP = (0.0, 1.0, 0.0)  # T265 +Y
RIGHT = (1.0, 0.0, 0.0)  # T265 +X: pitch axis
BACK = (0.0, 0.0, 1.0)  # T265 +Z: roll axis


def pose(t=(0.0, 0.0, 0.0), v=(0.0, 0.0, 0.0), q=(0.0, 0.0, 0.0, 1.0), confidence=3):
    data = types.SimpleNamespace(translation=V(*t), velocity=V(*v), rotation=Q(*q),
                                 tracker_confidence=confidence)
    return data


class FakePoseFrame:
    def __init__(self, data):
        self.data = data

    def __bool__(self):
        return True

    def get_pose_data(self):
        return self.data


class FakeFrames:
    def __init__(self, data):
        self.data = data

    def __bool__(self):
        return self.data is not None

    def get_pose_frame(self):
        return FakePoseFrame(self.data) if self.data is not None else None


class FakePipeline:
    def __init__(self, rs):
        self.rs = rs
        self.started = False
        self.stop_calls = 0
        self.waits = 0

    def start(self, cfg):
        if self.rs.start_error:
            raise RuntimeError(self.rs.start_error)
        assert cfg.streams == [("pose", "six_dof")] and cfg.device == "905312110"
        self.started = True
        self.rs.pipelines.append(self)

    def _next(self):
        item = self.rs.script.popleft() if self.rs.script else None
        if isinstance(item, Exception):
            raise item
        return item

    def wait_for_frames(self, timeout_ms=5000):
        if not self.started or self.stop_calls:
            raise RuntimeError("wait_for_frames cannot be called before start()")
        self.waits += 1
        time.sleep(self.rs.frame_period_s)
        if self.rs.source is not None:
            return FakeFrames(self.rs.source())
        item = self._next()
        if item is None:
            time.sleep(min(timeout_ms / 1000, 0.002))
            raise RuntimeError(f"Frame didn't arrive within {timeout_ms}")
        return FakeFrames(item)

    def poll_for_frames(self):
        return FakeFrames(self._next())

    def stop(self):
        self.stop_calls += 1
        if self.stop_calls > 1:
            raise RuntimeError("stop() cannot be called before start()")  # as librealsense


class FakeConfig:
    def __init__(self):
        self.streams, self.device = [], None

    def enable_device(self, serial):
        self.device = serial

    def enable_stream(self, stream, fmt):
        self.streams.append((stream, fmt))


class FakeDevice:
    def __init__(self, name, serial):
        self.info = {"name": name, "serial_number": serial}

    def get_info(self, key):
        return self.info[key]


class FakeContext:
    def __init__(self, rs):
        self.rs = rs

    def query_devices(self):
        if self.rs.query_error:
            raise RuntimeError(self.rs.query_error)
        return [FakeDevice(*d) for d in self.rs.devices]


class FakeRealsense(types.SimpleNamespace):
    """Module-like stand-in for pyrealsense2; ``script`` holds poses (or exceptions) to send."""

    def __init__(self, version="2.53.1.4623", poses=()):
        super().__init__(
            __version__=version, stream=types.SimpleNamespace(pose="pose"),
            format=types.SimpleNamespace(six_dof="six_dof"),
            camera_info=types.SimpleNamespace(name="name", serial_number="serial_number"),
            config=FakeConfig)
        self.devices = [("Intel RealSense D435", "123"), ("Intel RealSense T265", "905312110")]
        self.script = collections.deque(poses)
        self.source = None  # a callable making endless poses, for the Vehicle test
        self.frame_period_s = 0.0
        self.start_error = self.query_error = None
        self.pipelines = []

    def pipeline(self):
        return FakePipeline(self)

    def context(self):
        return FakeContext(self)


class FakeClock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def approx_angle(a, b, tol=1e-9):
    return abs(math.remainder(a - b, math.tau)) < tol


# --- frame and yaw -------------------------------------------------------------------------


@pytest.mark.parametrize(("q", "yaw"), [
    ((0.0, 0.0, 0.0, 1.0), math.pi / 2),  # identity: facing forward = +y
    (q_axis(UP, math.pi / 2), math.pi),  # 90 deg left (CCW seen from above): facing -x
    (q_axis(UP, -math.pi / 2), 0.0),  # 90 deg right: facing +x
    (q_axis(UP, math.pi), -math.pi / 2),  # turned around
    (q_axis(UP, math.pi / 4), 3 * math.pi / 4),
    ((0.0, 0.0, 0.0, -1.0), math.pi / 2),  # -q is the same rotation
])
def test_yaw_for_known_rotations(q, yaw):
    assert approx_angle(od.t265_yaw(*q), yaw)


@pytest.mark.parametrize("turn", [-2.5, -1.0, 0.3, 1.2, 3.0])
@pytest.mark.parametrize(("axis", "tilt"), [(RIGHT, 0.35), (RIGHT, -0.3), (BACK, 0.5)])
def test_pitch_and_roll_do_not_change_yaw(turn, axis, tilt):
    q = q_mul(q_axis(UP, turn), q_axis(axis, tilt))  # tilt in the body, then turn
    assert approx_angle(od.t265_yaw(*q), math.pi / 2 + turn)


@pytest.mark.parametrize("turn", [0.0, 0.7, 1.9, -2.2])
def test_yaw_points_where_the_car_drives(turn):
    """Driving forward (body -Z) after a turn moves the position in the direction of yaw."""
    q = q_axis(UP, turn)
    fx, _, fz = rotate(q, (0.0, 0.0, -1.0))
    x, y = od.t265_position(fx, 0.0, fz)
    assert approx_angle(math.atan2(y, x), od.t265_yaw(*q))


def test_position_and_speed_mapping():
    assert od.t265_position(0.0, 0.0, -1.0) == (0.0, 1.0)  # T265 -Z (forward) -> +y
    assert od.t265_position(0.5, 0.3, 0.0) == (0.5, 0.0)  # T265 X (right) -> x; height dropped
    assert od.t265_speed(0.3, 5.0, -0.4) == pytest.approx(0.5)  # vertical velocity ignored


# --- T265 part with the fake ---------------------------------------------------------------


def test_run_reports_plain_numbers_in_our_frame():
    rs = FakeRealsense(poses=[pose(t=(0.2, 0.1, -1.0), v=(0.3, 0.0, -0.4),
                                   q=q_axis(UP, 0.5), confidence=2)])
    odo = T265Odometry(rs_module=rs)
    speed, x, y, yaw, conf = out = odo.run()
    assert [type(v) for v in out] == [float, float, float, float, int]
    assert (speed, x, y, conf) == (pytest.approx(0.5), pytest.approx(0.2), pytest.approx(1.0), 2)
    assert approx_angle(yaw, math.pi / 2 + 0.5)
    odo.shutdown()


def test_reset_origin_rezeroes_and_rotates_the_frame():
    turned_left = q_axis(UP, math.pi / 2)  # facing T265 -X
    rs = FakeRealsense(poses=[pose(t=(1.0, 0.0, -2.0), q=turned_left)])
    odo = T265Odometry(rs_module=rs, clock=FakeClock())
    odo.run()
    odo.reset_origin()
    _, x, y, yaw, _ = odo.run_threaded()
    assert (x, y) == (pytest.approx(0.0), pytest.approx(0.0)) and approx_angle(yaw, math.pi / 2)
    rs.script.append(pose(t=(0.0, 0.0, -2.0), q=turned_left))  # 1 m forward
    _, x, y, yaw, _ = odo.run()
    assert (x, y) == (pytest.approx(0.0, abs=1e-12), pytest.approx(1.0))
    rs.script.append(pose(t=(0.0, 0.0, -3.0), q=q_axis(UP, math.pi)))  # 1 m to its right, then
    _, x, y, yaw, _ = odo.run()  # a further left turn
    assert (x, y) == (pytest.approx(1.0), pytest.approx(1.0)) and approx_angle(yaw, math.pi)


def test_reset_before_the_first_pose_applies_to_it():
    rs = FakeRealsense()
    odo = T265Odometry(rs_module=rs, clock=FakeClock())
    odo.reset_origin()
    rs.script.append(pose(t=(3.0, 0.0, 4.0), q=q_axis(UP, -1.0)))
    _, x, y, yaw, _ = odo.run()
    assert (x, y) == (pytest.approx(0.0), pytest.approx(0.0)) and approx_angle(yaw, math.pi / 2)


def test_stale_pose_reports_nan_speed_and_zero_confidence_so_the_pd_stops():
    clock = FakeClock()
    rs = FakeRealsense()
    odo = T265Odometry(stale_after_s=0.25, rs_module=rs, clock=clock)
    speed, _, _, _, conf = odo.run()  # nothing yet
    assert math.isnan(speed) and conf == 0
    rs.script.append(pose(t=(0.0, 0.0, -0.5), v=(0.0, 0.0, -0.5)))
    assert odo.run()[0] == pytest.approx(0.5) and odo.run()[4] == 3
    clock.t += 0.2
    assert odo.run()[0] == pytest.approx(0.5)  # still fresh
    clock.t += 0.1
    speed, x, y, _, conf = odo.run()
    assert math.isnan(speed) and conf == 0
    assert (x, y) == (0.0, pytest.approx(0.5))  # the last pose is kept
    assert PDSpeedController().run(0.5, speed) == 0.0  # the documented safety behaviour
    rs.script.append(pose(t=(0.0, 0.0, -0.6), v=(0.0, 0.0, -0.4)))
    assert odo.run()[0] == pytest.approx(0.4) and odo.run()[4] == 3  # recovers


def test_lost_tracking_reports_nan_speed():
    """Tracker confidence 0: the T265's velocity is a guess, so the PD must not use it."""
    rs = FakeRealsense(poses=[pose(v=(0.0, 0.0, -0.5), confidence=0)])
    odo = T265Odometry(rs_module=rs, clock=FakeClock())
    speed, _, _, _, conf = odo.run()
    assert math.isnan(speed) and conf == 0
    rs.script.append(pose(v=(0.0, 0.0, -0.5), confidence=1))
    assert odo.run()[0] == pytest.approx(0.5)


def forward_source(speed=0.5):
    """Endless poses of a car driving straight ahead (T265 -Z) at ``speed`` from now on."""
    t0 = time.monotonic()

    def make():
        t = time.monotonic() - t0
        return pose(t=(0.0, 0.0, -speed * t), v=(0.0, 0.0, -speed))
    return make


class Recorder:
    def __init__(self):
        self.rows = []

    def run(self, *values):
        self.rows.append(values)


def test_threaded_part_in_a_donkeycar_vehicle():
    rs = FakeRealsense()
    rs.source, rs.frame_period_s = forward_source(0.5), 0.001  # a 1 kHz pose stream
    odo = T265Odometry(rs_module=rs)
    rec = Recorder()
    veh = new_vehicle()
    veh.add(odo, outputs=ch.ODOMETRY, threaded=True)
    veh.add(rec, inputs=ch.ODOMETRY)
    loops, _ = veh.start(rate_hz=500, max_loop_count=30)
    assert loops == 30 and len(rec.rows) == 30
    fresh = [r for r in rec.rows if math.isfinite(r[0])]
    assert len(fresh) >= 20, rec.rows  # the reader thread kept up from the first loops
    assert all(r[0] == pytest.approx(0.5) and r[4] == 3 for r in fresh)
    assert all(abs(r[1]) < 1e-12 and approx_angle(r[3], math.pi / 2) for r in fresh)
    ys = [r[2] for r in fresh]
    assert ys == sorted(ys) and ys[-1] > ys[0] > 0  # the car moves forward, along +y
    pipe = rs.pipelines[0]
    assert pipe.stop_calls == 1  # Vehicle.stop() shut the part down
    waits = pipe.waits
    time.sleep(0.02)
    assert pipe.waits == waits  # and its thread has exited
    assert math.isnan(odo.run_threaded()[0])  # a stopped part never reports a speed


def run_update_until(odo, done, timeout_s=2.0):
    thread = threading.Thread(target=odo.update, daemon=True)
    thread.start()
    deadline = time.monotonic() + timeout_s
    while not done() and time.monotonic() < deadline:
        time.sleep(0.001)
    odo.shutdown()
    thread.join(1.0)
    assert not thread.is_alive()


def test_update_survives_errors_and_timeouts_and_logs_rate_limited(caplog):
    errors = [RuntimeError("usb device disconnected")] * 20
    rs = FakeRealsense(poses=[*errors, pose(t=(0.0, 0.0, -1.0), v=(0.0, 0.0, -0.3))])
    odo = T265Odometry(timeout_ms=5, log_every_s=60.0, rs_module=rs)
    with caplog.at_level(logging.WARNING, logger=od.__name__):
        run_update_until(odo, lambda: odo.frames == 1 and odo.timeouts >= 3)
    assert odo.errors == 20 and odo.timeouts >= 3 and odo.frames == 1
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "usb device disconnected" in warnings[0].getMessage()
    assert odo.run_threaded()[2] == pytest.approx(1.0)  # the pose after the errors got through


def test_a_broken_pipeline_does_not_spin_a_core():
    def broken():
        raise RuntimeError("usb device disconnected")

    rs = FakeRealsense()
    rs.source = broken
    odo = T265Odometry(rs_module=rs, log_every_s=60.0)
    t0 = time.monotonic()
    run_update_until(odo, lambda: time.monotonic() - t0 > 0.1)
    assert 3 < odo.errors < 100  # a few ms back-off per error, not thousands of retries


def test_shutdown_is_idempotent_and_stops_the_pipeline():
    rs = FakeRealsense()
    odo = T265Odometry(rs_module=rs, timeout_ms=5)
    run_update_until(odo, lambda: odo.timeouts >= 1)
    odo.shutdown()
    odo.shutdown()
    assert rs.pipelines[0].stop_calls == 1
    odo.update()  # a late thread start returns at once
    assert odo.run()[4] == 0


def test_shutdown_before_the_thread_started():
    rs = FakeRealsense()
    odo = T265Odometry(rs_module=rs)
    t0 = time.monotonic()
    odo.shutdown()
    assert time.monotonic() - t0 < 0.1 and rs.pipelines[0].stop_calls == 1


# --- error paths ---------------------------------------------------------------------------


class RaisingFinder:
    """Meta-path finder that makes ``import pyrealsense2`` fail the way a broken install does."""

    def __init__(self, exc):
        self.exc = exc

    def find_spec(self, name, path=None, target=None):
        if name == "pyrealsense2":
            raise self.exc
        return None


def test_pyrealsense2_not_installed(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)  # import raises ModuleNotFoundError
    with pytest.raises(OdometryError, match="not installed") as err:
        T265Odometry()
    msg = str(err.value)
    for words in ("v2.53.1", "-DBUILD_PYTHON_BINDINGS=ON", "udev rules",
                  "2.54", "Python 3.11", "libusb-1.0"):
        assert words in msg


@pytest.mark.parametrize("exc", [
    ImportError("libusb-1.0.so.0: cannot open shared object file: No such file or directory"),
    OSError("libusb-1.0.so.0: cannot open shared object file"),
])
def test_libusb_missing(monkeypatch, exc):
    monkeypatch.delitem(sys.modules, "pyrealsense2", raising=False)
    monkeypatch.setattr(sys, "meta_path", [RaisingFinder(exc), *sys.meta_path])
    with pytest.raises(OdometryError, match="cannot load the system library libusb-1.0") as err:
        T265Odometry()
    assert "apt-get install libusb-1.0-0" in str(err.value)
    assert "2.53.1" not in str(err.value)  # pyrealsense2 itself is there: no build recipe


@pytest.mark.parametrize("version", ["2.54.1.5216", "2.55.1", "3.0.0"])
def test_pyrealsense2_too_new_for_the_t265(version):
    with pytest.raises(OdometryError, match="no T265 support") as err:
        T265Odometry(rs_module=FakeRealsense(version=version))
    assert version in str(err.value) and "2.53.1" in str(err.value)


def test_pyrealsense2_without_a_pose_stream():
    rs = FakeRealsense(version=None)
    rs.stream = types.SimpleNamespace(depth="depth")
    with pytest.raises(OdometryError, match="no T265 support.*no rs.stream.pose"):
        T265Odometry(rs_module=rs)


def test_no_t265_plugged_in():
    rs = FakeRealsense()
    rs.devices = [("Intel RealSense D435", "123")]
    with pytest.raises(OdometryError, match="no T265 found.*D435.*USB 3"):
        T265Odometry(rs_module=rs)
    rs.devices = []
    with pytest.raises(OdometryError, match="no T265 found.*none"):
        T265Odometry(rs_module=rs)


def test_device_query_failure():
    rs = FakeRealsense()
    rs.query_error = "failed to open usb interface: Permission denied"
    with pytest.raises(OdometryError, match="Permission denied.*udev"):
        T265Odometry(rs_module=rs)


def test_pipeline_start_failure():
    rs = FakeRealsense()
    rs.start_error = "No device connected"
    with pytest.raises(OdometryError, match="did not start.*No device connected.*replug"):
        T265Odometry(rs_module=rs)


def test_bad_arguments():
    with pytest.raises(ValueError, match="stale_after_s"):
        T265Odometry(stale_after_s=0.0, rs_module=FakeRealsense())
    with pytest.raises(ValueError, match="cam_offset_m"):
        WheelOdometry(cam_offset_m=-0.1)


# --- wheel odometry ------------------------------------------------------------------------


def drive(odo, distance, steering, step=0.01, speed=0.5):
    """Feed cumulative distances 0..distance (like donkeycar's Odometer) with fixed steering."""
    n = max(1, round(distance / step))
    return [odo.run(distance * i / n, speed, steering) for i in range(n + 1)]


def test_wheel_tolerates_missing_inputs_on_the_first_loops():
    odo = WheelOdometry()
    speed, x, y, yaw, conf = odo.run(None, None, None)
    assert math.isnan(speed) and conf == 0
    assert (x, y, yaw) == pytest.approx((0.0, 0.0, math.pi / 2))
    assert odo.run(5.0, None, None)[1:] == pytest.approx((0.0, 0.0, math.pi / 2, 1))  # baseline
    assert math.isnan(odo.run(5.0, None, None)[0])


def test_wheel_straight_line():
    odo = WheelOdometry(curvature_per_unit=-2.067)  # linear map: straight at u = trim
    speed, x, y, yaw, conf = drive(odo, 2.0, od.STEER_TRIM)[-1]
    assert (speed, conf) == (pytest.approx(0.5), 1)
    assert (x, y) == (pytest.approx(0.0, abs=1e-9), pytest.approx(2.0))
    assert yaw == pytest.approx(math.pi / 2)


def test_wheel_default_map_is_the_real_cars():
    odo = WheelOdometry()
    assert odo.curvature(od.STEER_TRIM) == pytest.approx(0.015)
    assert 1.85 < -odo.curvature(1.0) < 1.95 and 2.0 < odo.curvature(-1.0) < 2.05  # about 2 1/m
    assert odo.curvature(5.0) == odo.curvature(1.0)  # commands are clipped like the servo's
    _, x, y, yaw, _ = drive(odo, 2.0, od.STEER_TRIM)[-1]  # trim: nearly straight
    assert abs(x) < 0.05 and y == pytest.approx(2.0, abs=0.01)


@pytest.mark.parametrize(("steering", "side"), [(-1.0, -1), (1.0, +1)])
def test_wheel_full_lock_circle(steering, side):
    odo = WheelOdometry()
    kappa = odo.curvature(steering)
    rows = drive(odo, 2 * math.pi / abs(kappa), steering, step=0.005)
    xs, ys = [r[1] for r in rows[:-1]], [r[2] for r in rows[:-1]]
    cx, cy = sum(xs) / len(xs), sum(ys) / len(ys)  # evenly sampled full circle: its centre
    radii = [math.hypot(x - cx, y - cy) for x, y in zip(xs, ys)]
    assert max(radii) - min(radii) < 1e-3 and 0.45 < radii[0] < 0.55  # radius about 0.5 m
    assert radii[0] == pytest.approx(math.hypot(1 / kappa, od.CAM_OFFSET_M), rel=1e-3)
    assert math.copysign(1, cx) == side  # left lock circles to the left, right to the right
    speed, x, y, yaw, _ = rows[-1]
    assert (x, y) == (pytest.approx(0.0, abs=1e-6), pytest.approx(0.0, abs=1e-6))
    assert approx_angle(yaw, math.pi / 2, 1e-6)
    assert speed > 0.5  # the camera point swings around the rear axle


def test_wheel_front_axle_encoder_covers_more_distance_per_lap():
    """donkeycar's Bicycle measures the front axle, which runs on a wider circle in a bend."""
    rear, front = WheelOdometry(cam_offset_m=0.0), WheelOdometry(cam_offset_m=0.0,
                                                                 encoder_axle="front")
    kappa = rear.curvature(-1.0)
    lap_rear = 2 * math.pi / kappa
    lap_front = lap_rear * math.hypot(1.0, kappa * od.WHEELBASE_M)  # R_front = hypot(R, L)
    for odo, lap in ((rear, lap_rear), (front, lap_front)):
        _, x, y, yaw, _ = drive(odo, lap, -1.0)[-1]
        assert (x, y) == (pytest.approx(0.0, abs=1e-9), pytest.approx(0.0, abs=1e-9))
        assert approx_angle(yaw, math.pi / 2, 1e-9)
    with pytest.raises(ValueError, match="encoder_axle"):
        WheelOdometry(encoder_axle="middle")


def test_wheel_reset_origin_and_distance_glitch():
    odo = WheelOdometry(curvature_per_unit=-2.0, steering_trim=0.0)
    drive(odo, 1.0, -0.5)  # some left arc
    odo.reset_origin()
    assert odo.run(1.0, 0.5, 0.0)[1:4] == pytest.approx((0.0, 0.0, math.pi / 2))
    odo.run(1.5, 0.5, 0.0)
    assert odo.run(40.0, 0.5, 0.0)[1:3] == (pytest.approx(0.0), pytest.approx(0.5))  # dropped
    assert odo.run(40.5, 0.5, 0.0)[2] == pytest.approx(1.0)


def test_wheel_odometry_after_donkeycars_odometer_in_a_vehicle():
    import_donkeycar()
    from donkeycar.parts.odometer import Odometer

    class Tacho:  # stands in for a Tachometer: (revolutions, timestamp), 0.5 rev per 50 ms
        def __init__(self):
            self.i = -1

        def run(self):
            self.i += 1
            return 0.5 * self.i, 1000.0 + 0.05 * self.i

    class Steer:
        def run(self):
            return od.STEER_TRIM

    veh = new_vehicle()
    veh.add(Tacho(), outputs=["enc/revolutions", "enc/timestamp"])
    veh.add(Odometer(distance_per_revolution=0.2), inputs=["enc/revolutions", "enc/timestamp"],
            outputs=["enc/distance", "enc/speed", "enc/timestamp"])
    veh.add(Steer(), outputs=[ch.PILOT_ANGLE])
    veh.add(WheelOdometry(curvature_per_unit=-2.0), inputs=["enc/distance", "enc/speed",
                                                            ch.PILOT_ANGLE], outputs=ch.ODOMETRY)
    loops, _ = veh.start(rate_hz=100_000, max_loop_count=30)
    assert loops == 30
    speed, x, y, _, conf = veh.mem.get(ch.ODOMETRY)
    assert speed == pytest.approx(2.0) and conf == 1  # 0.1 m per 50 ms
    assert (x, y) == (pytest.approx(0.0, abs=1e-9), pytest.approx(2.9))


# --- factory -------------------------------------------------------------------------------


def test_factory():
    rs = FakeRealsense()
    t265 = make_odometry("t265", rs_module=rs, stale_after_s=0.5)
    assert isinstance(t265, T265Odometry) and t265.stale_after_s == 0.5
    t265.shutdown()
    wheel = make_odometry("Wheel", wheelbase=0.2)  # as donkey_l2d.hardware calls it
    assert isinstance(wheel, WheelOdometry) and wheel.wheelbase == 0.2
    with pytest.raises(ValueError, match="t265, wheel"):
        make_odometry("gps")
