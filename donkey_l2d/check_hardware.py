"""``donkey-l2d check-hardware``: each real-car part tried on its own, one PASS/FAIL line each.

A car that fails at ``manage.py drive`` tells you one thing at a time; this runs the same
factories the vehicle uses (``hardware.py``, donkeycar 5.3.0's own part classes) one check at
a time, so a new car's camera, detector strip, odometry, servo/ESC and buttons are known good
before the first episode. Anything that moves the car is asked for first.
"""

from __future__ import annotations

import argparse
import math
import socket
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import channels as ch
from .config import ConfigError, L2DSettings
from .hardware import IMAGE_DEPTH, IMAGE_H, IMAGE_W, HardwareError
from .safe_stop import shutdown_all

CHECKS = ("camera", "detector", "odometry", "pwm", "buttons")
CAMERA_GRAB_S = 2.0  #: long enough for a frame rate, short enough to wait for
DETECTOR_GRAB_S = 0.3  #: one settled frame is all the detector needs
MIN_FPS_FRACTION = 0.8  #: of CAMERA_FRAMERATE: below it the 20 Hz loop reuses stale frames
BGR_MARGIN = 10  #: DN by which mean blue must beat mean red to call a frame BGR
PUSH_SPEED = 0.2  #: m/s: a brisk hand push; below it a still car's noise could pass
ODOMETRY_WARMUP_S = 2.0  #: a pose source's first reading may take this long
PWM_HOLD_S = 0.5  #: each steering position and the throttle pulse: long enough to see
WEB_START_S = 2.0  #: the web controller's server must be listening by then


@dataclass(frozen=True)
class Result:
    name: str
    ok: bool
    text: str
    config_error: bool = False  # the car's settings, not its hardware: exit status 2

    def line(self) -> str:
        return f"{'PASS' if self.ok else 'FAIL'} {self.name}: {self.text}"


def _failure(name: str, e: Exception) -> Result:
    """One line for a factory's error, without the check name repeated in front of it."""
    text = str(e).removeprefix(f"{name}: ")
    return Result(name, False, text, config_error=isinstance(e, ConfigError))


# --- camera and detector --------------------------------------------------------------------
@dataclass(frozen=True)
class Frames:
    count: int  #: distinct frames the camera delivered
    seconds: float
    last: np.ndarray | None  #: after the BGR->RGB step where the camera needs one

    @property
    def fps(self) -> float:
        return self.count / self.seconds


def grab_frames(parts: list, seconds: float) -> Frames:
    """Run the camera threaded, as the vehicle does, and count new frame objects: a camera
    part hands over the same array until its thread has captured the next one."""
    camera, converters = parts[0][0], [p for p, *_ in parts[1:]]
    threading.Thread(target=camera.update, daemon=True).start()
    last, count, t0 = None, 0, time.monotonic()
    try:
        while time.monotonic() - t0 < seconds:
            frame = camera.run_threaded()
            if frame is not None and frame is not last:
                last, count = frame, count + 1
            time.sleep(0.002)
    finally:
        camera.shutdown()
    for part in converters:
        last = part.run(last)
    return Frames(count, time.monotonic() - t0, last)


def check_camera(frames: Frames, framerate: float) -> Result:
    """Size, frame rate and colour order. The colour order is a heuristic: the L2D room's
    oak floor is warm, so an RGB frame has mean red above mean blue; a clearly bluer frame
    means BGR, the classic OpenCV mix-up that makes sim-trained policies see a wrong world."""
    last = frames.last
    shape = () if last is None else np.shape(last)
    if last is None or shape != (IMAGE_H, IMAGE_W, IMAGE_DEPTH):
        return Result("camera", False, f"frames are {shape}, not {(IMAGE_H, IMAGE_W, IMAGE_DEPTH)}")
    red, blue = (float(last[..., c].mean()) for c in (0, 2))
    problems = []
    if frames.fps < MIN_FPS_FRACTION * framerate:
        problems.append(f"{frames.fps:.1f} fps is below {MIN_FPS_FRACTION} x CAMERA_FRAMERATE "
                        f"{framerate:g}: close other programs using the CPU or the camera")
    if blue > red + BGR_MARGIN:
        problems.append(f"colours look BGR (heuristic: mean blue {blue:.0f} > red {red:.0f}, "
                        "the L2D oak floor is warm): set BGR2RGB = True in myconfig.py, or "
                        "ignore this if the camera really sees a blue scene")
    if problems:
        return Result("camera", False, "; ".join(problems))
    return Result("camera", True, f"{IMAGE_W}x{IMAGE_H} RGB at {frames.fps:.1f} fps (colour "
                  f"heuristic: mean red {red:.0f} >= blue {blue:.0f}, a warm floor)")


