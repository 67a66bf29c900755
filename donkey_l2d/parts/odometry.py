"""Odometry parts: speed, planar pose and a confidence for the policy, the PD and the episode.

Every odometry source outputs the channels of ``channels.ODOMETRY``:
``(speed m/s, x m, y m, yaw rad, confidence 0..3)`` as plain Python numbers.

Frame (the same as the track data): origin at the episode's start point, x to the car's right
at the start, y forward at the start, z up, yaw counter-clockwise from +x, so the car faces
yaw = +pi/2 at the start. The T265 reports X right, Y up, Z backward, so x = X and y = -Z.

Safety: when the source has nothing fresh to report, speed is ``float('nan')`` and confidence
0. The PD speed controller answers a non-finite measured speed with throttle 0, so a
disconnected or frozen T265 (or a silent wheel encoder) stops the car instead of letting the
controller integrate towards full throttle on a stale speed.
"""

from __future__ import annotations

import importlib
import logging
import math
import re
import threading
import time
from collections.abc import Callable
from typing import Any

logger = logging.getLogger(__name__)

#: (speed m/s, x m, y m, yaw rad, confidence 0..3), in the order of ``channels.ODOMETRY``
Odometry = tuple[float, float, float, float, int]

#: heading of the car at the start of an episode in our frame (it looks along +y)
START_YAW = math.pi / 2

NAN = float("nan")

ODOMETRY_KINDS = ("t265", "wheel")

#: Static steering map of the real car (L2D_FACTS, "The real car, measured"):
#: curvature = c - A * tanh((u - u0) / w) [1/m], positive u = right turn; u0 is the trim.
STEER_CURVATURE_C = 0.015
STEER_CURVATURE_A = 2.10
STEER_TRIM = 0.114
STEER_CURVATURE_W = 0.576

#: camera/T265 point ahead of the rear axle, as in ``donkey_l2d.sim.car.CarParams.cam_offset``
CAM_OFFSET_M = 0.15
#: HSP 94186 wheelbase, as in ``CarParams.wheelbase`` and the l2d car template
WHEELBASE_M = 0.175

BUILD_HINT = (
    "T265 support needs librealsense 2.53.1 built from source with its Python binding (PyPI's "
    "pyrealsense2 wheels start at 2.54, which removed the T265, and none is for Python 3.11): "
    "check out IntelRealSense/librealsense at tag v2.53.1; cmake .. -DBUILD_PYTHON_BINDINGS=ON "
    "-DPYTHON_EXECUTABLE=$(which python); make install; put the built pyrealsense2 on PYTHONPATH "
    "and install its udev rules (README, 'Real car': install); it also needs the system library "
    "libusb-1.0 (sudo apt-get install libusb-1.0-0)"
)


class OdometryError(RuntimeError):
    """The odometry source cannot start; the message says what to install or plug in."""


# --- frame conversions ---------------------------------------------------------------------

def wrap_angle(angle: float) -> float:
    """Angle in [-pi, pi]."""
    return math.remainder(angle, math.tau)


def t265_yaw(qx: float, qy: float, qz: float, qw: float) -> float:
    """Yaw in our frame from a T265 orientation quaternion (body -> T265 world).

    The camera looks along its body -Z. Rotated into the world, that forward vector is minus
    the third column of R(q): f = (-2(xz + wy), -2(yz - wx), -(1 - 2(x^2 + y^2))). In our
    frame its horizontal part is (f_X, -f_Z), so yaw = atan2(1 - 2(x^2 + y^2), -2(xz + wy)).
    Identity -> pi/2; a turn of a about the up axis (+Y) -> pi/2 + a; pitch and roll do not
    move the heading (only a camera pointing straight up or down leaves it undefined).
    """
    return math.atan2(1.0 - 2.0 * (qx * qx + qy * qy), -2.0 * (qx * qz + qw * qy))


def t265_position(tx: float, ty: float, tz: float) -> tuple[float, float]:
    """(x, y) in our frame from a T265 translation: x = X (right), y = -Z (forward); Y is up."""
    del ty  # height: the tracks are flat
    return tx, -tz


def t265_speed(vx: float, vy: float, vz: float) -> float:
    """Horizontal speed (m/s): bumps and the camera's bounce on its mount are not speed."""
    del vy
    return math.hypot(vx, vz)


