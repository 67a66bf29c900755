"""The simulated world: one track, one car, one camera, and the ground truth around them.

It stands in for the camera, the motors and the T265 of a real L2D car. The donkeycar parts in
``sim/devices.py`` wrap it; benchmarks and tests use it directly. Car-side code must only see
what a real car sees (image, measured speed, odometry pose); :class:`Truth` is for tests,
benchmarks and measuring the image-based disengagement detector.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .camera import CameraModel, CameraRenderer
from .car import CarModel, CarParams, ControlTiming
from .lens import FisheyeLens
from .room import RoomEffects
from .room_camera import RoomRenderer
from .tracks import DEFAULT_WIDTH_M, Pose, Projection, Track, load_track
from .twin_track import track_car_params

#: Per-track floor friction: the paper's three tracks lie in different rooms (our choice of
#: spread; the point is that one fixed throttle cannot serve every track).
FLOOR_FRICTION = {"Track 1": 1.0, "Track 2": 1.1, "Track 3": 0.9}


LOOKS = ("clean", "room")
#: the start pose placed by hand (``start_jitter``): std of the offset along and across the
#: track and of the heading. Our estimate of placing a car by eye on a marked spot.
START_JITTER_M, START_JITTER_DEG = 0.03, 3.0


@dataclass(frozen=True)
class SimConfig:
    """How the world varies; defaults are the calibrated, noisy world."""

    track: str = "1"
    track_width: float = DEFAULT_WIDTH_M
    seed: int = 0
    lighting_variation: bool = True
    sensor_noise: bool = True
    timing_jitter: bool = True
    #: camera frame age when the policy reads it, ms (uniform). Our estimate, not in the
    #: calibration file: the threaded Pi camera part hands over the newest frame of a 20 fps
    #: stream (0-50 ms old) plus ~15 ms of capture and transfer.
    obs_latency_ms: tuple[float, float] = (15.0, 65.0)
    #: what the camera sees: "clean" (a tilted pinhole view of a uniform band on a mottled
    #: floor, a wall panorama at infinity: the look the Task 1-3 results so far were made
    #: on) or "room" (the real camera's fisheye view of a black sheet on oak parquet in a
    #: furnished room, with its auto-exposure: ``sim/room.py`` lists each effect's source)
    look: str = "room"
    #: the room look's effects, each switchable (``sim/room.py``)
    room_effects: RoomEffects = field(default_factory=RoomEffects)
    #: start each episode a few cm and degrees off the start pose, as a person places the car;
    #: None: on for the room look, off for the clean one (whose results were made without)
    start_jitter: bool | None = None

    def __post_init__(self) -> None:
        if self.look not in LOOKS:
            raise ValueError(f"SimConfig.look must be one of {', '.join(LOOKS)}, got "
                             f"{self.look!r}")

    @property
    def jitters_start(self) -> bool:
        return self.look == "room" if self.start_jitter is None else self.start_jitter


@dataclass(frozen=True)
class Observation:
    """What the car's sensors report (what real parts will output)."""

    image: np.ndarray  #: (120, 160, 3) uint8 RGB
    speed: float  #: m/s, T265-like measured speed
    x: float  #: m, odometry frame: origin at the episode's start position
    y: float
    yaw: float  #: rad


@dataclass(frozen=True)
class Truth:
    """Ground truth after the latest step (sim only)."""

    t: float  #: s of sim time since reset
    step: int
    x: float
    y: float
    heading: float
    speed: float  #: true camera-point speed, m/s
    s: float  #: arclength of the closest centerline point, m
    lateral: float  #: signed offset from the centerline, + = left, m
    progress: float  #: signed distance driven along the centerline since reset, m
    laps: int  #: completed laps
    lap_times: tuple[float, ...]  #: s, time of each completed lap (the first from standstill)
    off_track: bool  #: no part of the car's footprint is on the track band
    battery: float  #: 1 full .. 0 empty


@dataclass
class _Progress:
    s: float = 0.0
    total: float = 0.0
    lap_marks: list = field(default_factory=list)