def check_detector(image: np.ndarray, s: L2DSettings) -> Result:
    """The strip must be clearly dark at the start pose: calibration puts the threshold at
    half the on-track low tail, so an on-track frame should show at least twice it."""
    from .parts.disengagement import dark_fraction

    try:
        fraction = dark_fraction(image, (s.DETECTOR_ROWS, s.DETECTOR_SIDE_MARGIN),
                                 s.DETECTOR_DARK_LEVEL)
    except ValueError as e:
        raise ConfigError(f"config: DETECTOR_ROWS / DETECTOR_SIDE_MARGIN / DETECTOR_DARK_LEVEL: "
                          f"{e}") from e
    threshold = s.DETECTOR_MIN_DARK_FRACTION
    said = (f"{fraction:.0%} of the strip dark at the start pose (off the track below "
            f"{threshold:.0%}, DETECTOR_MIN_DARK_FRACTION)")
    if fraction >= 2 * threshold:
        return Result("detector", True, said)
    verdict = "off the track" if fraction < threshold else "too close to the threshold"
    return Result("detector", False, f"{said}: the start pose reads {verdict}: place the car "
                  "at the start pose, on the track, and rerun; if it is there, tune the "
                  "detector for this light with `donkey-l2d calibrate-detector <tub>`")


def camera_results(cfg: Any, s: L2DSettings, chosen: list[str],
                   make_camera: Callable[[Any], list]) -> list[Result]:
    """camera and detector from one camera start: opening a camera takes seconds."""
    names = [n for n in ("camera", "detector") if n in chosen]
    try:
        parts = make_camera(cfg)
        frames = grab_frames(parts, CAMERA_GRAB_S if "camera" in chosen else DETECTOR_GRAB_S)
    except (HardwareError, ConfigError) as e:
        return [_failure(n, e) for n in names]
    out = []
    if "camera" in chosen:
        out.append(check_camera(frames, float(getattr(cfg, "CAMERA_FRAMERATE", None) or 20)))
    if "detector" in chosen:
        image = frames.last
        if image is None:  # the camera's fault, not the detector settings' (exit status 1)
            out.append(Result("detector", False, "the camera handed over no frame to check"))
        else:
            out.append(_guarded("detector", lambda: check_detector(image, s)))
    return out


# --- odometry -------------------------------------------------------------------------------
class PartsLoop:
    """Parts given as (part, inputs, outputs, threaded) in a small drive loop of their own,
    without a Vehicle: threaded ones update on their own thread, as in the vehicle, and
    ``step`` runs each once through one memory dict. check-hardware and step-test read the
    odometry parts through it."""

    def __init__(self, parts: list, mem: dict | None = None) -> None:
        self.parts = parts
        self.mem: dict = dict(mem or {})
        for part, _, _, threaded in parts:
            if threaded:
                threading.Thread(target=part.update, daemon=True).start()

    def step(self, inputs: dict | None = None) -> dict:
        self.mem.update(inputs or {})
        for part, keys, outputs, threaded in self.parts:
            out = (part.run_threaded if threaded else part.run)(*[self.mem.get(k) for k in keys])
            self.mem.update(zip(outputs, out if isinstance(out, tuple) else (out,)))
        return self.mem

    def close(self) -> None:
        shutdown_all(part for part, *_ in self.parts)


def sample_odometry(parts: list, seconds: float, hz: float) -> list[tuple]:
    """The car's (speed, x, y, yaw, confidence) at ``hz`` from the odometry parts."""
    loop = PartsLoop(parts)
    samples: list[tuple] = []

    def step() -> tuple:
        mem = loop.step()
        return tuple(mem.get(k) for k in ch.ODOMETRY)

    try:
        warmup_end = time.monotonic() + ODOMETRY_WARMUP_S
        while time.monotonic() < warmup_end and not (step()[4] or 0) > 0:
            time.sleep(1.0 / hz)
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            samples.append(step())
            time.sleep(1.0 / hz)
    finally:
        loop.close()
    return samples


def _shutdown(parts: list) -> None:
    shutdown_all(part for part, *_ in parts)


LOST_HINTS = {"T265": "lost tracking or no fresh pose: give the T265 a lit, textured view and "
                      "check its USB 3 cable",
              "wheel encoder": "no distance reading: check the encoder wiring and ODOM_PIN / "
                               "ODOM_SERIAL"}