class _Origin:
    """Software origin: poses are reported relative to the pose at the last ``reset_origin``.

    The episode starts where the car stands, facing +y: position re-zeroed, the frame rotated
    so the current heading becomes pi/2, and positions rotated with it so x stays "right at
    the start" and y "forward at the start".
    """

    def __init__(self) -> None:
        self.set(0.0, 0.0, START_YAW)

    def set(self, x: float, y: float, yaw: float) -> None:
        self.x0, self.y0 = x, y
        self.rot = START_YAW - yaw
        self.cos, self.sin = math.cos(self.rot), math.sin(self.rot)

    def apply(self, x: float, y: float, yaw: float) -> tuple[float, float, float]:
        dx, dy = x - self.x0, y - self.y0
        return (self.cos * dx - self.sin * dy, self.sin * dx + self.cos * dy,
                wrap_angle(yaw + self.rot))


# --- T265 ----------------------------------------------------------------------------------

def _import_error(exc: BaseException) -> OdometryError:
    msg = str(exc)
    if "libusb" in msg.lower():
        return OdometryError(
            f"pyrealsense2 is installed but cannot load the system library libusb-1.0 ({msg}): "
            "install it (Debian / Raspberry Pi OS: sudo apt-get install libusb-1.0-0) and retry")
    if isinstance(exc, ModuleNotFoundError) and (exc.name or "").startswith("pyrealsense2"):
        return OdometryError(f"pyrealsense2 is not installed: {BUILD_HINT}")
    return OdometryError(f"pyrealsense2 failed to import ({msg}): {BUILD_HINT}")


def _load_pyrealsense2() -> Any:
    """Import pyrealsense2 only when a T265 is asked for, so sim and wheel cars never need it."""
    try:
        rs = importlib.import_module("pyrealsense2")
        if not hasattr(rs, "pipeline"):
            # a source build installs the binding one level down (pyrealsense2/pyrealsense2.so)
            rs = importlib.import_module("pyrealsense2.pyrealsense2")
    except (ImportError, OSError) as exc:
        raise _import_error(exc) from exc
    return rs


def _version_tuple(version: Any) -> tuple[int, ...] | None:
    found = re.match(r"\s*(\d+)\.(\d+)", str(version)) if version is not None else None
    return (int(found.group(1)), int(found.group(2))) if found else None


def _check_t265_support(rs: Any) -> None:
    version = getattr(rs, "__version__", None)
    parsed = _version_tuple(version)
    has_pose = hasattr(getattr(rs, "stream", None), "pose") and hasattr(rs, "pipeline")
    if not has_pose or (parsed is not None and parsed >= (2, 54)):
        raise OdometryError(
            f"pyrealsense2 {version or '(unknown version)'} has no T265 support "
            f"(librealsense 2.54 removed it{'' if has_pose else '; no rs.stream.pose'}): "
            f"{BUILD_HINT}")


def _device_info(rs: Any, dev: Any, key: str) -> str:
    try:
        return str(dev.get_info(getattr(rs.camera_info, key)))
    except Exception:  # a half-enumerated device must not hide the others
        return "?"


def _list_devices(rs: Any) -> list:
    try:
        return list(rs.context().query_devices())
    except Exception as exc:
        raise OdometryError(
            f"could not list RealSense devices ({exc}): check the USB cable, install "
            "librealsense's udev rules (scripts/setup_udev_rules.sh) and replug the T265") from exc


def _find_t265(rs: Any, timeout_s: float = 0.0, clock: Callable[[], float] = time.monotonic,
               sleep: Callable[[float], None] = time.sleep) -> str:
    """Serial number of the first T265, so a D4xx camera on the same car is never opened.

    A T265 that was just powered shows up as a Movidius boot device (or not at all) until
    librealsense has loaded its firmware, a few seconds: keep looking for ``timeout_s``.
    """
    deadline = clock() + timeout_s
    told = False
    while True:
        names = []
        for dev in _list_devices(rs):
            name = _device_info(rs, dev, "name")
            if "T265" in name:
                return _device_info(rs, dev, "serial_number")
            names.append(name)
        if clock() >= deadline:
            break
        if not told:
            logger.warning("T265 not there yet (seen: %s): waiting up to %.0f s for it to boot",
                           ", ".join(names) or "none", timeout_s)
            told = True
        sleep(0.5)
    raise OdometryError(
        f"no T265 found after {timeout_s:.0f} s (RealSense devices seen: "
        f"{', '.join(names) or 'none'}): plug the T265 into a USB 3 port, check it with "
        "rs-enumerate-devices, and close other programs using it (realsense-viewer)")


