"""Fake pyrealsense2 2.53.1 with one T265: a 200 Hz pose stream driven by the ESC pulse.

The car drives straight ahead: speed follows the throttle pulse (first order, 0.3 s) up to
3 m/s at full forward, so the PD controller closes its loop on the fake like on a real car.
With ``FAKEHW_ESC_DEADBAND`` (a throttle fraction) the car stands still below it, as a real
car does until its motor overcomes friction, and its speed scales from 0 above it.
"""

import math
import threading
import time
import types

import fakehw_state as state

__version__ = "2.53.1.4623"
stream = types.SimpleNamespace(pose="pose")
format = types.SimpleNamespace(six_dof="six_dof")  # noqa: A001 (librealsense's name)
camera_info = types.SimpleNamespace(name="name", serial_number="serial_number")
SERIAL = "905312110"
MAX_SPEED = 3.0
TAU_S = 0.3
_t_first_query: list[float] = []


class _Device:
    def __init__(self, name: str, serial: str) -> None:
        self.info = {"name": name, "serial_number": serial}

    def get_info(self, key: str) -> str:
        return self.info[key]


class context:  # noqa: N801
    def query_devices(self):
        if state.flag("FAKEHW_NO_T265"):
            return []
        now = time.monotonic()
        if not _t_first_query:
            _t_first_query.append(now)
        boot = state.seconds("FAKEHW_T265_BOOT_S") or 0.0
        if now - _t_first_query[0] < boot:  # firmware still loading: a Movidius device
            return [_Device("Movidius MyriadX", "?")]
        return [_Device("Intel RealSense T265", SERIAL)]


class config:  # noqa: N801
    def __init__(self) -> None:
        self.device = None
        self.streams = []

    def enable_device(self, serial: str) -> None:
        self.device = serial

    def enable_stream(self, kind, fmt) -> None:
        self.streams.append((kind, fmt))


class _V:
    def __init__(self, x=0.0, y=0.0, z=0.0, w=1.0) -> None:
        self.x, self.y, self.z, self.w = x, y, z, w


class _Pose:
    def __init__(self, distance: float, speed: float) -> None:
        # T265 frame: X right, Y up, Z backward: driving forward is -Z
        self.translation = _V(0.0, 0.0, -distance)
        self.velocity = _V(0.0, 0.0, -speed)
        self.rotation = _V(0.0, 0.0, 0.0, 1.0)
        self.tracker_confidence = 3


class _Frames:
    def __init__(self, pose: _Pose) -> None:
        self.pose = pose

    def __bool__(self) -> bool:
        return True

    def get_pose_frame(self):
        return self

    def get_pose_data(self) -> _Pose:
        return self.pose


def _moving_fraction() -> float:
    """The throttle fraction that moves the car: 0 up to ``FAKEHW_ESC_DEADBAND``, then
    rising to 1 at full forward."""
    deadband = state.seconds("FAKEHW_ESC_DEADBAND") or 0.0
    if deadband >= 1.0:
        return 0.0
    return max(state.throttle_fraction() - deadband, 0.0) / (1.0 - deadband)


class pipeline:  # noqa: N801
    def __init__(self) -> None:
        self.started = False
        self.speed = self.distance = 0.0
        self._lock = threading.Lock()

    def start(self, cfg: config) -> None:
        if cfg.streams != [("pose", "six_dof")]:
            raise RuntimeError(f"fake T265 has only the pose stream, asked for {cfg.streams}")
        self.started = True
        self.t_start = self.t_last = time.monotonic()
        state.log("t265_start")

    def _advance(self) -> _Pose:
        with self._lock:
            now = time.monotonic()
            dt, self.t_last = now - self.t_last, now
            push = state.seconds("FAKEHW_T265_PUSH_SPEED")  # m/s, the car pushed by hand
            target = MAX_SPEED * _moving_fraction() if push is None else push
            self.speed += (target - self.speed) * (1.0 - math.exp(-dt / TAU_S))
            self.distance += self.speed * dt
            return _Pose(self.distance, self.speed)

    def wait_for_frames(self, timeout_ms: int = 5000) -> _Frames:
        if not self.started:
            raise RuntimeError("wait_for_frames cannot be called before start()")
        stall = state.seconds("FAKEHW_T265_STALL_AFTER_S")
        if stall is not None and time.monotonic() - self.t_start > stall:
            time.sleep(timeout_ms / 1000)
            raise RuntimeError(f"Frame didn't arrive within {timeout_ms}")
        time.sleep(0.005)
        return _Frames(self._advance())

    def poll_for_frames(self) -> _Frames:
        return _Frames(self._advance())

    def stop(self) -> None:
        if not self.started:
            raise RuntimeError("stop() cannot be called before start()")
        self.started = False
        state.log("t265_stop")
