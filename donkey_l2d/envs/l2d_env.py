"""The L2D car's MDP as a gymnasium environment, on the embedded simulator.

The env is built from the SAME part classes the car runs (``donkey_l2d.vehicle``), with the
car's default settings (:class:`~donkey_l2d.config.L2DSettings`), called in the car's order,
so an RL library sees exactly what the car's policy sees and is paid exactly what the car pays.
One ``step(action)`` is one 20 Hz control period of the car:

1. ``action = (steering, speed)`` in [-1, 1]^2 (finite values outside are clipped, as the
   car's pilot part does); ``setpoint = task.speed_setpoint(speed)`` (Task 1 ignores the
   speed component and holds 0.5 m/s);
2. ``throttle = PDSpeedController.run(setpoint, measured_speed)``, with the measured speed
   of the observation the action was chosen on (on the car: odometry read in the same loop);
3. ``SafetyGate.run(steering, throttle, driving=True, measured_speed)``;
4. ``SimWorld.step(angle, throttle)`` (the car's actuators), then ``SimWorld.observe()``
   (camera + T265-like odometry);
5. ``DisengagementDetector.run(image)`` on the new frame (image only: no ground truth);
6. ``reward = task.reward(measured_speed, disengaged)``; ``terminated = disengaged``;
   ``truncated = steps >= max_episode_steps and not terminated``; also truncated, with reward
   0, when the car has stood (measured speed < 0.05 m/s) for ``L2D_NOT_MOVING_STEPS`` steps
   in a row, as on the car (``parts/episode.py``, :class:`MotionGuard`; the sim's odometry
   never loses track, so the car's other truncation, odometry lost, does not arise).

Reset is the car's start: the world is reset, ``warmup_steps`` periods of standing still,
then the start check of the car: a start pose the detector reads as off track (the sim's glare
lighting, 3 % of draws, can fool the fixed threshold) would end the episode at its first step
whatever the policy did, so its conditions are redrawn, as the car's sim does and as an
operator would; the reset ``info`` counts the redraws (``start_redraws``). Redraw k of a
``reset(seed=s)`` uses the world seed ``s + k * RESTART_SEED_STRIDE``, so a seed still gives
one start.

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
(:class:`~donkey_l2d.tasks.Preprocess`) with a leading channel axis: an image space, channel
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
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .. import channels as ch
from ..config import L2DSettings
from ..parts.disengagement import dark_fraction
from ..parts.episode import START_DRAWS, MotionGuard, camera_problem
from ..sim.camera import CameraModel
from ..sim.world import Observation, SimConfig, SimWorld, Truth
from ..tasks import MAX_EPISODE_STEPS, Preprocess, Task, get_task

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
#: world seed step between a seeded reset's redrawn starts (far from other episodes' seeds)
RESTART_SEED_STRIDE = 100_003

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
    key = str(track).strip().lower()
    if key not in FIXED_TRACKS + (RANDOM_TRACK,):
        raise ValueError(f"L2DEnv: unknown track {track!r}; choose one of "
                         f"{', '.join(FIXED_TRACKS + (RANDOM_TRACK,))}")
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


class L2DEnv(gym.Env):
    """The L2D MDP on the simulator; see the module docstring for the exact step.

    Args:
        track: ``"1"``, ``"2"``, ``"3"`` (the paper's tracks) or ``"random"`` (a seeded
            random track like them: a new one at every ``reset``, drawn from the env's
            ``np_random``, so ``reset(seed=s)`` always gives the same track for the same s).
        task: ``"steer"`` (Task 1: +1 per step, -10 off track, 0.5 m/s held) or ``"speed"``
            (Task 3: reward speed / max_speed, -10 x that off track), or a
            :class:`~donkey_l2d.tasks.Task`.
        max_episode_steps: time limit in actions (>= 1; L2D: 1000); ends ``truncated``.
        include_view: add the (1, 40, 40) grayscale ``view`` to the observation.
        warmup_steps: control periods of standing still (throttle 0) after each reset, as the
            car does before an episode (20 on the car; not steps of the episode).
        render_mode: ``None`` or ``"rgb_array"`` (``render()`` returns the latest frame).
        track_seed: with ``track="random"``, fix the random track (an int >= 0).
        sim_config: the world's variation (lighting, noise, jitter, width; ``seed`` seeds the
            floor texture of a fixed track); its ``track`` is replaced by ``track``.
        settings: the car's settings for the PD controller, safety gate and detector
            (default: the car's defaults).

    Seeding: ``reset(seed=s)`` seeds the env's ``np_random`` and re-seeds the world with s
    (lighting, trim, friction, sensor noise and control-period jitter all come from the
    world's generator) and fits a fresh car battery, so the same seed and the same actions
    give the same trajectory. An unseeded reset continues the streams and keeps the battery
    draining across episodes, as on a real run; the first reset of an unseeded env seeds the
    world from entropy.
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
        self._sim_config = sim_config if sim_config is not None else SimConfig()
        self.pd, self.gate, self.detector = self.settings.control_parts()
        self.guard = MotionGuard(self.settings.L2D_ODOMETRY_LOST_STEPS,
                                 self.settings.L2D_NOT_MOVING_STEPS)
        self.preprocess = Preprocess()
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.observation_space = self._make_observation_space()
        #: the simulated world (None until the first reset for a per-reset random track)
        self.world: SimWorld | None = None
        if self.track != RANDOM_TRACK or self.track_seed is not None:
            self.world = self._new_world()
        self.steps = 0  #: actions taken this episode
        self._obs: Observation | None = None
        self._ended = True
        self._started = False

    def _make_observation_space(self) -> spaces.Dict:
        cam = CameraModel()
        obs = {"image": spaces.Box(0, 255, (cam.height, cam.width, 3), np.uint8),
               "speed": spaces.Box(0.0, SPEED_HIGH, (1,), np.float32)}
        if self.include_view:
            size = self.preprocess.size
            obs["view"] = spaces.Box(0, 255, (1, size, size), np.uint8)  # channel first
        return spaces.Dict(obs)

    def _new_world(self, track_seed: int | None = None) -> SimWorld:
        if self.track != RANDOM_TRACK:
            return SimWorld(replace(self._sim_config, track=self.track))
        ts = self.track_seed if track_seed is None else track_seed
        return SimWorld(replace(self._sim_config, track=f"{RANDOM_TRACK}:{ts}", seed=ts))

    # --- gymnasium API -------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        if options:
            raise ValueError(f"L2DEnv.reset: no options are supported, got {options!r}")
        new_run = seed is not None or not self._started
        world_seed = seed
        if world_seed is None and not self._started:
            world_seed = int(self.np_random.integers(2**63))
        self._started = True
        world = self._world_for_episode(new_run)
        obs, frac, redraws = self._start(world, world_seed, new_run)
        self._obs, self._ended, self.steps = obs, False, 0
        info = self._info(-1, frac, 0.0, 0.0, 0.0)
        info[INFO_START_REDRAWS] = redraws
        return self._observation(obs), info

    def _start(self, world: SimWorld, seed: int | None, new_run: bool
               ) -> tuple[Observation, float, int]:
        """(observation, dark fraction, redraws) of a start the detector reads as on track
        (the module docstring says why and how it redraws)."""
        for k in range(START_DRAWS):
            obs = world.reset(seed=None if seed is None else seed + k * RESTART_SEED_STRIDE)
            if new_run:
                world.car.replace_battery()
            self.pd.reset()
            self.detector.reset()
            self.guard.reset()
            for _ in range(self.warmup_steps):
                obs = self._stand_still(obs)
            frac = dark_fraction(obs.image, self.detector.roi, self.detector.dark_level)
            if camera_problem(self.detector.disengaged, frac,
                              self.detector.min_dark_fraction) is None:
                return obs, frac, k
        raise RuntimeError(f"L2DEnv.reset: the detector reads off track at the start pose in "
                           f"{START_DRAWS} lighting draws (seed {seed}): check the detector "
                           "settings")

    def _world_for_episode(self, new_run: bool) -> SimWorld:
        if self.track == RANDOM_TRACK and self.track_seed is None:
            old = self.world
            self.world = self._new_world(int(self.np_random.integers(_TRACK_SEED_RANGE)))
            if old is not None and not new_run:  # the battery persists across a run
                self.world.car.battery_used_s = old.car.battery_used_s
        assert self.world is not None
        return self.world

    def _stand_still(self, obs: Observation) -> Observation:
        """One warm-up period as on the car: no set-point, throttle gated off."""
        throttle = self.pd.run(0.0, obs.speed)
        angle, throttle = self.gate.run(0.0, throttle, False, obs.speed)
        self.world.step(angle, throttle)
        obs = self.world.observe()
        self.detector.run(obs.image)
        return obs

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool,
                                         dict[str, Any]]:
        if self._obs is None or self._ended:
            raise RuntimeError("L2DEnv.step: call reset() first (no episode is running"
                               + (": the last one ended)" if self._obs is not None else ")"))
        steering, speed_action = self._check_action(action)
        measured = self._obs.speed
        setpoint = self.task.speed_setpoint(speed_action)  # PilotPart: steering clipped
        throttle = self.pd.run(setpoint, measured)
        angle, throttle = self.gate.run(min(max(steering, -1.0), 1.0), throttle, True,
                                        measured)
        self.world.step(angle, throttle)
        obs = self.world.observe()
        disengaged, frac = self.detector.run(obs.image)
        k, self.steps = self.steps, self.steps + 1
        terminated = bool(disengaged)
        standing = self.guard.update(obs.speed, None) is not None and not terminated
        reward = 0.0 if standing else self.task.reward(obs.speed, disengaged)
        truncated = not terminated and (standing or self.steps >= self.max_episode_steps)
        self._obs, self._ended = obs, terminated or truncated
        return (self._observation(obs), float(reward), terminated, truncated,
                self._info(k, frac, setpoint, angle, throttle))

    def render(self) -> np.ndarray | None:
        """The latest camera frame (a copy) for ``render_mode="rgb_array"``, else None."""
        if self.render_mode is None:
            gym.logger.warn("L2DEnv.render: render_mode is None; pass render_mode='rgb_array'")
            return None
        if self._obs is None:
            raise RuntimeError("L2DEnv.render: call reset() first")
        return self._obs.image.copy()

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

    def _observation(self, obs: Observation) -> dict[str, np.ndarray]:
        speed = min(obs.speed, SPEED_HIGH)  # a guard: never reached (see SPEED_HIGH)
        out = {"image": obs.image, "speed": np.array([speed], dtype=np.float32)}
        if self.include_view:
            out["view"] = self.preprocess(obs.image)[None]  # (1, 40, 40)
        return out

    def _info(self, k: int, frac: float, setpoint: float, angle: float, throttle: float
              ) -> dict[str, Any]:
        return {INFO_STEP: k, INFO_DARK_FRACTION: float(frac), INFO_SPEED_SETPOINT: setpoint,
                INFO_ANGLE: angle, INFO_THROTTLE: throttle,
                INFO_TRUTH: truth_info(self.world.truth)}
