"""Scripted expert driver (sim only): pure pursuit on the ground truth plus a speed profile.

It plays the "skilled human" of the Task 3 table and demonstrates for the imitation baseline,
so it must drive every track without leaving it, and it outputs what a policy outputs
(steering + speed set-point); the PD controller turns the set-point into throttle.
"""

from __future__ import annotations

import math

import numpy as np

from .car import CarParams
from .tracks import Track


class ExpertDriver:
    """``act(x, y, heading, speed) -> (steering, speed_setpoint)`` for the camera-point pose.

    ``speed`` is the set-point on straights; ``lateral_accel`` caps it in bends
    (``v <= sqrt(a / |kappa|)``), so a single expert serves Task 1 (fixed 0.5 m/s: leave
    ``lateral_accel`` at None) and Task 3 (fast, with braking ahead of bends).
    """

    def __init__(self, track: Track, params: CarParams | None = None, speed: float = 0.5,
                 lookahead: float = 0.32, lookahead_per_mps: float = 0.15,
                 lateral_accel: float | None = None, preview: float = 0.6) -> None:
        if not (math.isfinite(speed) and speed > 0):
            raise ValueError(f"expert speed must be a positive number, got {speed!r}")
        self.track = track
        self.p = params or CarParams.from_calibration()
        self.speed = speed
        self.lookahead = lookahead
        self.lookahead_per_mps = lookahead_per_mps
        self.lateral_accel = lateral_accel
        self.preview = preview
        self._kappa = np.abs(track.curvature())
        self._cum_s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(
            np.vstack([track.centerline, track.centerline[:1]]), axis=0).T))])[:-1]

    def _speed_target(self, s: float) -> float:
        if self.lateral_accel is None:
            return self.speed
        ahead = (self._cum_s - s) % self.track.length
        window = self._kappa[ahead <= self.preview + 0.3 * self.speed]
        k = float(window.max()) if len(window) else 0.0
        return min(self.speed, math.sqrt(self.lateral_accel / max(k, 1e-3)))

    def act(self, x: float, y: float, heading: float, speed: float) -> tuple[float, float]:
        off = self.p.cam_offset
        rx, ry = x - off * math.cos(heading), y - off * math.sin(heading)
        proj = self.track.project(rx, ry)
        ld = self.lookahead + self.lookahead_per_mps * max(speed, 0.0)
        target = self.track.point_at(proj.s + ld)
        dx, dy = target.x - rx, target.y - ry
        dist = max(math.hypot(dx, dy), 1e-3)
        alpha = math.atan2(dy, dx) - heading
        kappa_rear = 2.0 * math.sin(alpha) / dist
        kappa_cam = kappa_rear / math.hypot(1.0, kappa_rear * off)
        k_us = self.p.understeer_k  # undo the car's understeer at speed (CarParams)
        kappa_cam *= (1.0 + k_us * speed * speed) / (1.0 + k_us * 0.25)
        return self.p.command_for_curvature(kappa_cam), self._speed_target(proj.s)
