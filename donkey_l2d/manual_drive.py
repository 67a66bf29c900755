"""Manual drive: a person steers and throttles the car and records donkeycar tubs.

``manage.py drive --manual`` builds this vehicle instead of the RL one. Its tubs are what
``donkey-l2d calibrate-detector`` needs (on-track frames in the room's lighting, with the
dark fraction the car's detector saw) and what ``train-imitation`` reads as a person's driving.

Loop order: camera -> odometry -> web controller -> joystick -> take-over -> disengagement
detector -> throttle cap -> actuators -> tub writer. The web controller and the joystick are
donkeycar's own parts and keep donkeycar's conventions: the web page's "Start Recording" or
the joystick's recording button sets ``recording``, and donkeycar's ``TubWriter`` records
while it is True, under donkeycar's keys (``cam/image_array``, ``user/angle``,
``user/throttle``, ``user/mode``) plus ``l2d/speed`` and ``l2d/dark_fraction``.
"""

from __future__ import annotations

import math
import shutil
import socket
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from . import channels as ch
from ._donkeycar import import_donkeycar
from .car_io import add_actuators, add_sources, sim_world
from .config import ConfigError, L2DSettings
from .hardware import HardwareError, check_web_port
from .safe_stop import StopOnEvent, new_safe_vehicle, shutdown_all, stop_on_signals

if TYPE_CHECKING:
    from .parts.safety import SafetyGate

WEB_ANGLE, WEB_THROTTLE, WEB_MODE, WEB_BUTTONS = "web/angle", "web/throttle", "web/mode", \
    "web/buttons"
JS_ANGLE, JS_THROTTLE, JS_MODE = "js/angle", "js/throttle", "js/mode"
MANUAL_ANGLE, MANUAL_THROTTLE = "manual/angle", "manual/throttle"
RECORDING, NUM_RECORDS = "recording", "tub/num_records"
#: (key, donkeycar type) of each manual record
TUB_SCHEMA = [(ch.CAM_IMAGE, "image_array"), (ch.USER_ANGLE, "float"), (ch.USER_THROTTLE, "float"),
              (ch.USER_MODE, "str"), (ch.SPEED, "float"), (ch.DARK_FRACTION, "float")]
#: options of ``manage.py drive`` that only mean something to the RL car
RL_ONLY_OPTIONS = ("--episodes", "--model", "--broker")


class ManualDriveError(RuntimeError):
    """The manual drive failed while driving; the message says why."""


@dataclass
class ManualResult:
    tub: Path | None  #: the session's tub, None when nothing was recorded (it is removed)
    records: int = 0
    loops: int = 0


@dataclass
class _Built:
    vehicle: Any
    writer: Any
    tub: Path
    joystick: Any = None
    world: Any = None


# --- parts ----------------------------------------------------------------------------------
class TakeOver:
    """Part: ``run(web_angle, web_throttle, js_angle, js_throttle) -> (angle, throttle, mode)``.

    Both controllers hold their last command; whichever moved last drives, so a person can
    pick up the pad while the web page still holds its last throttle, and back. (donkeycar's
    complete.py lets a joystick always win, which leaves the web page dead once a pad is
    paired.) The mode is always "user": nothing else steers in manual mode, and the records
    say so to donkeycar's tools and to train-imitation.
    """

    def __init__(self) -> None:
        self.web: tuple = (None, None)
        self.js: tuple = (None, None)
        self.source = "web"

    def run(self, web_angle: object = None, web_throttle: object = None, js_angle: object = None,
            js_throttle: object = None) -> tuple[object, object, str]:
        web, js = (web_angle, web_throttle), (js_angle, js_throttle)
        if js != self.js:
            self.source = "js"
        elif web != self.web:
            self.source = "web"
        self.web, self.js = web, js
        angle, throttle = js if self.source == "js" else web
        return angle, throttle, ch.MODE_USER

    def shutdown(self) -> None:
        pass


def _number(value: Any) -> float | None:
    if value is None:
        return None
    try:
        return float(value)
    except (TypeError, ValueError):  # a web client may send anything
        return math.nan


