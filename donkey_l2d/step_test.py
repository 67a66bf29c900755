"""``donkey-l2d step-test``: throttle steps on the floor, to set PD_START_THROTTLE and
PD_MAX_THROTTLE from the car's own throttle-to-speed curve.

The PD speed controller (``parts/speed_controller.py``) starts every episode from
PD_START_THROTTLE and never goes above PD_MAX_THROTTLE. Both belong to one car (motor, ESC,
gearing, battery): the L2D car held 0.5 m/s at a steady throttle of about 0.19 (L2D_FACTS,
"The real car, measured"); another car may need 0.12 or 0.30. This drives the car open loop,
one throttle step at a time with the steering centred, samples the odometry speed at 20 Hz
and reads off where the car starts to roll and which throttle Task 1's 0.5 m/s and Task 3's
top set-point need. It builds the car's parts with the factories ``check-hardware`` and the
vehicle use, asks before anything moves, and ends at neutral whatever happens (an error,
Ctrl-C).

Rules (one number each, all below):

- steady speed: the mean of the last half of a step; "still accelerating" when its last
  quarter is more than ``RISING_FRACTION`` above its third quarter (a longer --seconds helps);
- time to 63 %: from the step's first pulse to the first sample at 63 % of the steady speed
  (a first-order lag's time constant, dead time included);
- PD_START_THROTTLE: the lowest tested throttle whose steady speed reaches ``MOVING_SPEED``,
  i.e. where the car rolls: the PD then adds ``Kd*e`` at once and ``Kp*e`` per step from there;
  from below the roll point the car stands still while the integral winds up, from far above
  it lurches at every start;
- the throttle a speed needs: linear between the two tested steps around it; PD_MAX_THROTTLE
  should exceed it by ``HEADROOM``, so the PD can still accelerate and make up for a sagging
  battery.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from . import channels as ch
from .check_hardware import LOST_HINTS, ODOMETRY_WARMUP_S, PartsLoop, confirmer
from .config import ConfigError, L2DSettings
from .hardware import HardwareError
from .tasks import TASKS

PROG = "donkey-l2d step-test"
DEFAULT_THROTTLES = "0.10,0.15,0.20,0.25,0.30"
DEFAULT_SECONDS = 1.5
MIN_SECONDS, MAX_SECONDS = 0.2, 10.0  #: a few samples at least; a room's length at most
SAMPLE_HZ = 20.0  #: the drive loop's rate (L2D_FACTS: 20 Hz on the real car)
#: m/s: a step whose steady speed reaches this moved the car: the "first motion" speed of the
#: real car's speed response (car_calibration.json, steps_to_first_motion_0p05mps); a still
#: T265 reads a few mm/s
MOVING_SPEED = 0.05
#: m/s: a first moving step faster than this (half of Task 1's 0.5 m/s) leaves the roll point
#: somewhere between it and the step below: worth a finer look
COARSE_SPEED = 0.25
STOPPED_SPEED = 0.05  #: m/s: below it for ``STOPPED_SAMPLES`` samples in a row, the car stands
STOPPED_SAMPLES = 3
SETTLE_MAX_S = 3.0  #: the longest wait for the car to stop between steps
RISING_FRACTION = 0.05
HEADROOM = 0.05  #: throttle above what a set-point needs at steady state
GRID = 0.05  #: the throttle grid a "test next" is rounded up to
MAX_JUMP = 0.10  #: a "test next" is at most this far above the highest tested throttle
#: the distance estimate: a deliberately high guess from the L2D car, 0.5 m/s at a steady
#: throttle of 0.19 (L2D_FACTS): the larger of a line through 0 and one that starts rolling at
#: 0.12, plus ``COAST_S`` of coasting at that speed after each step
REF_THROTTLE, REF_SPEED, ROLL_THROTTLE, COAST_S = 0.19, 0.5, 0.12, 0.5
NAN = float("nan")


# --- options --------------------------------------------------------------------------------
def parse_throttles(text: str) -> list[float]:
    """Comma-separated throttles in (0, 1], in increasing order (duplicates dropped)."""
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        values = []
    if not values or not all(math.isfinite(v) for v in values):
        raise ConfigError(f"--throttles {text!r}: expected comma-separated numbers, e.g. "
                          f"{DEFAULT_THROTTLES}")
    bad = [v for v in values if not 0 < v <= 1]
    if bad:
        raise ConfigError(f"--throttles {text!r}: {bad[0]:g} is outside (0, 1] (forward "
                          "throttle; 1 is full forward)")
    return sorted(set(values))


def check_seconds(seconds: float) -> float:
    if not (math.isfinite(seconds) and MIN_SECONDS <= seconds <= MAX_SECONDS):
        raise ConfigError(f"--seconds {seconds:g}: must be in [{MIN_SECONDS:g}, "
                          f"{MAX_SECONDS:g}]")
    return seconds


def plot_path(plot: str | None, car: str) -> Path:
    path = Path(plot) if plot else Path(car) / "step_test.png"
    if not path.parent.is_dir():
        raise ConfigError(f"--plot {path}: no folder {path.parent}")
    return path


def estimated_speed(throttle: float) -> float:
    """m/s, a high guess for an unknown car (the constants above)."""
    return max(REF_SPEED * throttle / REF_THROTTLE,
               REF_SPEED * (throttle - ROLL_THROTTLE) / (REF_THROTTLE - ROLL_THROTTLE))


def estimated_metres(throttles: list[float], seconds: float) -> float:
    """Floor the steps need, rounded up to half a metre: every step drives on forward."""
    metres = sum(estimated_speed(t) * (seconds + COAST_S) for t in throttles)
    return math.ceil(metres * 2) / 2


# --- one step -------------------------------------------------------------------------------
@dataclass
class Step:
    """One throttle step: speed samples from its first pulse, through the coast after it."""

    throttle: float
    seconds: float  #: the throttle was held this long, then neutral
    samples: list[tuple[float, float]] = field(default_factory=list)  #: (s, m/s)
    settled: bool = True  #: the car was standing again before the next step

    def add(self, t: float, speed: float) -> None:
        if math.isfinite(speed):
            self.samples.append((t, speed))

    def _mean(self, start: float, end: float) -> float:
        vs = [v for t, v in self.samples if start * self.seconds <= t < end * self.seconds]
        return sum(vs) / len(vs) if vs else NAN

    @property
    def steady(self) -> float:
        """m/s, the mean of the last half of the step (NaN without samples there)."""
        return self._mean(0.5, 1.0)

    @property
    def moved(self) -> bool:
        return self.steady >= MOVING_SPEED

    @property
    def t63(self) -> float | None:
        if not self.moved:
            return None
        return next((t for t, v in self.samples if t < self.seconds
                     and v >= 0.63 * self.steady), None)

    @property
    def accelerating(self) -> bool:
        return self.moved and self._mean(0.75, 1.0) - self._mean(0.5, 0.75) > \
            RISING_FRACTION * self.steady

    @property
    def metres(self) -> float:
        """Distance driven (speed integrated over the samples, the coast included)."""
        pairs = zip(self.samples, self.samples[1:])
        return sum(0.5 * (v0 + v1) * (t1 - t0) for (t0, v0), (t1, v1) in pairs)


class OdometryLost(HardwareError):
    pass


class OdometryLoop:
    """The odometry parts in a small loop of their own (threaded ones on their own thread, as
    in the vehicle and check-hardware), fed the throttle command and centred steering, which
    the wheel-encoder pose estimator reads."""

    def __init__(self, parts: list, source: str, lost_steps: int) -> None:
        self.loop = PartsLoop(parts, {ch.ANGLE: 0.0, ch.THROTTLE: 0.0})
        self.source, self.lost_steps = source, lost_steps
        self.lost = 0

    def _poll(self, throttle: float) -> float:
        mem = self.loop.step({ch.THROTTLE: throttle})
        speed, confidence = mem.get(ch.SPEED), mem.get(ch.CONFIDENCE)
        if (confidence or 0) > 0 and speed is not None and math.isfinite(speed):
            return float(speed)
        return NAN

    def read(self, throttle: float) -> float:
        """Speed, m/s; NaN while the source has nothing fresh, and OdometryLost once that has
        lasted L2D_ODOMETRY_LOST_STEPS readings (the vehicle's rule for ending an episode)."""
        speed = self._poll(throttle)
        self.lost = 0 if math.isfinite(speed) else self.lost + 1
        if self.lost >= self.lost_steps:
            raise OdometryLost(f"odometry: no speed from the {self.source} for {self.lost} "
                               f"readings in a row at throttle {throttle:.2f} "
                               f"({LOST_HINTS[self.source]})")
        return speed

    def wait_ready(self, timeout_s: float) -> None:
        end = time.monotonic() + timeout_s
        while not math.isfinite(self._poll(0.0)):
            if time.monotonic() > end:
                raise OdometryLost(f"odometry: no speed from the {self.source} within "
                                   f"{timeout_s:g} s ({LOST_HINTS[self.source]})")
            time.sleep(1.0 / SAMPLE_HZ)

    def close(self) -> None:
        self.loop.close()


def _ticks(hz: float) -> Iterator[float]:
    """Monotonic times ``1/hz`` apart, the first now, sleeping in between (no drift)."""
    start, k = time.monotonic(), 0
    while True:
        delay = start + k / hz - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        yield time.monotonic()
        k += 1


def _write(part: Any, value: float) -> None:
    try:
        part.run(value)
    except Exception as e:  # an I2C error: the PCA9685 may hold its last pulse
        raise HardwareError(f"the PCA9685 stopped taking pulses ({type(e).__name__}: {e}): "
                            "switch the ESC off if the motor still runs, check the I2C "
                            "wiring") from e


def settle(odo: OdometryLoop, record: Callable[[float, float], None], t0: float) -> bool:
    """At neutral until the car stands (``STOPPED_SAMPLES`` slow samples in a row), at most
    ``SETTLE_MAX_S``; each sample recorded at its time since ``t0``."""
    still, end, ticks = 0, time.monotonic() + SETTLE_MAX_S, _ticks(SAMPLE_HZ)
    while still < STOPPED_SAMPLES:
        now = next(ticks)
        if now > end:
            return False
        speed = odo.read(0.0)
        record(now - t0, speed)
        still = still + 1 if speed < STOPPED_SPEED else 0  # NaN is not slow
    return True


def one_step(throttle: Any, odo: OdometryLoop, value: float, seconds: float) -> Step:
    step = Step(value, seconds)
    t0 = time.monotonic()
    _write(throttle, value)
    for now in _ticks(SAMPLE_HZ):
        if now - t0 >= seconds:
            break
        step.add(now - t0, odo.read(value))
    _write(throttle, 0.0)
    step.settled = settle(odo, step.add, t0)
    return step


def drive_steps(throttle: Any, steering: Any, odo: OdometryLoop, throttles: list[float],
                seconds: float, say: Callable[[str], None]) -> list[Step]:
    """Each throttle in turn, steering centred, the car standing before each; the throttle
    ends at neutral and the steering centred whatever happens (Ctrl-C included)."""
    steps: list[Step] = []
    try:
        _write(steering, 0.0)
        _write(throttle, 0.0)
        settle(odo, lambda t, v: None, time.monotonic())  # the ESC's arming pulses
        for i, value in enumerate(throttles, 1):
            say(f"step {i}/{len(throttles)}: throttle {value:.2f} for {seconds:g} s")
            steps.append(one_step(throttle, odo, value, seconds))
    finally:
        _write(throttle, 0.0)
        try:
            steering.run(0.0)
        except Exception:  # the throttle is what matters; its error was raised already
            pass
    return steps


# --- what the steps say ---------------------------------------------------------------------
def throttle_for(steps: list[Step], speed: float) -> float | None:
    """The throttle that holds ``speed``, linear between the tested steps around it; the
    lowest tested throttle when even that one is as fast (an upper bound); None when no
    tested throttle reaches it."""
    if steps and steps[0].steady >= speed:
        return steps[0].throttle
    for a, b in zip(steps, steps[1:]):
        if a.steady < speed <= b.steady:
            return a.throttle + (speed - a.steady) * (b.throttle - a.throttle) / \
                (b.steady - a.steady)
    return None


def extrapolate(steps: list[Step], speed: float) -> float | None:
    """The throttle a straight line through the curve's last two points (a still step counts
    as 0 m/s) gives for ``speed``; None where the curve does not rise there."""
    still = [s for s in steps if not s.moved]
    points = [(still[-1].throttle if still else 0.0, 0.0)] + \
        [(s.throttle, s.steady) for s in steps if s.moved]
    if len(points) < 2 or not points[-1][1] > points[-2][1]:
        return None
    (t0, v0), (t1, v1) = points[-2:]
    return t1 + (speed - v1) * (t1 - t0) / (v1 - v0)


def next_throttle(steps: list[Step], speed: float) -> float:
    """The throttle to test next for ``speed``: the extrapolated one rounded up to the
    ``GRID``, but at least one grid step and at most ``MAX_JUMP`` above the highest tested
    throttle (an extrapolation is a guess: approach a fast speed in steps), at most 1."""
    top = steps[-1].throttle
    guess = extrapolate(steps, speed)
    guess = top + GRID if guess is None else min(max(guess, top + GRID), top + MAX_JUMP)
    return min(math.ceil(round(guess / GRID, 6)) * GRID, 1.0)


def suggest_start(steps: list[Step], configured: float) -> tuple[float | None, str]:
    """(PD_START_THROTTLE, one line why) by the rule in the module docstring."""
    first = next((i for i, s in enumerate(steps) if s.moved), None)
    if first is None:
        return None, "PD_START_THROTTLE: no suggestion: no tested throttle moved the car"
    s = steps[first]
    line = (f"PD_START_THROTTLE: {s.throttle:.2f} suggested (configured {configured:g}): the "
            f"lowest tested throttle that moves the car (steady {s.steady:.2f} >= "
            f"{MOVING_SPEED:g} m/s)")
    if first == 0:
        line += "; it is also the lowest tested: test lower throttles to find where it rolls"
    elif s.steady > COARSE_SPEED:
        lo, n = steps[first - 1].throttle, 4
        finer = ",".join(f"{lo + (s.throttle - lo) * k / (n + 1):.2f}" for k in range(1, n + 1))
        line += (f"; from still at {lo:.2f} it jumps to {s.steady:.2f} m/s: "
                 f"--throttles {finer} finds the roll point closer")
    return s.throttle, line


def targets() -> list[tuple[str, str, float]]:
    """(task name, label, speed) of each task's fastest set-point (tasks.py)."""
    return [(name, label, TASKS[name].speed_setpoint(1.0))
            for name, label in (("steer", "Task 1 (steer)"), ("speed", "Task 3 (speed) top"))]


def cap_for(need: float) -> float:
    return min(math.ceil(round((need + HEADROOM) * 100, 6)) / 100, 1.0)


def cap_verdict(steps: list[Step], label: str, speed: float, cap: float) -> str:
    """Does PD_MAX_THROTTLE ``cap`` reach ``speed``, and if the steps cannot tell, what next."""
    need = throttle_for(steps, speed)
    head = f"{label} set-point {speed:g} m/s:"
    if need is None:
        top = max(steps, key=lambda s: s.steady if math.isfinite(s.steady) else -1.0)
        if top.throttle >= 1.0:
            return f"{head} not reached even at full throttle (top {top.steady:.2f} m/s)"
        guess = extrapolate(steps, speed)
        line = f"{head} not reached in the tested range (top {top.steady:.2f} m/s at " \
            f"{top.throttle:.2f}"
        nxt = next_throttle(steps, speed)
        if guess is not None and guess > nxt:
            line += f"; a line through the last two steps reaches it at about {guess:.2f}"
        return f"{line}): test {nxt:.2f} next"
    head += f" needs throttle about {need:.2f}; PD_MAX_THROTTLE {cap:g}"
    if need > cap:
        return f"{head} does NOT reach it: raise it to {cap_for(need):.2f}"
    if need + HEADROOM > cap:
        return (f"{head} reaches it with only {cap - need:.2f} to spare (the PD needs about "
                f"{HEADROOM:g} to accelerate and to hold speed on a sagging battery): raise "
                f"it to {cap_for(need):.2f}")
    return f"{head} reaches it ({cap - need:.2f} to spare)"


def myconfig_lines(steps: list[Step], s: L2DSettings, start: float | None) -> list[str]:
    """The lines to paste: PD_MAX_THROTTLE sized for the car's own L2D_TASK."""
    lines = [f"PD_START_THROTTLE = {start:.2f}" if start is not None else
             f"# PD_START_THROTTLE: keep {s.PD_START_THROTTLE:g} (no tested throttle moved "
             "the car)"]
    name, label, speed = next(t for t in targets() if t[0] == s.L2D_TASK)
    need = throttle_for(steps, speed)
    if need is None:
        lines.append(f"# PD_MAX_THROTTLE: keep {s.PD_MAX_THROTTLE:g} until a step test "
                     f"reaches {speed:g} m/s ({label} set-point; L2D_TASK = {name!r})")
    else:
        cap = max(cap_for(need), (start or 0.0) + 0.01)
        lines.append(f"PD_MAX_THROTTLE = {cap:.2f}  # L2D_TASK {name!r}: {speed:g} m/s needs "
                     f"about {need:.2f}, + {HEADROOM:g} headroom")
    return lines


def table(steps: list[Step]) -> list[str]:
    lines = ["throttle  steady m/s  t63 s  metres", *(
        f"{s.throttle:8.2f}  {s.steady:10.2f}  "
        + (f"{s.t63:5.2f}" if s.t63 is not None else "    -")
        + f"  {s.metres:6.2f}" + ("  still accelerating" if s.accelerating else "")
        + ("" if s.settled else f"  still rolling {SETTLE_MAX_S:g} s after it")
        for s in steps)]
    if any(s.accelerating for s in steps):
        lines.append("still accelerating: the speed rose through the step's last half, so "
                     "its steady speed is a lower bound: a longer --seconds measures it")
    if any(b.steady < a.steady - MOVING_SPEED for a, b in zip(steps, steps[1:])):
        lines.append("the steady speeds do not rise with the throttle: a flat battery, wheel "
                     "slip or a bump: rerun before trusting the numbers")
    return lines


def report(steps: list[Step], s: L2DSettings, car: str) -> list[str]:
    start, why = suggest_start(steps, s.PD_START_THROTTLE)
    return [*table(steps), why,
            *(cap_verdict(steps, label, speed, s.PD_MAX_THROTTLE)
              for _, label, speed in targets()),
            f"paste into {Path(car) / 'myconfig.py'}:",
            *myconfig_lines(steps, s, start)]


def plot_steps(steps: list[Step], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=100)
    try:
        for s in steps:
            t, v = zip(*s.samples) if s.samples else ((), ())
            ax.plot(t, v, lw=1.2, label=f"throttle {s.throttle:.2f}: {s.steady:.2f} m/s")
        ax.axvline(steps[0].seconds, color="0.5", ls=":", label="neutral")
        for (_, label, speed), style in zip(targets(), ("--", "-.")):
            ax.axhline(speed, color="tab:red", ls=style, lw=0.8, label=f"{label} {speed:g} m/s")
        ax.set_xlabel("seconds since the step's first pulse")
        ax.set_ylabel("odometry speed, m/s")
        ax.set_title(f"step test: {len(steps)} throttle steps of {steps[0].seconds:g} s")
        ax.legend(loc="upper left", fontsize=8)
        fig.tight_layout()
        fig.savefig(path)
    finally:
        plt.close(fig)


# --- the command ----------------------------------------------------------------------------
def _say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def question(throttles: list[float], seconds: float) -> str:
    listed = ", ".join(f"{t:.2f}" for t in throttles)
    return (f"step-test: with the wheels ON the floor the car drives straight ahead, steering "
            f"centred, {len(throttles)} steps of {seconds:g} s at throttle {listed}, stopping "
            f"in between: it needs about {estimated_metres(throttles, seconds):g} m of clear "
            "straight floor ahead (a high estimate from the L2D car; a faster car needs "
            "more); Ctrl-C stops it. Start?")


def _warn_above_cap(throttles: list[float], cap: float) -> None:
    above = [t for t in throttles if t > cap]
    if above:
        _say(f"warning: throttle {', '.join(f'{t:.2f}' for t in above)} above PD_MAX_THROTTLE "
             f"{cap:g}: faster than the PD will ever drive; testing above the cap is how to "
             "size it")


def _drive(cfg: Any, s: L2DSettings, throttles: list[float], seconds: float,
           yes: bool) -> list[Step] | None:
    """The steps driven, or None when the user did not confirm (nothing moved)."""
    from . import hardware
    from .parts.odometry import WheelOdometry

    source = "T265" if s.L2D_ODOMETRY == "t265" else "wheel encoder"
    parts = hardware.make_real_odometry(cfg, s)
    for part, *_ in parts:  # a throttle that does not move the car is what the test looks for
        if isinstance(part, WheelOdometry):
            part.stall_throttle = None
    odo = OdometryLoop(parts, source, s.L2D_ODOMETRY_LOST_STEPS)
    try:
        odo.wait_ready(ODOMETRY_WARMUP_S)
        if not confirmer(yes)(question(throttles, seconds)):
            return None
        # built only now: donkeycar's PWMThrottle pulses the ESC as it arms it
        (throttle, _, _), (steering, _, _) = hardware.make_actuators(cfg)
        return drive_steps(throttle, steering, odo, throttles, seconds, _say)
    finally:
        odo.close()


def _finish(steps: list[Step], s: L2DSettings, car: str, plot: Path) -> int:
    for line in report(steps, s, car):
        print(line)
    plot_steps(steps, plot)
    print(f"plot: {plot}")
    if not any(st.moved for st in steps):
        _say(f"{PROG}: no tested throttle moved the car (up to {steps[-1].throttle:.2f}): is the "
             "ESC on, armed and its battery charged? If the car did move, the odometry does "
             "not see it; if not, test higher throttles")
        return 1
    return 0


def run(args: argparse.Namespace) -> int:
    """0: the steps ran; 1: not confirmed, odometry or actuators failed, or nothing moved;
    2: the car folder, its settings or an option."""
    from ._donkeycar import load_car_config

    try:
        throttles = parse_throttles(args.throttles)
        seconds = check_seconds(args.seconds)
        cfg = load_car_config(args.car)
        s = L2DSettings.from_cfg(cfg)
        plot = plot_path(args.plot, args.car)
    except (SystemExit, ConfigError) as e:  # SystemExit: load_car_config's line (no config.py)
        _say(f"{PROG}: {e}")
        return 2
    _warn_above_cap(throttles, s.PD_MAX_THROTTLE)
    try:
        steps = _drive(cfg, s, throttles, seconds, args.yes)
    except ConfigError as e:
        _say(f"{PROG}: {e}")
        return 2
    except OdometryLost as e:
        _say(f"{PROG}: {e}; the throttle is at neutral")
        return 1
    except HardwareError as e:  # an odometry or actuator factory, or the PCA9685 mid-test
        _say(f"{PROG}: {e}")
        return 1
    except KeyboardInterrupt:
        _say(f"{PROG}: interrupted (Ctrl-C); the throttle is at neutral")
        return 1
    if steps is None:
        _say(f"{PROG}: not confirmed (answer y, or pass --yes): nothing moved")
        return 1
    return _finish(steps, s, args.car, plot)
