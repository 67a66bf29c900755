"""The L2D car's MDP as a gymnasium environment, on the embedded simulator.

The env drives the car's own step (:func:`donkey_l2d.vehicle.add_car_step`: the sim's camera
and odometry, the disengagement detector, the episode manager, the PD speed controller, the
safety gate and the sim's actuator in a donkeycar Vehicle, with the car's settings
:class:`~donkey_l2d.config.L2DSettings`), with the env's action where the pilot acts, and runs
the vehicle's loop one pass at a time. So an RL library sees exactly what the car's policy sees
and is paid exactly what the car pays: a seed and a sequence of actions give the car's tub
records (``tests/test_car_step_equivalence.py``). One ``step(action)`` is one 20 Hz control
period of the car:

1. ``action = (steering, speed)`` in [-1, 1]^2 (finite values outside are clipped, as the
   car's pilot part does); ``setpoint = task.speed_setpoint(speed)`` (Task 1 ignores the
   speed component and holds 0.5 m/s);
2. the rest of the car's loop: the PD speed controller (with the measured speed of the
   observation the action was chosen on), the safety gate, and the sim's actuator, which
   steps the world one control period;
3. the next loop up to the pilot: camera, odometry, the detector on the new frame (image
   only: no ground truth) and the episode manager, which pays the action:
   ``reward = task.reward(measured_speed, disengaged)``; ``terminated = disengaged``;
   ``truncated`` after ``max_episode_steps`` actions, or with reward 0 once the car has stood
   (measured speed < 0.05 m/s) for ``L2D_NOT_MOVING_STEPS`` steps in a row
   (``parts/episode.py``, :class:`MotionGuard`; the sim's odometry never loses track, so the
   car's other truncation, odometry lost, does not arise).

Reset is the car's start (the episode manager's): the world is reset, then the car stands
still for the start loop and ``warmup_steps`` more periods (the car's ``L2D_WARMUP_STEPS``),
then the start check: a start pose the detector reads as off track (the sim's glare lighting,
3 % of draws, can fool the fixed threshold) would end the episode at its first step whatever
the policy did, so its conditions are redrawn, as the car's sim does and as an operator
would; the reset ``info`` counts the redraws (``start_redraws``).

Seeding is the car's ``SIM_SEED``: ``reset(seed=s)`` starts a new run, a new world seeded with
s (lighting, trim, friction, sensor noise, control-period jitter and the floor all come from
it; a full battery) and a new car step, so it gives the first episode of the car started
with ``SIM_SEED = s``, and the same seed and actions give the same trajectory. An unseeded
reset after an episode ended drives the car's next episode (its draws keyed by s and the
world's reset count, ``SimWorld.reset``, whatever ran before; the battery keeps draining); one
that cuts an episode short starts a new car step on the same world. The first reset of an
unseeded env seeds from entropy.

Step alignment is the car's (``parts/episode.py``): env step k applies the action chosen on
observation o_k and returns o_{k+1} with the reward that action earned, i.e. the car's record
k. An episode of N actions has N steps; the last one is terminated (disengaged) or truncated
(time limit), never both. Keep the time limit in the env (``max_episode_steps``, default
1000, L2D_FACTS "MDP") rather than in gymnasium's TimeLimit wrapper, which also flags
``truncated`` on a step that terminated. NOTE: ``gymnasium.make(id, max_episode_steps=N)``
never reaches the env: ``make`` consumes that argument itself and wraps the env in TimeLimit
(N). To get the car's truncation with another limit, use ``donkey_l2d.envs.make(id,
max_episode_steps=N)`` (it hands N to the env) or construct :class:`L2DEnv` directly.

Observation (``Dict``): ``image`` (120, 160, 3) uint8 RGB camera frame (``cam/image_array``);
``speed`` (1,) float32 measured speed in m/s (noisy, in [0, 10]); with
``include_view=True`` also ``view`` (1, 40, 40) uint8, the SAC+VAE preprocessing
(:class:`~donkey_l2d.preprocess.Preprocess`) with a leading channel axis: an image space, channel
first, as Stable-Baselines3's ``CnnPolicy``/``MultiInputPolicy`` expect (``is_image_space``).

``info`` keys are the car's channel names (``donkey_l2d.channels``), so a transition's info
lines up with the car's tub record: ``l2d/step`` (index k of the action this step applied;
-1 at reset), ``l2d/dark_fraction`` (the detector's dark fraction of the new frame),
``pilot/speed`` (speed set-point, m/s), ``angle`` and ``throttle`` (what reached the motor),
and ``truth``: the simulator's ground truth (``t`` s, ``progress`` m, ``laps``, ``lap_times``
s, ``off_track``, ``lateral`` m, ``speed`` m/s true). ``truth`` is SIM-ONLY: a real car has
none of it; use it for analysis and benchmarks, never as policy input or reward.

Errors are loud: a non-finite action raises ValueError (the car's SafetyGate would quietly
zero the throttle, but in the env a NaN action is a bug in the agent); so do bad constructor
arguments. ``step()`` before ``reset()`` or after the episode ended raises RuntimeError.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .. import channels as ch
from ..config import L2DSettings
from ..parts.pilot import PilotPart
from ..preprocess import Preprocess
from ..safe_stop import new_safe_vehicle
from ..sim.camera import CameraModel
from ..sim.tracks import TrackError, load_track
from ..sim.twin_track import is_file_spec
from ..sim.world import SimConfig, SimWorld, Truth
from ..tasks import MAX_EPISODE_STEPS, Task, get_task
from ..vehicle import CarStep, add_car_step

if TYPE_CHECKING:
    from ..parts.disengagement import DisengagementDetector

#: info keys (the car's channel names, see the module docstring)
INFO_STEP = ch.EPISODE_STEP
INFO_DARK_FRACTION = ch.DARK_FRACTION
INFO_SPEED_SETPOINT = ch.PILOT_SPEED
INFO_ANGLE = ch.ANGLE
INFO_THROTTLE = ch.THROTTLE
#: sim-only ground truth: for analysis and benchmarks, never for the policy
INFO_TRUTH = "truth"
#: reset info only: start conditions redrawn because the detector read the start as off track
INFO_START_REDRAWS = "start_redraws"

FIXED_TRACKS = ("1", "2", "3")
RANDOM_TRACK = "random"
#: top of the ``speed`` observation, m/s: the sim car peaks near 7.5 m/s even at full throttle
#: (the car caps throttle at PD_MAX_THROTTLE = 0.35; Task 3 asks for at most 1.6 m/s)
SPEED_HIGH = 10.0
#: track seeds drawn for ``track="random"`` lie in [0, 2**31)
_TRACK_SEED_RANGE = 2**31


def _check_int(name: str, value: Any, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"L2DEnv: {name} must be an integer >= {low}, got {value!r}")
    return int(value)


def _check_track(track: Any, track_seed: Any) -> tuple[str, int | None]:
    if is_file_spec(str(track)):
        if track_seed is not None:
            raise ValueError(f"L2DEnv: track_seed only applies to track='random', got "
                             f"track={track!r}, track_seed={track_seed!r}")
        try:
            load_track(str(track))  # a twin file: a bad one fails here, with its reason
        except TrackError as e:
            raise ValueError(f"L2DEnv: {e}") from None
        return str(track).strip(), None
    key = str(track).strip().lower()
    if key not in FIXED_TRACKS + (RANDOM_TRACK,):
        raise ValueError(f"L2DEnv: unknown track {track!r}; choose one of "
                         f"{', '.join(FIXED_TRACKS + (RANDOM_TRACK,))} or file:PATH")
    if track_seed is not None:
        if key != RANDOM_TRACK:
            raise ValueError(f"L2DEnv: track_seed only applies to track='random', got "
                             f"track={track!r}, track_seed={track_seed!r}")
        track_seed = _check_int("track_seed", track_seed, 0)
    return key, track_seed


def truth_info(t: Truth) -> dict[str, Any]:
    """Sim-only ground truth for ``info["truth"]`` (never for the policy)."""
    return {"t": t.t, "progress": t.progress, "laps": t.laps, "lap_times": t.lap_times,
            "off_track": t.off_track, "lateral": t.lateral, "speed": t.speed}


class _EnvPolicy:
    """The policy the car's pilot part drives in the env: the action the env was given. The
    pilot part takes it as it takes any policy's (steering clipped to [-1, 1], the speed
    component through the task's set-point; straight and stopped outside DRIVING)."""

    name = "env"
    version = 0

    def __init__(self) -> None:
        self.action = (0.0, 0.0)  #: (steering, speed) of the step being run

    def initial_state(self) -> None:
        return None

    def act(self, image: np.ndarray, speed: float, state: object
            ) -> tuple[tuple[float, float], None]:
        return self.action, None