class ThrottleCap:
    """Part: ``run(angle, throttle) -> (angle, throttle, user/angle, user/throttle)``.

    The RL car's :class:`~donkey_l2d.parts.safety.SafetyGate`, always driving: a person gets
    the same PD_MAX_THROTTLE cap, and throttle 0 for anything that is not a finite number.
    What reached the motor is also what the tub records as the person's command (donkeycar's
    own user/throttle is the command after JOYSTICK_MAX_THROTTLE scaling, as here).
    """

    def __init__(self, gate: SafetyGate) -> None:
        self.gate = gate

    def run(self, angle: object = None,
            throttle: object = None) -> tuple[float, float, float, float]:
        a, t = self.gate.run(_number(angle), _number(throttle), True)
        return a, t, a, t

    def shutdown(self) -> None:
        pass


def _recordable(value: Any) -> Any:
    if isinstance(value, (float, np.floating)) and not math.isfinite(value):
        return None
    return value


def _tub_writer(path: Path, metadata: list[str]) -> Any:
    """donkeycar's TubWriter, leaving out non-finite numbers (a lost T265 reading, the
    dark fraction before the first frame): donkeycar's catalog refuses NaN, and a key left
    out of a record reads as missing to donkeycar's tools."""
    import_donkeycar()
    from donkeycar.parts.tub_v2 import TubWriter

    class ManualTubWriter(TubWriter):
        def run(self, *args: object) -> int:
            return super().run(*(_recordable(a) for a in args))

    return ManualTubWriter(str(path), inputs=[k for k, _ in TUB_SCHEMA],
                           types=[t for _, t in TUB_SCHEMA], metadata=metadata)


# --- building -------------------------------------------------------------------------------
def _new_tub_path(data_dir: str) -> Path:
    base = Path(data_dir) / f"manual-{time.strftime('%Y%m%d-%H%M%S')}"
    path, n = base, 2
    while path.exists():
        path, n = Path(f"{base}-{n}"), n + 1
    return path


def _add_controllers(veh: Any, s: L2DSettings, cfg: Any, started: list) -> Any:
    import_donkeycar()
    from donkeycar.parts.web_controller.web import LocalWebController

    veh.add(LocalWebController(port=s.WEB_CONTROL_PORT, mode="user"),
            inputs=[ch.CAM_IMAGE, NUM_RECORDS, ch.USER_MODE, RECORDING],
            outputs=[WEB_ANGLE, WEB_THROTTLE, WEB_MODE, RECORDING, WEB_BUTTONS], threaded=True)
    js = None
    if s.L2D_USE_JOYSTICK:
        from .hardware import make_joystick

        js = make_joystick(cfg)  # its throttle scaled by JOYSTICK_MAX_THROTTLE
        started.append(js)
        veh.add(js, inputs=[ch.CAM_IMAGE, ch.USER_MODE, RECORDING],
                outputs=[JS_ANGLE, JS_THROTTLE, JS_MODE, RECORDING], threaded=True)
    veh.add(TakeOver(), inputs=[WEB_ANGLE, WEB_THROTTLE, JS_ANGLE, JS_THROTTLE],
            outputs=[MANUAL_ANGLE, MANUAL_THROTTLE, ch.USER_MODE])
    return js


def _assemble(s: L2DSettings, cfg: Any, car_path: Path, started: list,
              stop_event: threading.Event | None) -> _Built:
    veh = new_safe_vehicle()
    world = sim_world(s) if s.SIM else None
    add_sources(veh, s, cfg, world, started, buttons=False)
    js = _add_controllers(veh, s, cfg, started)
    _pd, gate, detector = s.control_parts()
    veh.add(detector, inputs=[ch.CAM_IMAGE], outputs=[ch.DISENGAGED, ch.DARK_FRACTION])
    veh.add(ThrottleCap(gate), inputs=[MANUAL_ANGLE, MANUAL_THROTTLE],
            outputs=[ch.ANGLE, ch.THROTTLE, ch.USER_ANGLE, ch.USER_THROTTLE])
    add_actuators(veh, cfg, world, started)
    tub = _new_tub_path(s.data_path(car_path))
    where = f"sim {world.track.name}" if world else "real"
    writer = _tub_writer(tub, [f"car_id:{s.L2D_CAR_ID}", "model:manual", f"world:{where}"])
    started.append(writer)
    veh.add(writer, inputs=[k for k, _ in TUB_SCHEMA], outputs=[NUM_RECORDS],
            run_condition=RECORDING)
    if js is not None:
        js.set_tub(writer.tub)  # its erase-records button
    if stop_event is not None:
        veh.add(StopOnEvent(stop_event, veh))
    return _Built(veh, writer, tub, js, world)


