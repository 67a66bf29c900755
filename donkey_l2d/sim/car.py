"""Kinematic bicycle model of the HSP 94186 Donkey car, calibrated to the real L2D car.

Why a calibrated model: the benchmark's numbers (steps to a full episode, lap times) only mean
something about the real car if the sim turns, lags and accelerates like it. The numbers come
from ``data/car_calibration.json`` (fitted to ~600k steps of the public L2D real-car logs) where
it measures them, and from our own tuning (stated at each field) where it does not.

Reference point: the pose this model reports is the camera/T265 point, because the track
file's frame and every calibrated curvature are measured there. The bicycle integrates the rear
axle; the camera sits ``cam_offset`` ahead of it.

Throttle is NOT speed: it drives a DC-motor-like longitudinal model with an ESC deadband,
stiction, rolling and turning drag, a gain that sags as the battery drains over a run, and a
floor friction that varies per track and episode. Holding a speed needs the closed-loop PD
controller, as on the real car.
"""

from __future__ import annotations

import json
import math
from collections import deque
from dataclasses import dataclass, field, replace
from importlib import resources
from typing import Any

import numpy as np

from .tracks import CAR_WIDTH_M, Pose


def _calibration() -> dict[str, Any]:
    path = resources.files("donkey_l2d.sim").joinpath("data", "car_calibration.json")
    return json.loads(path.read_text())


@dataclass(frozen=True)
class CarParams:
    """Physical and calibrated parameters; ``CarParams.from_calibration()`` is the default."""

    # --- geometry (HSP 94186 1/16 kit; width from L2D_FACTS, the rest measured off the kit) --
    wheelbase: float = 0.175  #: m
    length: float = 0.27  #: m, bumper to bumper
    width: float = CAR_WIDTH_M  #: m
    rear_overhang: float = 0.045  #: m, rear axle to rear bumper
    cam_offset: float = 0.15  #: m, camera/T265 ahead of the rear axle (front of the roll cage)

    # --- steering: Hammerstein model kappa_t = sum_j h_j f(u_{t-j}) (calibration file) -------
    #: static map f(u) = c - A tanh((u - u0) / w), curvature in 1/m at the camera point
    steer_c: float = 0.0147
    steer_A: float = 2.1027
    steer_u0: float = 0.1144
    steer_w: float = 0.5758
    #: impulse response over control steps: the positive lobe (lags 0-3) of the calibrated
    #: FIR, renormalised; the negative lobe at lags 5-8 has zero DC gain and the file
    #: attributes it to the camera lever arm and closed-loop correlation, not to the servo.
    steer_fir: tuple[float, ...] = (0.125, 0.334, 0.309, 0.232)
    #: understeer: full-lock curvature 10-17 % lower at 1.0-1.6 m/s than at 0.3-0.7 m/s
    #: (calibration file); factor (1 + k v_ref^2) / (1 + k v^2) with v_ref 0.5 m/s
    understeer_k: float = 0.111
    #: per-episode steering trim drift (std, command units). Our choice: servo horns and
    #: bumps shift the straight-ahead point a little between sessions.
    trim_std: float = 0.02
    #: per-step curvature noise (std, 1/m). Our choice: servo jitter and floor unevenness;
    #: small against the 0.08-0.10 m lateral spread of real laps.
    curvature_noise: float = 0.06

    # --- longitudinal (our model, tuned so the paper's PD at 0.5 m/s reproduces the
    # calibration's speed response: first motion ~5 steps, 50 % ~16, 90 % ~30, steady
    # throttle ~0.19; see tests/test_car.py) --------------------------------------------------
    throttle_deadband: float = 0.165  #: ESC neutral band; no drive below it
    accel_gain: float = 120.0  #: m/s^2 per unit throttle above the deadband, full battery
    rolling_decel: float = 2.2  #: m/s^2 rolling resistance and stiction at friction 1.0
    linear_drag: float = 2.0  #: 1/s, motor back-EMF and bearing drag
    quad_drag: float = 1.5  #: 1/m; with the others caps full throttle near 7 m/s
    turn_drag: float = 1.0  #: 1/s per 1/m of curvature: tyre scrub slows the car in bends
    accel_noise: float = 0.6  #: m/s^2 std of floor bumps and ESC ripple
    max_reverse_speed: float = 0.0  #: the L2D car never reverses; brake-only below zero throttle
    brake_decel: float = 4.0  #: m/s^2 per unit of negative throttle (ESC brake)

    # --- battery and floor (non-stationarity) ------------------------------------------------
    #: driving seconds from a full to an empty car battery (stock NiMH pack: 20-30 min)
    battery_capacity_s: float = 1800.0
    #: fraction of motor gain lost at an empty battery (voltage sags ~8.4 V -> ~7.1 V)
    battery_sag: float = 0.15
    #: floor friction multiplier range per episode (on top of the track's own floor)
    friction_range: tuple[float, float] = (0.85, 1.2)

    # --- T265 speed measurement --------------------------------------------------------------
    speed_noise: float = 0.015  #: m/s std; the calibration's 0.046 m/s steady std includes
    #: real speed variation in bends, which the drag terms above produce

    # --- integration -------------------------------------------------------------------------
    substeps: int = 2

    @classmethod
    def from_calibration(cls, doc: dict[str, Any] | None = None, **overrides: Any) -> CarParams:
        """Defaults with the steering map and FIR read from the calibration file itself."""
        doc = doc or _calibration()
        fit = doc["steering_curvature"]["nonlinearity"]["static_map"]["all"]["tanh_fit"]
        h = doc["steering_curvature"]["nonlinearity"]["static_map"]["all"][
            "impulse_response_normalized"][:4]
        fir = tuple(float(x) / sum(h) for x in h)
        p = cls(steer_c=fit["c"], steer_A=fit["A"], steer_u0=fit["u0"], steer_w=fit["w"],
                steer_fir=fir)
        return replace(p, **overrides)

    def static_curvature(self, u: float, trim: float = 0.0) -> float:
        """Steady-state camera-point curvature (1/m, + = left) for a held command ``u``."""
        return self.steer_c - self.steer_A * math.tanh((u - self.steer_u0 - trim) / self.steer_w)

    def command_for_curvature(self, kappa: float) -> float:
        """Inverse of the static map, clipped to [-1, 1] (used by the expert)."""
        z = (self.steer_c - kappa) / self.steer_A
        z = min(max(z, -0.999999), 0.999999)
        return float(min(max(self.steer_u0 + self.steer_w * math.atanh(z), -1.0), 1.0))