def judge_odometry(samples: list[tuple], seconds: float, source: str) -> Result:
    """Confidence 0 is what stops the car mid-episode; a speed never seen means the PD
    controller would never get feedback."""
    lost = sum(1 for s in samples if not (s[4] or 0) > 0)
    speeds = [s[0] for s in samples if s[0] is not None and math.isfinite(s[0])]
    top = max(speeds, default=0.0)
    problems = []
    if lost:
        problems.append(f"{source} confidence 0 for {seconds * lost / len(samples):.1f} s of "
                        f"{seconds:.1f} s ({LOST_HINTS[source]})")
    if top <= PUSH_SPEED:
        problems.append(f"no speed above {PUSH_SPEED} m/s seen in {seconds:.1f} s (top "
                        f"{top:.2f} m/s): push the car by hand during the check; if you did, "
                        f"the {source} does not see the motion")
    if problems:
        return Result("odometry", False, "; ".join(problems))
    confidence = min(s[4] for s in samples)
    return Result("odometry", True, f"{source}: top speed {top:.2f} m/s pushed by hand, "
                  f"confidence >= {confidence} throughout {seconds:.1f} s")


def check_odometry(make: Callable[[], list], s: L2DSettings, seconds: float,
                   confirm: Callable[[str], bool]) -> Result:
    source = "T265" if s.L2D_ODOMETRY == "t265" else "wheel encoder"
    parts = make()
    if not confirm(f"odometry: push the car by hand along the floor for {seconds:g} s once "
                   "it starts; start?"):
        _shutdown(parts)
        return Result("odometry", False, "skipped: not confirmed (answer y, or pass --yes)")
    return judge_odometry(sample_odometry(parts, seconds, s.DRIVE_LOOP_HZ), seconds, source)


# --- servo and ESC --------------------------------------------------------------------------
def _sweep(throttle: Any, steering: Any, start_throttle: float, hold_s: float) -> dict:
    """Steering left, centre, right, centre; then the throttle forward for ``hold_s``; the
    throttle ends at neutral and the steering centred whatever happens."""
    pulses = {}
    try:
        for name, angle in (("left", -1.0), ("centre", 0.0), ("right", 1.0), ("centre", 0.0)):
            steering.run(angle)
            pulses[name] = steering.pulse
            time.sleep(hold_s)
        throttle.run(start_throttle)
        pulses["forward"] = throttle.pulse
        time.sleep(hold_s)
    finally:
        throttle.run(0.0)
        steering.run(0.0)
    pulses["neutral"] = throttle.pulse
    return pulses


def check_pwm(make: Callable[[], list], confirmed: bool, start_throttle: float,
              hold_s: float) -> Result:
    """Nothing is built before the wheels are confirmed off the ground: building donkeycar's
    PWMThrottle already pulses the ESC (its arming sequence)."""
    if not confirmed:
        return Result("pwm", False, "skipped: not confirmed that the wheels are off the ground "
                      "(put the car on a stand, then answer y or pass --yes)")
    (throttle, _, _), (steering, _, _) = make()
    try:
        p = _sweep(throttle, steering, start_throttle, hold_s)
    except Exception as e:  # an I2C error mid-sweep: the ESC may hold its last pulse
        return Result("pwm", False, f"the PCA9685 stopped taking pulses ({type(e).__name__}: "
                      f"{e}): switch the ESC off if the motor still runs, check the I2C wiring")
    return Result("pwm", True, f"steering left {p['left']}, centre {p['centre']}, right "
                  f"{p['right']}; throttle {p['forward']} (PD_START_THROTTLE {start_throttle:g})"
                  f" for {hold_s:g} s, then neutral {p['neutral']}: compare with what the "
                  "wheels and motor did")


# --- buttons --------------------------------------------------------------------------------
def _serve(web: Any, errors: list) -> threading.Thread:
    """donkeycar's own ``update()`` (it listens and runs tornado's loop), then the loop's
    sockets closed, so a second check in the same process can listen again."""
    def serve() -> None:
        try:
            web.update()
            web.loop.close(all_fds=True)
        except Exception as e:  # a busy port: the car itself is probably running
            errors.append(e)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    return thread