def _record_button(js: Any) -> str | None:
    for button, action in js.button_down_trigger_map.items():
        if getattr(action, "__name__", "") == "toggle_manual_recording":
            return button
    return None


def _start_line(s: L2DSettings, built: _Built) -> str:
    where = f"sim {built.world.track.name}" if built.world else "real car"
    pad = button = ""
    if built.joystick is not None:
        pad = " or with the joystick"
        name = _record_button(built.joystick)
        button = f" (joystick: {name})" if name else ""
    return (f"manual drive ({where}): steer and throttle at "
            f"http://{socket.gethostname()}.local:{s.WEB_CONTROL_PORT}/drive{pad}, throttle "
            f"capped at {s.PD_MAX_THROTTLE}; 'Start Recording'{button} records to {built.tub}; "
            "Ctrl-C stops")


# --- running --------------------------------------------------------------------------------
def drive_manual(cfg: Any, sim: bool | None = None, track: str | None = None,
                 car_path: str | Path = ".", max_loops: int | None = None, quiet: bool = False,
                 stop_event: threading.Event | None = None) -> ManualResult:
    """Build the manual vehicle from ``cfg`` and drive until Ctrl-C / SIGTERM, ``max_loops``
    or ``stop_event``. Raises ConfigError or HardwareError (nothing left running) when the
    car cannot start, ManualDriveError when the loop failed."""
    s = L2DSettings.from_cfg(cfg, SIM=sim, SIM_TRACK=track)
    check_web_port(s.WEB_CONTROL_PORT)
    started: list = []
    try:
        built = _assemble(s, cfg, Path(car_path), started, stop_event)
    except Exception:
        shutdown_all(reversed(started))
        raise
    if not quiet:
        print(_start_line(s, built), flush=True)
    loops = _run(built.vehicle, s.DRIVE_LOOP_HZ, max_loops)
    records = len(built.writer.tub)
    if records == 0:  # the folder was made at start; an empty tub only clutters data/
        shutil.rmtree(built.tub, ignore_errors=True)
    return ManualResult(built.tub if records else None, records, loops)


def _run(veh: Any, rate_hz: float, max_loops: int | None) -> int:
    """The loop, until Ctrl-C / SIGTERM (the one rule of every drive loop,
    :func:`~donkey_l2d.safe_stop.stop_on_signals`) or ``max_loops``; either way the
    vehicle's stop sends the ESC neutral first."""
    with stop_on_signals() as received:
        result = veh.start(rate_hz=rate_hz, max_loop_count=max_loops)
    if result is None and not received.signals:  # None after swallowing an exception
        raise ManualDriveError("the vehicle loop stopped on an error (traceback above); all "
                               "parts were shut down and the throttle set to 0")
    return result[0] if result else 0


def main_manual(cfg: Any, args: dict) -> int:
    """Entry for ``manage.py drive --manual`` (docopt ``args``): one clear line on error."""
    clash = [opt for opt in RL_ONLY_OPTIONS if args.get(opt)]
    if clash:
        print(f"drive: error: --manual drives by hand: {' and '.join(clash)} "
              f"{'has' if len(clash) == 1 else 'have'} no meaning there; drop "
              f"{'it' if len(clash) == 1 else 'them'}", file=sys.stderr)
        return 2
    car = Path(getattr(cfg, "CAR_PATH", "."))
    try:
        result = drive_manual(cfg, sim=True if args.get("--sim") else None,
                              track=args.get("--track"), car_path=car)
    except ManualDriveError as e:
        print(f"drive: error: {e}", file=sys.stderr)
        return 1
    except (ConfigError, HardwareError, ValueError) as e:
        print(f"drive: error: {e}", file=sys.stderr)
        return 2
    if result.tub is None:
        print("manual drive: nothing recorded ('Start Recording' on the web page records)")
    else:
        print(f"manual drive: {result.records} records in {result.tub}; calibrate the "
              f"detector on them: donkey-l2d calibrate-detector {result.tub} --car {car}")
    return 0