@dataclass(frozen=True)
class ControlTiming:
    """Control-period jitter of the real car's 20 Hz loop (calibration: median 50.1 ms,
    p10 45.2, p90 55.1, p99 68.6 ms): a normal core plus a rare exponential tail (our fit)."""

    median_ms: float = 50.07
    core_std_ms: float = 3.6
    tail_prob: float = 0.035
    tail_mean_ms: float = 14.0
    min_ms: float = 35.0

    def sample(self, rng: np.random.Generator) -> float:
        """One control period, seconds."""
        ms = self.median_ms + self.core_std_ms * rng.standard_normal()
        if rng.random() < self.tail_prob:
            ms += rng.exponential(self.tail_mean_ms)
        return max(ms, self.min_ms) / 1000.0


@dataclass
class CarState:
    x: float  #: rear axle, m
    y: float
    heading: float  #: rad
    v: float = 0.0  #: rear-axle speed, m/s
    kappa: float = 0.0  #: rear-axle path curvature actually applied, 1/m
    odometer: float = 0.0  #: m driven this episode
    history: deque = field(default_factory=lambda: deque([0.0] * 4, maxlen=4))


class CarModel:
    """One car; ``reset`` per episode, the battery persists across episodes of a run."""

    def __init__(self, params: CarParams | None = None, floor_friction: float = 1.0) -> None:
        self.p = params or CarParams.from_calibration()
        self.floor_friction = floor_friction
        self.battery_used_s = 0.0
        self.trim = 0.0
        self.friction = floor_friction
        self.state = CarState(0.0, 0.0, 0.0)

    # --- episode -------------------------------------------------------------------------
    def reset(self, pose: Pose, rng: np.random.Generator) -> None:
        """Place the car (camera point at ``pose``) at rest, draw this episode's trim/friction."""
        c, s = math.cos(pose.heading), math.sin(pose.heading)
        off = self.p.cam_offset
        self.trim = float(rng.normal(0.0, self.p.trim_std))
        lo, hi = self.p.friction_range
        self.friction = self.floor_friction * float(rng.uniform(lo, hi))
        lags = len(self.p.steer_fir)  # a twin's fitted FIR may be longer than the shipped 4
        self.state = CarState(pose.x - off * c, pose.y - off * s, pose.heading,
                              history=deque([self._command_curvature(0.0)] * lags, maxlen=lags))

    def replace_battery(self) -> None:
        self.battery_used_s = 0.0

    @property
    def battery_level(self) -> float:
        """1.0 full, 0.0 empty (the car keeps driving, weakly)."""
        return max(0.0, 1.0 - self.battery_used_s / self.p.battery_capacity_s)

    # --- dynamics ------------------------------------------------------------------------
    def _command_curvature(self, u: float) -> float:
        return self.p.static_curvature(u, self.trim)

    def step(self, steering: float, throttle: float, dt: float, rng: np.random.Generator) -> None:
        """Apply commands for ``dt`` seconds. Inputs must be finite; they are clipped to [-1, 1]."""
        if not (math.isfinite(steering) and math.isfinite(throttle) and math.isfinite(dt)):
            raise ValueError(f"non-finite car input: steering={steering!r}, "
                             f"throttle={throttle!r}, dt={dt!r}")
        if dt <= 0.0:
            raise ValueError(f"dt must be positive, got {dt!r}")
        p, st = self.p, self.state
        steering = min(max(steering, -1.0), 1.0)
        throttle = min(max(throttle, -1.0), 1.0)
        st.history.appendleft(self._command_curvature(steering))
        k_cam = sum(h * k for h, k in zip(p.steer_fir, st.history))
        k_cam *= (1.0 + p.understeer_k * 0.25) / (1.0 + p.understeer_k * st.v * st.v)
        k_cam += p.curvature_noise * rng.standard_normal()
        k_cam = max(min(k_cam, 0.9 / p.cam_offset), -0.9 / p.cam_offset)
        # curvature at the camera point -> at the rear axle (same turning centre)
        st.kappa = k_cam / math.sqrt(1.0 - (k_cam * p.cam_offset) ** 2)
        h = dt / p.substeps
        bump = p.accel_noise * rng.standard_normal()
        for _ in range(p.substeps):
            self._advance_speed(throttle, bump, h)
            ds = st.v * h
            dth = st.kappa * ds
            mid = st.heading + 0.5 * dth
            st.x += ds * math.cos(mid)
            st.y += ds * math.sin(mid)
            st.heading += dth
            st.odometer += ds
        st.heading = math.remainder(st.heading, math.tau)
        self.battery_used_s += dt * max(throttle, 0.0) / 0.2  # nominal drain at throttle 0.2

    def _advance_speed(self, throttle: float, bump: float, h: float) -> None:
        p, st = self.p, self.state
        gain = p.accel_gain * (1.0 - p.battery_sag * (1.0 - self.battery_level))
        drive = gain * max(0.0, throttle - p.throttle_deadband)
        if throttle < 0.0:
            drive = -p.brake_decel * (-throttle) * (1.0 if st.v > 0 else 0.0)
        resist = p.rolling_decel * self.friction
        if st.v <= 1e-6 and drive <= resist:  # stiction: a stopped car stays stopped
            st.v = 0.0
            return
        v = st.v
        accel = drive - resist - p.linear_drag * v - p.quad_drag * v * v
        accel -= p.turn_drag * abs(st.kappa) * v
        accel += bump if v > 0.02 else 0.0
        st.v = max(0.0, v + accel * h)

    # --- observation -------------------------------------------------------------------------
    @property
    def pose(self) -> Pose:
        """Camera/T265 point pose (the frame of the tracks and of the real odometry)."""
        st, off = self.state, self.p.cam_offset
        return Pose(st.x + off * math.cos(st.heading), st.y + off * math.sin(st.heading),
                    st.heading)

    @property
    def speed(self) -> float:
        """True speed of the camera/T265 point (m/s): rear-axle speed plus the lever-arm swing."""
        st = self.state
        return st.v * math.hypot(1.0, st.kappa * self.p.cam_offset)

    def measured_speed(self, rng: np.random.Generator) -> float:
        """T265 speed: the true speed plus sensor noise, never negative."""
        return max(0.0, self.speed + self.p.speed_noise * rng.standard_normal())

    def footprint(self) -> np.ndarray:
        """(8, 2) points on the outline of the car body: corners and edge midpoints."""
        st, p = self.state, self.p
        c, s = math.cos(st.heading), math.sin(st.heading)
        rear, front, half = -p.rear_overhang, p.length - p.rear_overhang, 0.5 * p.width
        mid = 0.5 * (rear + front)
        local = np.array([(rear, -half), (rear, half), (front, -half), (front, half),
                          (mid, -half), (mid, half), (rear, 0.0), (front, 0.0)])
        return np.column_stack((st.x + c * local[:, 0] - s * local[:, 1],
                                st.y + s * local[:, 0] + c * local[:, 1]))