def check_buttons(web: Any, web_button: str, seconds: float, joystick: Any = None,
                  js_button: str = "") -> Result:
    """Both the web and the joystick start button must arrive: either may start episodes."""
    t0 = time.monotonic()
    pressed: dict[str, float] = {}
    wanted = [f"web {web_button}"] + ([f"joystick {js_button}"] if joystick else [])
    if joystick is not None:
        joystick.set_button_down_trigger(
            js_button, lambda: pressed.setdefault(wanted[1], time.monotonic() - t0))
        threading.Thread(target=joystick.update, daemon=True).start()
    errors: list = []
    thread = _serve(web, errors)
    try:
        while web.loop is None and not errors and time.monotonic() - t0 < WEB_START_S:
            time.sleep(0.01)
        if errors or web.loop is None:
            why = f"{type(errors[0]).__name__}: {errors[0]}" if errors else "no answer"
            return Result("buttons", False, f"the web controller cannot listen on port "
                          f"{web.port} ({why}): stop the car (manage.py drive) or change "
                          "WEB_CONTROL_PORT")
        while len(pressed) < len(wanted) and time.monotonic() - t0 < seconds:
            if web.run_threaded()[-1].get(web_button):
                pressed.setdefault(wanted[0], time.monotonic() - t0)
            time.sleep(0.02)
    finally:
        if web.loop is not None:
            web.loop.add_callback(web.loop.stop)
            thread.join(1.0)
        if joystick is not None:
            joystick.shutdown()
    missing = [w for w in wanted if w not in pressed]
    if missing:
        return Result("buttons", False, f"no press of {' or '.join(missing)} in {seconds:g} s: "
                      f"press it on http://{socket.gethostname()}.local:{web.port}/drive"
                      + (" and on the pad" if joystick else "") + " during the check")
    return Result("buttons", True, ", ".join(f"{w} pressed after {pressed[w]:.1f} s"
                                             for w in wanted))


def _buttons(cfg: Any, s: L2DSettings, seconds: float) -> Result:
    from ._donkeycar import import_donkeycar
    from .hardware import make_joystick

    joystick = make_joystick(cfg, max_throttle=0.0) if s.L2D_USE_JOYSTICK else None
    import_donkeycar()
    from donkeycar.parts.web_controller.web import LocalWebController

    web = LocalWebController(port=s.WEB_CONTROL_PORT, mode="user")
    print(f"buttons: press {s.L2D_START_BUTTON} on http://{socket.gethostname()}.local:"
          f"{s.WEB_CONTROL_PORT}/drive" + (f" and {s.L2D_JOYSTICK_START_BUTTON} on the pad"
                                           if joystick else "") + f" within {seconds:g} s",
          file=sys.stderr, flush=True)
    return check_buttons(web, s.L2D_START_BUTTON, seconds, joystick, s.L2D_JOYSTICK_START_BUTTON)


# --- the command ----------------------------------------------------------------------------
def _guarded(name: str, check: Callable[[], Result]) -> Result:
    try:
        return check()
    except (HardwareError, ConfigError) as e:
        return _failure(name, e)


def confirmer(yes: bool) -> Callable[[str], bool]:
    def confirm(question: str) -> bool:
        print(f"{question} [y/N] ", end="", file=sys.stderr, flush=True)
        if yes:
            print("y (--yes)", file=sys.stderr, flush=True)
            return True
        return sys.stdin.readline().strip().lower() in ("y", "yes")

    return confirm


def run_checks(cfg: Any, s: L2DSettings, chosen: list[str], seconds: float,
               confirm: Callable[[str], bool]) -> Iterator[Result]:
    """The chosen checks in their fixed order, each result as soon as it is known."""
    from . import hardware

    if "camera" in chosen or "detector" in chosen:
        yield from camera_results(cfg, s, chosen, hardware.make_camera)
    if "odometry" in chosen:
        yield _guarded("odometry", lambda: check_odometry(
            lambda: hardware.make_real_odometry(cfg, s), s, seconds, confirm))
    if "pwm" in chosen:
        yield _guarded("pwm", lambda: check_pwm(
            lambda: hardware.make_actuators(cfg), confirm("pwm: are the wheels off the ground?"),
            s.PD_START_THROTTLE, PWM_HOLD_S))
    if "buttons" in chosen:
        yield _guarded("buttons", lambda: _buttons(cfg, s, seconds))


def _parse_only(only: str | None) -> list[str]:
    chosen = [n.strip() for n in (only or ",".join(CHECKS)).split(",") if n.strip()]
    unknown = [n for n in chosen if n not in CHECKS]
    if unknown or not chosen:
        raise ConfigError(f"--only {only!r}: choose from {','.join(CHECKS)}")
    return chosen


def run(args: argparse.Namespace) -> int:
    """0: every chosen check passed; 1: a check failed; 2: the car folder or its settings."""
    from ._donkeycar import load_car_config

    try:
        chosen = _parse_only(args.only)
        if not args.seconds > 0:
            raise ConfigError(f"--seconds {args.seconds:g}: must be > 0")
        cfg = load_car_config(args.car)
        s = L2DSettings.from_cfg(cfg)
    except (SystemExit, ConfigError) as e:  # SystemExit: load_car_config's line (no config.py)
        print(f"donkey-l2d check-hardware: {e}", file=sys.stderr)
        return 2
    results = []
    for r in run_checks(cfg, s, chosen, args.seconds, confirmer(args.yes)):
        print(r.line(), flush=True)
        results.append(r)
    if any(r.config_error for r in results):
        return 2
    return 0 if all(r.ok for r in results) else 1