def _run_parts(vehicle: Any, entries: list) -> None:
    """One stretch of the vehicle's loop, through donkeycar's own ``update_parts``."""
    vehicle.parts, whole = entries, vehicle.parts
    try:
        vehicle.update_parts()
    finally:
        vehicle.parts = whole


class L2DEnv(gym.Env):
    """The L2D MDP on the simulator; see the module docstring for the exact step.

    Args:
        track: ``"1"``, ``"2"``, ``"3"`` (the paper's tracks) or ``"random"`` (a seeded
            random track like them: a new one at every ``reset``, drawn from the env's
            ``np_random``, so ``reset(seed=s)`` always gives the same track for the same s),
            or ``"file:PATH"``: a twin file's track with its car's fitted dynamics.
        task: ``"steer"`` (Task 1: +1 per step, -10 off track, 0.5 m/s held) or ``"speed"``
            (Task 3: reward speed / max_speed, -10 x that off track), or a
            :class:`~donkey_l2d.tasks.Task`.
        max_episode_steps: time limit in actions (>= 1; L2D: 1000); ends ``truncated``.
        include_view: add the (1, 40, 40) grayscale ``view`` to the observation.
        warmup_steps: control periods of standing still (throttle 0) after each reset's start
            loop, as the car does before an episode (20 on the car; not steps of the episode).
        render_mode: ``None`` or ``"rgb_array"`` (``render()`` returns the latest frame).
        track_seed: with ``track="random"``, fix the random track (an int >= 0).
        sim_config: the world's variation (lighting, noise, jitter, width, look); its
            ``track`` is replaced by ``track`` and its ``seed`` by the reset's seed.
        settings: the car's settings for the PD controller, safety gate, detector and the
            not-moving rule (default: the car's defaults); ``warmup_steps`` and
            ``max_episode_steps`` replace its warm-up and time limit.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, track: str | int = "1", task: str | Task = "steer",
                 max_episode_steps: int = MAX_EPISODE_STEPS, include_view: bool = False,
                 warmup_steps: int = 0, render_mode: str | None = None,
                 track_seed: int | None = None, sim_config: SimConfig | None = None,
                 settings: L2DSettings | None = None) -> None:
        self.track, self.track_seed = _check_track(track, track_seed)
        self.task = task if isinstance(task, Task) else get_task(task)
        self.max_episode_steps = _check_int("max_episode_steps", max_episode_steps, 1)
        self.warmup_steps = _check_int("warmup_steps", warmup_steps, 0)
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"L2DEnv: render_mode must be None or 'rgb_array', got "
                             f"{render_mode!r}")
        self.render_mode = render_mode
        self.include_view = bool(include_view)
        self.settings = settings if settings is not None else L2DSettings()
        self.settings.check()
        # the env's own limits may exceed the car's (lap-time runs drive 4000 steps)
        self._car_settings = replace(self.settings, L2D_WARMUP_STEPS=self.warmup_steps,
                                     L2D_MAX_EPISODE_STEPS=self.max_episode_steps)
        self._sim_config = sim_config if sim_config is not None else SimConfig()
        self.preprocess = Preprocess()
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.observation_space = self._make_observation_space()
        #: the simulated world (None until the first reset for a per-reset random track)
        self.world: SimWorld | None = None
        if not self._track_per_reset:
            self.world = self._new_world(self._sim_config.seed)
        #: the car step the env drives (None until the first reset)
        self.car: CarStep | None = None
        self.steps = 0  #: actions taken this episode
        self._ended = True
        self._started = False
        self._sense: list = []  #: the loop's parts up to the pilot ...
        self._act: list = []  #: ... and from the pilot on
        self._act_pending = False  #: the current loop's second stretch has not run yet

    @property
    def _track_per_reset(self) -> bool:
        return self.track == RANDOM_TRACK and self.track_seed is None

    @property
    def detector(self) -> DisengagementDetector | None:
        """The car step's disengagement detector (None before the first reset)."""
        return self.car.detector if self.car is not None else None

    def _make_observation_space(self) -> spaces.Dict:
        cam = CameraModel()
        obs: dict[str, spaces.Space] = {
            "image": spaces.Box(0, 255, (cam.height, cam.width, 3), np.uint8),
            "speed": spaces.Box(0.0, SPEED_HIGH, (1,), np.float32)}
        if self.include_view:
            size = self.preprocess.size
            obs["view"] = spaces.Box(0, 255, (1, size, size), np.uint8)  # channel first
        return spaces.Dict(obs)

    def _new_world(self, seed: int, track_seed: int | None = None) -> SimWorld:
        """The world the car builds with ``SIM_SEED = seed``."""
        if self.track != RANDOM_TRACK:
            return SimWorld(replace(self._sim_config, track=self.track, seed=seed))
        ts = self.track_seed if track_seed is None else track_seed
        return SimWorld(replace(self._sim_config, track=f"{RANDOM_TRACK}:{ts}", seed=seed))

    # --- gymnasium API -------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        if options:
            raise ValueError(f"L2DEnv.reset: no options are supported, got {options!r}")
        if seed is not None or not self._started or self._track_per_reset:
            self.world, self.car = self._next_world(seed), None
        if self.car is None or not self._ended:  # a new world, or an episode cut short
            self.car = self._new_car()
        self._started = True
        self._drive_to_first_step()
        self._ended, self.steps = False, 0
        info = self._info(-1)
        info[INFO_START_REDRAWS] = self.car.manager.start_redraws
        return self._observation(), info

    def _next_world(self, seed: int | None) -> SimWorld:
        """A new run's world (``seed``; the first unseeded reset draws one), or a random
        track's next one, which keeps the run's battery."""
        new_run = seed is not None or not self._started
        if seed is None:
            seed = int(self.np_random.integers(2**63))
        if not self._track_per_reset:
            return self._new_world(seed)
        world = self._new_world(seed, int(self.np_random.integers(_TRACK_SEED_RANGE)))
        if not new_run and self.world is not None:
            world.car.battery_used_s = self.world.car.battery_used_s
        return world

    def _new_car(self) -> CarStep:
        """The car's step on the env's world, with the env's action where the pilot acts."""
        veh = new_safe_vehicle()
        car = add_car_step(veh, self._car_settings, None, PilotPart(_EnvPolicy(), self.task),
                           self.task, world=self.world)
        pilot_at = next(i for i, e in enumerate(veh.parts) if e["part"] is car.driver)
        self._sense, self._act = veh.parts[:pilot_at], veh.parts[pilot_at:]
        self._act_pending = False
        return car

    def _drive_to_first_step(self) -> None:
        """Run the car's loops (the start, the warm-up standing still, the start check) until
        the manager's first driving step: its frame is the first observation."""
        assert self.car is not None  # reset() built it
        veh = self.car.vehicle
        while True:
            if self._act_pending:
                _run_parts(veh, self._act)
            _run_parts(veh, self._sense)
            self._act_pending = True
            if veh.mem[ch.EPISODE_DRIVING]:
                return

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool,
                                         dict[str, Any]]:
        if self.car is None or self._ended:
            raise RuntimeError("L2DEnv.step: call reset() first (no episode is running"
                               + (": the last one ended)" if self.car is not None else ")"))
        self.car.driver.policy.action = self._check_action(action)
        veh = self.car.vehicle
        _run_parts(veh, self._act)
        _run_parts(veh, self._sense)
        k, self.steps = self.steps, self.steps + 1
        terminated, truncated = bool(veh.mem[ch.TERMINAL]), bool(veh.mem[ch.TRUNCATED])
        self._ended = terminated or truncated
        return (self._observation(), float(veh.mem[ch.REWARD]), terminated, truncated,
                self._info(k))

    def render(self) -> np.ndarray | None:
        """The latest camera frame (a copy) for ``render_mode="rgb_array"``, else None."""
        if self.render_mode is None:
            gym.logger.warn("L2DEnv.render: render_mode is None; pass render_mode='rgb_array'")
            return None
        if self.car is None:
            raise RuntimeError("L2DEnv.render: call reset() first")
        return self.car.vehicle.mem[ch.CAM_IMAGE].copy()

    # --- helpers -------------------------------------------------------------------------
    @staticmethod
    def _check_action(action: Any) -> tuple[float, float]:
        try:
            a = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise ValueError(f"L2DEnv.step: action must be 2 numbers (steering, speed), got "
                             f"{action!r}") from e
        if a.shape != (2,):
            raise ValueError(f"L2DEnv.step: action must have shape (2,) (steering, speed), "
                             f"got shape {a.shape}")
        steering, speed = float(a[0]), float(a[1])
        if not (math.isfinite(steering) and math.isfinite(speed)):
            raise ValueError(f"L2DEnv.step: non-finite action (steering={steering}, "
                             f"speed={speed}): a bug in the agent. (On the car the SafetyGate "
                             "would zero the throttle; the env refuses instead.)")
        return steering, speed

    def _observation(self) -> dict[str, np.ndarray]:
        assert self.car is not None  # reset() built it
        mem = self.car.vehicle.mem
        image = mem[ch.CAM_IMAGE]
        speed = min(mem[ch.SPEED], SPEED_HIGH)  # a guard: never reached (see SPEED_HIGH)
        out = {"image": image, "speed": np.array([speed], dtype=np.float32)}
        if self.include_view:
            out["view"] = self.preprocess(image)[None]  # (1, 40, 40)
        return out

    def _info(self, k: int) -> dict[str, Any]:
        assert self.car is not None and self.world is not None  # reset() made both
        mem = self.car.vehicle.mem
        return {INFO_STEP: k, INFO_DARK_FRACTION: float(mem[ch.DARK_FRACTION]),
                INFO_SPEED_SETPOINT: mem[ch.PILOT_SPEED], INFO_ANGLE: mem[ch.ANGLE],
                INFO_THROTTLE: mem[ch.THROTTLE], INFO_TRUTH: truth_info(self.world.truth)}