class SimWorld:
    """A calibrated L2D car on a track. ``reset()`` starts an episode; ``step()`` advances
    one control period; ``observe()`` reads the sensors."""

    def __init__(self, config: SimConfig | None = None, track: Track | None = None,
                 params: CarParams | None = None,
                 camera: CameraModel | FisheyeLens | None = None) -> None:
        self.config = config or SimConfig()
        self.track = track or load_track(self.config.track, width=self.config.track_width,
                                         seed=self.config.seed)
        # a twin's track brings its car's fitted dynamics (twin_track.py)
        self.car = CarModel(params or track_car_params(self.track),
                            floor_friction=FLOOR_FRICTION.get(self.track.name, 1.0))
        self.timing = ControlTiming()
        self.renderer = _renderer(self.config, self.track, camera)
        self.episode = 0  #: resets so far (start redraws included): keys each one's draws
        self.reset()

    # --- episode -------------------------------------------------------------------------
    def reset(self, seed: int | None = None, start: Pose | None = None) -> Observation:
        """Put the car at rest at the track's start pose (or ``start``, for tests and
        evaluations from elsewhere); new lighting, trim and friction; battery as it was.

        Every reset draws from a fresh generator keyed by (world seed, reset number), or by
        ``seed``: the car's loop keeps rendering and stepping a car that waits for weights,
        for as long as the trainer takes, so a generator carried on from those frames would
        make each episode depend on machine load. Keyed, an episode depends only on the
        seed, its number and the actions driven in it."""
        self.episode += 1
        self.rng = np.random.default_rng(
            [self.config.seed, self.episode] if seed is None else seed)
        if start is None:
            start = self._placed(self.track.start) if self.config.jitters_start \
                else self.track.start
        self.car.reset(start, self.rng)
        self._origin = start  # the T265 counts from where the car stood at the start
        self.renderer.new_episode(self.rng)
        self.t = 0.0
        self.steps = 0
        self._prev_pose = self._pose = self.car.pose
        self._last_dt = self.timing.median_ms / 1000.0
        proj = self.track.project(self._pose.x, self._pose.y)
        self._progress = _Progress(s=proj.s)
        self._truth = self._measure_truth(proj)
        return self.observe()

    def _placed(self, pose: Pose) -> Pose:
        along, across = self.rng.normal(0.0, START_JITTER_M, 2)
        c, s = math.cos(pose.heading), math.sin(pose.heading)
        return Pose(pose.x + along * c - across * s, pose.y + along * s + across * c,
                    pose.heading + math.radians(self.rng.normal(0.0, START_JITTER_DEG)))

    # --- stepping ------------------------------------------------------------------------
    def sample_period(self) -> float:
        if self.config.timing_jitter:
            return self.timing.sample(self.rng)
        return self.timing.median_ms / 1000.0

    def step(self, steering: float, throttle: float, dt: float | None = None) -> Truth:
        """Hold ``steering`` (+ = right) and ``throttle`` in [-1, 1] for one control period."""
        try:
            steering, throttle = float(steering), float(throttle)
        except (TypeError, ValueError) as e:
            raise ValueError(f"action must be two numbers, got steering={steering!r}, "
                             f"throttle={throttle!r}") from e
        if not (math.isfinite(steering) and math.isfinite(throttle)):
            raise ValueError(f"non-finite action: steering={steering!r}, throttle={throttle!r}")
        dt = self.sample_period() if dt is None else float(dt)
        self._prev_pose = self._pose
        self.car.step(steering, throttle, dt, self.rng)
        self._pose = self.car.pose
        self._last_dt = dt
        self.t += dt
        self.steps += 1
        proj = self.track.project(self._pose.x, self._pose.y)
        self._advance_progress(proj.s)
        self._truth = self._measure_truth(proj)
        return self._truth

    def _advance_progress(self, s: float) -> None:
        prog, length = self._progress, self.track.length
        ds = math.remainder(s - prog.s, length)
        prog.s = s
        prog.total += ds
        while prog.total >= (len(prog.lap_marks) + 1) * length:
            prog.lap_marks.append(self.t)

    def _measure_truth(self, proj: Projection) -> Truth:
        pose, prog = self._pose, self._progress
        off_track = self._off_track(proj.lateral)
        marks = [0.0] + prog.lap_marks
        return Truth(t=self.t, step=self.steps, x=pose.x, y=pose.y, heading=pose.heading,
                     speed=self.car.speed, s=proj.s, lateral=proj.lateral,
                     progress=prog.total, laps=len(prog.lap_marks),
                     lap_times=tuple(b - a for a, b in zip(marks, marks[1:])),
                     off_track=off_track, battery=self.car.battery_level)

    def _off_track(self, lateral: float) -> bool:
        """No point of the car's outline on the band. A centre on the band settles it cheaply;
        only a centre off it needs the outline against the whole loop."""
        half = 0.5 * self.track.width
        if abs(lateral) <= half:
            return False
        return not bool((self.track.distances(self.car.footprint()) <= half).any())

    # --- sensors -------------------------------------------------------------------------
    @property
    def truth(self) -> Truth:
        return self._truth

    def camera_pose(self) -> Pose:
        """Pose the latest frame was exposed at: ``obs_latency`` before now, interpolated."""
        lo, hi = self.config.obs_latency_ms
        latency = self.rng.uniform(lo, hi) / 1000.0 if hi > 0 else 0.0
        a, b = self._prev_pose, self._pose
        w = max(0.0, 1.0 - latency / self._last_dt) if self.steps else 1.0
        dh = math.remainder(b.heading - a.heading, math.tau)
        return Pose(a.x + w * (b.x - a.x), a.y + w * (b.y - a.y), a.heading + w * dh)

    def render(self) -> np.ndarray:
        cam = self.camera_pose()
        return self.renderer.render(cam.x, cam.y, cam.heading, self.rng, speed=self.car.speed)

    def odometry(self) -> tuple[float, float, float, float]:
        """(speed, x, y, yaw) as the T265 reports them: origin at the episode's start position."""
        start = self._origin
        return (self.car.measured_speed(self.rng), self._pose.x - start.x,
                self._pose.y - start.y, self._pose.heading)

    def observe(self) -> Observation:
        speed, x, y, yaw = self.odometry()
        return Observation(image=self.render(), speed=speed, x=x, y=y, yaw=yaw)


def _renderer(config: SimConfig, track: Track,
              camera: CameraModel | FisheyeLens | None) -> RoomRenderer | CameraRenderer:
    if config.look == "room":
        if camera is not None and not isinstance(camera, FisheyeLens):
            raise ValueError("the room look's camera is a FisheyeLens (a CameraModel is the "
                             "clean look's pinhole)")
        return RoomRenderer(track, camera, seed=config.seed,
                            lighting_variation=config.lighting_variation,
                            noise=config.sensor_noise, effects=config.room_effects)
    if isinstance(camera, FisheyeLens):
        raise ValueError("the clean look's camera is a CameraModel (a pinhole; a FisheyeLens "
                         "is the room look's)")
    return CameraRenderer(track, camera or CameraModel(), seed=config.seed,
                          lighting_variation=config.lighting_variation,
                          noise=config.sensor_noise)
