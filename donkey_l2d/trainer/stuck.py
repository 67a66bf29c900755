"""Stuck runs: episode after episode ending at the same spot, and actions pinned at a bound.

A policy whose action saturates (tanh at +-1) can end episode after episode off the same bend
while its trainer goes on publishing versions: a run that looks busy and learns nothing. The
harness counts it per run as the longest streak of consecutive disengagements that end within
``STEPS_APART`` steps and ``METRES_APART`` of each other (the end pose relative to the
episode's start, as the car's odometry reports it), and per episode the share of steps whose
action was at its bound (``|a| > SATURATED``).

Neither number alone is a failure, as the real car shows (its logs, ``real_dreamer_ends.json``):
its Dreamer steered at full lock on about half the steps of every episode, the full ones too
(a figure-8 needs lock turns), and one real run (Track 1, run 1) ended 11 episodes in a row
35-40 steps in, within 0.15 m of each other, before it learnt to drive. The tolerances are
the smallest that count that streak as one: 10 steps (0.5 s at 20 Hz) and 0.25 m (the car's
length is 0.26 m).
"""

from __future__ import annotations

import math

import numpy as np

from .. import channels as ch
from ..tasks import Task

STEPS_APART = 10  #: driving steps (0.5 s at 20 Hz)
METRES_APART = 0.25  #: between two episodes' end poses
SATURATED = 0.99  #: |action| above this is at its bound (tanh's +-1, or clipped noise)


def end_of(steps: int, terminal: bool, x: float, y: float, steering: np.ndarray,
           speed_action: np.ndarray | None = None) -> dict:
    """One episode's end, JSON-able: what :func:`longest_streak` and the tables read."""
    def share(a: np.ndarray) -> float:
        return round(float(np.mean(np.abs(a) > SATURATED)), 3) if len(a) else 0.0
    return {"steps": int(steps), "terminal": bool(terminal),
            "end_xy": [round(float(x), 3), round(float(y), 3)],
            "saturated_steering": share(np.asarray(steering, float)),
            "saturated_speed": None if speed_action is None
            else share(np.asarray(speed_action, float))}


def tub_end(records: list[dict], task: Task) -> dict:
    """The end of an episode tub's records (``tubs.read_tub``): the pilot's actions, the
    odometry's last pose."""
    last = records[-1] if records else {}
    steering = np.array([r[ch.PILOT_ANGLE] for r in records], float)
    speed = (np.array([task.speed_action(r[ch.PILOT_SPEED]) for r in records], float)
             if task.controls_speed else None)
    return end_of(len(records), bool(last.get(ch.TERMINAL, False)),
                  float(last.get(ch.POSE_X, 0.0)), float(last.get(ch.POSE_Y, 0.0)),
                  steering, speed)


def same_end(a: dict, b: dict) -> bool:
    """Two disengagements at the same spot: within ``STEPS_APART`` and ``METRES_APART``."""
    (ax, ay), (bx, by) = a["end_xy"], b["end_xy"]
    return (a["terminal"] and b["terminal"] and abs(a["steps"] - b["steps"]) <= STEPS_APART
            and math.hypot(ax - bx, ay - by) <= METRES_APART)


def longest_streak(ends: list[dict]) -> int:
    """The most consecutive episodes each ending where the one before did (1: none did; 0: no
    disengagement at all)."""
    best = cur = 0
    prev = None
    for e in ends:
        cur = (cur + 1 if prev is not None and same_end(prev, e) else 1) if e["terminal"] else 0
        best, prev = max(best, cur), e
    return best


def run_stuck(ends: list[dict]) -> dict:
    """A run's stuck numbers for its JSON (``bench learn``/``task1``)."""
    sat = [e["saturated_steering"] for e in ends]
    speed = [e["saturated_speed"] for e in ends if e["saturated_speed"] is not None]
    return {"longest_streak": longest_streak(ends),
            "saturated_steering": sat, "saturated_speed": speed or None,
            "median_saturated_steering": round(float(np.median(sat)), 3) if sat else None}