def _start_pipeline(rs: Any, serial: str) -> Any:
    try:
        pipe = rs.pipeline()
        cfg = rs.config()
        if serial != "?":
            cfg.enable_device(serial)
        cfg.enable_stream(rs.stream.pose, rs.format.six_dof)
        pipe.start(cfg)
    except Exception as exc:
        raise OdometryError(
            f"T265 {serial} found but its pose stream did not start ({exc}): unplug and replug "
            "the T265 (it reboots into its tracking firmware), close other programs using it "
            "(realsense-viewer, another car process) and retry") from exc
    return pipe


def _is_timeout(exc: BaseException) -> bool:
    msg = str(exc).lower()
    return "didn't arrive" in msg or "timeout" in msg or "timed out" in msg


class T265Odometry:
    """Threaded part: ``run_threaded() -> (speed, x, y, yaw, confidence)`` from a T265.

    Add it with ``threaded=True``: ``update()`` waits on the T265 (200 Hz pose stream) in its
    own thread, so the 20 Hz loop only reads the latest pose under a lock and never blocks.
    Non-threaded, ``run()`` polls without waiting.

    Args:
        stale_after_s: a pose older than this is not reported: speed NaN and confidence 0,
            which makes the PD controller output throttle 0 (see the module docstring).
        timeout_ms: how long one ``wait_for_frames`` may block the reader thread; it also
            bounds how long ``shutdown()`` waits for that thread.
        log_every_s: at most one warning per this many seconds about timeouts and errors
            (counted in ``timeouts`` and ``errors``), so a flaky cable does not flood the log.
        rs_module: the pyrealsense2 module, or a stand-in with the same subset (tests);
            ``None`` imports pyrealsense2 here.
        clock: monotonic seconds (tests pass a fake one).
        discover_timeout_s: how long to wait for a T265 that is still booting.

    Raises:
        OdometryError: pyrealsense2 missing or too new for the T265, libusb missing, no T265
            plugged in, or its pose stream would not start; the message says what to do.
    """

    def __init__(self, stale_after_s: float = 0.25, timeout_ms: int = 200,
                 log_every_s: float = 5.0, rs_module: Any = None,
                 clock: Callable[[], float] = time.monotonic,
                 discover_timeout_s: float = 0.0) -> None:
        if not (math.isfinite(stale_after_s) and stale_after_s > 0):
            raise ValueError(f"T265Odometry: stale_after_s must be > 0, got {stale_after_s!r}")
        if int(timeout_ms) <= 0:
            raise ValueError(f"T265Odometry: timeout_ms must be > 0, got {timeout_ms!r}")
        if not log_every_s >= 0:
            raise ValueError(f"T265Odometry: log_every_s must be >= 0, got {log_every_s!r}")
        self.stale_after_s = float(stale_after_s)
        self.timeout_ms = int(timeout_ms)
        self.log_every_s = float(log_every_s)
        self._clock = clock
        rs = _load_pyrealsense2() if rs_module is None else rs_module
        _check_t265_support(rs)
        self.serial = _find_t265(rs, discover_timeout_s)
        self._pipe = _start_pipeline(rs, self.serial)

        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._loop_done = threading.Event()
        self._loop_started = False
        self._closed = False
        self._origin = _Origin()
        self._reset_pending = False
        self._raw = (0.0, 0.0, START_YAW)  # latest (x, y, yaw) in the T265's own frame
        self._speed = NAN
        self._confidence = 0
        self._last_pose_t: float | None = None
        self.frames = 0
        self.timeouts = 0
        self.errors = 0
        self._last_log_t = -math.inf

    # --- reading the camera ----------------------------------------------------------------
    def _ingest(self, frames: Any) -> bool:
        pose = frames.get_pose_frame() if frames else None
        if not pose:
            return False
        data = pose.get_pose_data()
        t, v, q = data.translation, data.velocity, data.rotation
        x, y = t265_position(t.x, t.y, t.z)
        yaw = t265_yaw(q.x, q.y, q.z, q.w)
        speed = t265_speed(v.x, v.y, v.z)
        with self._lock:
            self._raw = (float(x), float(y), float(yaw))
            self._speed = float(speed)
            self._confidence = int(data.tracker_confidence)
            self._last_pose_t = self._clock()
            self.frames += 1
            if self._reset_pending:
                self._origin.set(*self._raw)
                self._reset_pending = False
        return True

    def _note_problem(self, exc: BaseException) -> None:
        if _is_timeout(exc):
            self.timeouts += 1
        else:
            self.errors += 1
        now = self._clock()
        if now - self._last_log_t >= self.log_every_s:
            self._last_log_t = now
            logger.warning("T265: %d timeouts and %d errors so far (latest: %s: %s)",
                           self.timeouts, self.errors, type(exc).__name__, exc)

    def _poll(self, wait: bool) -> None:
        """One read; problems are counted and logged, never raised into the vehicle loop."""
        try:
            frames = (self._pipe.wait_for_frames(self.timeout_ms) if wait
                      else self._pipe.poll_for_frames())
            self._ingest(frames)
        except Exception as exc:  # the car must keep its loop (and stop itself)
            self._note_problem(exc)
            if wait and not _is_timeout(exc):
                self._stop.wait(0.005)  # a broken pipeline fails at once; do not spin a core

    def update(self) -> None:
        """Reader thread (started by ``Vehicle.start``): keep the latest pose until shutdown."""
        with self._lock:
            if self._stop.is_set():
                return
            self._loop_started = True
        try:
            while not self._stop.is_set():
                self._poll(wait=True)
        finally:
            self._loop_done.set()

    # --- the part's interface --------------------------------------------------------------
    def run_threaded(self) -> Odometry:
        with self._lock:
            fresh = (not self._closed and self._last_pose_t is not None
                     and self._clock() - self._last_pose_t <= self.stale_after_s)
            x, y, yaw = self._origin.apply(*self._raw)
            confidence = self._confidence if fresh else 0
            # tracker confidence 0 means the T265 has lost tracking: its velocity is a guess,
            # and a guessed speed must not drive the PD controller
            speed = self._speed if fresh and confidence > 0 else NAN
        return float(speed), float(x), float(y), float(yaw), int(confidence)

    def run(self) -> Odometry:
        if not self._closed:
            self._poll(wait=False)
        return self.run_threaded()

    def reset_origin(self) -> None:
        """Make the current pose the episode's origin (x = y = 0, yaw = pi/2).

        Done in software: the T265 keeps its own map, and a hardware reset would blind it for
        a moment. With no pose yet, the first pose that arrives becomes the origin.
        """
        with self._lock:
            if self._last_pose_t is None:
                self._reset_pending = True
            else:
                self._origin.set(*self._raw)

    def shutdown(self) -> None:
        """Stop the reader thread, then the pipeline (once; later calls do nothing)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._stop.set()
            wait_for_loop = self._loop_started
        if wait_for_loop and not self._loop_done.wait(self.timeout_ms / 1000 + 1.0):
            logger.warning("T265: reader thread still inside wait_for_frames; stopping anyway")
        try:
            self._pipe.stop()
        except Exception as exc:  # shutdown must reach the other parts
            logger.warning("T265: pipeline.stop() failed: %s", exc)


# --- wheel encoders ------------------------------------------------------------------------

class WheelOdometry:
    """Part: ``run(distance m, speed m/s, steering) -> (speed, x, y, yaw, confidence)``.

    For cars without a T265. Inputs are donkeycar's ``Odometer`` outputs (cumulative distance
    and speed, e.g. ``enc/distance`` and ``enc/speed``) and the steering command that was in
    force over the last control period (the pilot's output of the previous loop, which is what
    memory holds when this part runs before the pilot). It dead-reckons a kinematic bicycle:
    the rear axle travels the distance increment on an arc of the curvature the steering
    command gives, and the reported pose is the camera/T265 point ``cam_offset_m`` ahead of
    the rear axle, the point the tracks and the curvature map are measured at. Integrating
    distance increments, not speed * dt, makes the pose independent of loop jitter.

    Confidence is 1 (dead reckoning drifts: wheel slip and the steering map's spread add up
    with every metre); 0 with speed NaN while no distance reading is available.

    Args:
        steering_trim: the command that drives (nearly) straight; the map's u0.
        curvature_per_unit: ``None`` uses the real car's saturating map (L2D_FACTS):
            ``0.015 - 2.10 tanh((u - trim) / 0.576)`` 1/m. A number gives a linear map
            ``curvature_per_unit * (u - trim)`` 1/m, signed: negative because a positive
            command turns right (the facts' linear fit is about -2.07).
        cam_offset_m: reported point ahead of the rear axle (0 reports the rear axle).
        wheelbase: rear to front axle (m); used when ``encoder_axle="front"``.
        encoder_axle: where the distance is measured. ``"rear"``: an encoder on the motor,
            the drive shaft or a rear wheel. ``"front"``: the front axle's midpoint, the
            convention of donkeycar's own ``Bicycle``; in a bend that point runs on a wider
            circle, so its distance is scaled by cos(steer angle), tan(steer) = curvature *
            wheelbase, to get the rear axle's.
        max_step_m: a distance jump larger than this in one loop (encoder restart, glitch)
            is dropped from the pose rather than teleporting the car.
        stall_throttle, stall_after_s: a dead or unplugged encoder reads "not moving" with
            full confidence, and the PD would wind the throttle up to its cap. With the
            throttle command (the ``throttle`` input) at or above ``stall_throttle`` and no
            distance change for ``stall_after_s``, speed is NaN and confidence 0 (throttle 0)
            until the encoder counts again or the next episode starts. ``None``: no watch.
        clock: monotonic seconds (tests pass a fake one).
    """

    def __init__(self, steering_trim: float = STEER_TRIM, curvature_per_unit: float | None = None,
                 cam_offset_m: float = CAM_OFFSET_M, wheelbase: float = WHEELBASE_M,
                 encoder_axle: str = "rear", max_step_m: float = 1.0,
                 stall_throttle: float | None = None, stall_after_s: float = 0.5,
                 clock: Callable[[], float] = time.monotonic) -> None:
        for name, value in (("steering_trim", steering_trim), ("cam_offset_m", cam_offset_m),
                            ("wheelbase", wheelbase), ("max_step_m", max_step_m)):
            if not math.isfinite(value):
                raise ValueError(f"WheelOdometry: {name} must be finite, got {value!r}")
        if curvature_per_unit is not None and not math.isfinite(curvature_per_unit):
            raise ValueError(f"WheelOdometry: curvature_per_unit must be finite or None, "
                             f"got {curvature_per_unit!r}")
        if cam_offset_m < 0 or max_step_m <= 0 or wheelbase <= 0:
            raise ValueError(f"WheelOdometry: need cam_offset_m >= 0, wheelbase > 0 and "
                             f"max_step_m > 0, got {cam_offset_m}, {wheelbase}, {max_step_m}")
        if encoder_axle not in ("rear", "front"):
            raise ValueError(f"WheelOdometry: encoder_axle must be 'rear' or 'front', "
                             f"got {encoder_axle!r}")
        self.steering_trim = float(steering_trim)
        self.curvature_per_unit = curvature_per_unit
        self.cam_offset_m = float(cam_offset_m)
        self.wheelbase = float(wheelbase)
        self.encoder_axle = encoder_axle
        self.max_step_m = float(max_step_m)
        if stall_throttle is not None and not (0 < stall_throttle <= 1 and stall_after_s > 0):
            raise ValueError(f"WheelOdometry: need 0 < stall_throttle <= 1 and stall_after_s > 0, "
                             f"got {stall_throttle}, {stall_after_s}")
        self.stall_throttle = stall_throttle
        self.stall_after_s = float(stall_after_s)
        self._clock = clock
        self._last_distance: float | None = None
        self._kappa = 0.0
        self.reset_origin()

    def curvature(self, steering: float) -> float:
        """Path curvature (1/m, + = left) for a held steering command in [-1, 1]."""
        u = min(max(steering, -1.0), 1.0)
        if self.curvature_per_unit is not None:
            return self.curvature_per_unit * (u - self.steering_trim)
        return STEER_CURVATURE_C - STEER_CURVATURE_A * math.tanh(
            (u - self.steering_trim) / STEER_CURVATURE_W)

    def reset_origin(self) -> None:
        """Make the current camera point the episode's origin, facing yaw = pi/2; a new
        episode also gives a stalled encoder another chance."""
        self._rx, self._ry, self._heading = 0.0, -self.cam_offset_m, START_YAW
        self._t_moved = self._clock()
        self.stalled = False

    def _watch_stall(self, moved: bool, throttle: float | None) -> bool:
        """True while the encoder counts nothing under throttle (see ``stall_throttle``)."""
        if self.stall_throttle is None:
            return False
        now = self._clock()
        pushed = throttle is not None and math.isfinite(throttle) and \
            throttle >= self.stall_throttle
        if moved:
            self.stalled = False
        if moved or (not pushed and not self.stalled):
            self._t_moved = now
        elif pushed and not self.stalled and now - self._t_moved > self.stall_after_s:
            self.stalled = True
            logger.warning("WheelOdometry: no encoder ticks for %.1f s at throttle %.2f: speed "
                           "unknown, throttle 0 (is the encoder plugged in? ODOM_PIN?)",
                           now - self._t_moved, throttle)
        return self.stalled

    def _advance(self, ds: float, kappa: float) -> None:
        th0 = self._heading
        th1 = th0 + kappa * ds
        if abs(kappa * ds) < 1e-9:
            self._rx += ds * math.cos(th0)
            self._ry += ds * math.sin(th0)
        else:  # exact arc: no drift from the loop rate
            self._rx += (math.sin(th1) - math.sin(th0)) / kappa
            self._ry += (math.cos(th0) - math.cos(th1)) / kappa
        self._heading = wrap_angle(th1)

    def _pose(self) -> tuple[float, float, float]:
        a, h = self.cam_offset_m, self._heading
        return self._rx + a * math.cos(h), self._ry + a * math.sin(h), h

    def run(self, distance: float | None, speed: float | None,
            steering: float | None, throttle: float | None = None) -> Odometry:
        if distance is None or not math.isfinite(distance):
            x, y, yaw = self._pose()
            return NAN, float(x), float(y), float(yaw), 0
        moved = self._last_distance is not None and distance != self._last_distance
        # None steering: the actuators then hold command 0, which is not straight (trim 0.114)
        u = steering if steering is not None and math.isfinite(steering) else 0.0
        self._kappa = self.curvature(u)
        if self._last_distance is not None:
            ds = distance - self._last_distance
            if abs(ds) > self.max_step_m:
                logger.warning("WheelOdometry: dropped a %.2f m distance jump in one loop "
                               "(encoder restart?)", ds)
            else:
                if self.encoder_axle == "front":
                    ds /= math.hypot(1.0, self._kappa * self.wheelbase)  # ds * cos(steer)
                self._advance(ds, self._kappa)
        self._last_distance = float(distance)
        x, y, yaw = self._pose()
        if self._watch_stall(moved, throttle):
            return NAN, float(x), float(y), float(yaw), 0
        v = abs(speed) if speed is not None and math.isfinite(speed) else NAN
        # the camera point swings around the rear axle in a bend: it moves faster than the axle
        v *= math.hypot(1.0, self._kappa * self.cam_offset_m)
        return float(v), float(x), float(y), float(yaw), 1

    def shutdown(self) -> None:
        """Nothing to release: the encoder parts own the hardware."""


# --- factory -------------------------------------------------------------------------------

def make_odometry(kind: str, **kwargs: Any) -> Any:
    """The odometry part for the car's ``L2D_ODOMETRY`` ("t265" or "wheel"); kwargs go to its
    constructor. The sim's odometry is ``donkey_l2d.sim.devices.SimOdometry``: the car side
    never imports the sim. Add ``T265Odometry`` to the vehicle with ``threaded=True``.
    """
    name = kind.strip().lower() if isinstance(kind, str) else kind
    if name == "t265":
        return T265Odometry(**kwargs)
    if name == "wheel":
        return WheelOdometry(**kwargs)
    raise ValueError(f"unknown odometry kind {kind!r}; choose one of: {', '.join(ODOMETRY_KINDS)}")
