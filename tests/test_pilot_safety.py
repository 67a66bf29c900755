"""The pilot swaps weights only between episodes; nothing unsafe reaches the motor."""

import math

import numpy as np
import pytest

from donkey_l2d import channels as ch
from donkey_l2d._donkeycar import import_donkeycar, new_vehicle
from donkey_l2d.agents import PolicyContext, make_policy
from donkey_l2d.parts.pilot import PilotPart
from donkey_l2d.parts.safety import SafetyGate
from donkey_l2d.tasks import get_task

IMG = np.zeros((120, 160, 3), np.uint8)


class _Const:
    """Counts its steps in its state, and the episodes the pilot starts."""

    def __init__(self, steer, version):
        self.name, self.version, self.steer, self.episodes = "const", version, steer, 0
        self.states = []

    def initial_state(self):
        self.episodes += 1
        return 0

    def act(self, image, speed, state):
        self.states.append(state)
        return (self.steer, 0.3), state + 1


def _steering(value: float) -> dict:
    """Example-agent weights that steer ``value`` on any frame (the constant feature)."""
    W = np.zeros((2, 102), np.float32)
    W[0, -1] = np.arctanh(value)
    return {"W": W, "log_std": np.full(2, -30, np.float32)}  # exploration noise ~1e-13


def test_weights_swap_only_at_the_next_episode_start():
    task = get_task("steer")
    pilot = PilotPart(make_policy("example", PolicyContext(task=task)), task)
    pilot.offer_weights(_steering(0.1), 1, "A")
    assert pilot.run(IMG, 0.5, True) == (pytest.approx(0.1), 0.5, 1, None)  # 0.5 m/s: Task 1
    pilot.offer_weights(_steering(-0.4), 2, "A")
    assert pilot.run(IMG, 0.5, True)[:3] == (pytest.approx(0.1), 0.5, 1)  # mid-episode: v1
    assert pilot.run(IMG, 0.5, False) == (0.0, 0.0, 1, None)  # between episodes: stopped
    assert pilot.run(IMG, 0.5, True)[:3] == (pytest.approx(-0.4), 0.5, 2)
    assert pilot.weights_id == ("A", 2)


def test_the_pilot_holds_the_policy_state_and_starts_it_fresh_each_episode():
    policy = _Const(0.1, 1)
    pilot = PilotPart(policy, get_task("steer"))
    for driving in (True, True, True, False, True, True):
        pilot.run(IMG, 0.5, driving)
    assert policy.states == [0, 1, 2, 0, 1] and policy.episodes == 2


def test_task3_speed_mapping_and_nonfinite_policy_output():
    task = get_task("speed")
    pilot = PilotPart(_Const(2.0, 0), task)
    angle, setpoint, _, failure = pilot.run(IMG, 0.0, True)
    assert angle == 1.0 and failure is None  # clipped
    assert setpoint == pytest.approx(task.min_speed + 0.65 * (task.max_speed - task.min_speed))
    lines = []
    pilot = PilotPart(_Const(math.nan, 0), task)
    pilot.on_unusable = lines.append
    # straight and speed 0 (the PD's throttle 0) that step, and why, until the episode ends
    angle, setpoint, _, failure = pilot.run(IMG, 0.0, True)
    assert (angle, setpoint) == (0.0, 0.0) and "non-finite action (nan, 0.3)" in failure
    assert lines == [failure] and not pilot.can_drive  # nothing trusted to go back to
    assert pilot.run(IMG, 0.0, True) == (0.0, 0.0, 0, failure)  # it acts no more


def test_safety_gate():
    gate = SafetyGate(max_throttle=0.4)
    assert gate.run(0.2, 0.3, True, 0.5) == (0.2, 0.3)
    assert gate.run(0.2, 0.3, False, 0.5) == (0.2, 0.0)  # not driving: no throttle
    assert gate.run(0.2, 0.9, True, 0.5) == (0.2, 0.4)
    assert gate.run(-3.0, 0.1, True, 0.5) == (-1.0, 0.1)
    assert gate.run(0.0, -0.9, True, 0.5) == (0.0, -0.4)  # reverse: the same cap
    for bad in ((math.nan, 0.2, True, 0.5), (0.1, math.inf, True, 0.5), (0.1, 0.2, True, math.nan)):
        assert gate.run(*bad) == (0.0, 0.0)
    assert gate.blocked == 3
    assert gate.run(None, None, True, None) == (0.0, 0.0)


def test_builtin_policies():
    ctx = PolicyContext(task=get_task("steer"), seed=1)
    p = make_policy("random", ctx)
    acts = np.array([p.act(IMG, 0.0, None)[0] for _ in range(500)])
    assert acts.min() >= -1 and acts.max() <= 1 and acts.std(axis=0).min() > 0.4
    with pytest.raises(ValueError, match="--sim"):
        make_policy("expert", ctx)


class _FakePCA9685Pulse:
    """Stands in for the PCA9685 channel (hardware that cannot exist here)."""

    def __init__(self):
        self.pulses = []

    def set_pulse(self, pulse):
        self.pulses.append(pulse)

    def run(self, pulse):
        self.set_pulse(pulse)


class _Boom:
    def __init__(self):
        self.n = 0

    def run(self):
        self.n += 1
        if self.n == 20:
            raise RuntimeError("a part failed")
        return True, 0.3


def test_part_exception_leaves_the_real_throttle_part_at_zero():
    import_donkeycar()
    from donkeycar.parts.actuator import PWMThrottle

    controller = _FakePCA9685Pulse()
    throttle = PWMThrottle(controller=controller, max_pulse=500, zero_pulse=370, min_pulse=220)
    veh = new_vehicle()
    veh.add(_Boom(), outputs=[ch.EPISODE_DRIVING, ch.PILOT_THROTTLE])
    veh.add(SafetyGate(), inputs=[ch.PILOT_ANGLE, ch.PILOT_THROTTLE, ch.EPISODE_DRIVING],
            outputs=[ch.ANGLE, ch.THROTTLE])
    veh.add(throttle, inputs=[ch.THROTTLE])
    assert veh.start(rate_hz=1000, max_loop_count=100) is None  # donkeycar swallowed the error
    assert max(controller.pulses) > 370  # it was driving
    assert controller.pulses[-1] == 370  # and shutdown left the ESC at its stop pulse
