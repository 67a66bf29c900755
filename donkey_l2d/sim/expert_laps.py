"""``donkey-l2d demo --expert``: the sim car, driven by the expert through the car's own step
(``vehicle.add_car_step``: detector, episode manager, PD, safety gate), drives N laps of a
track; writes a trajectory plot, a camera clip and a summary to a run folder. A one-minute
look at the sim, the parts and the reports, with no learning. As on the car, the clock starts
at the episode's start: lap times and sim time include its warm-up standing still.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .. import channels as ch
from ..agents.simple import ExpertPolicy
from ..car_io import sim_world
from ..config import L2DSettings
from ..episode_state import State
from ..parts.episode import EndReason, EpisodeManager
from ..parts.pilot import PilotPart
from ..safe_stop import new_safe_vehicle
from ..tasks import get_task
from ..vehicle import add_car_step
from .devices import SimTruth
from .report import plot_trajectories, write_clip
from .world import SimWorld


@dataclass(eq=False)  # donkeycar's profiler keys parts by identity
class RunRecorder:
    """Part: keeps the trajectory and the camera frames of the episode, and stops the vehicle
    when the target lap count is reached, the car leaves the track, or the episode ends (the
    detector, the step budget)."""

    world: SimWorld
    manager: EpisodeManager
    laps: int
    clip_every: int = 2
    stop: Callable[[], None] | None = None  #: the vehicle's stop (set once it is built)
    poses: list = field(default_factory=list)
    speeds: list = field(default_factory=list)
    frames: list = field(default_factory=list)
    reason: str = ""

    def run(self, image: np.ndarray | None, laps: int | None, off_track: bool, driving: bool,
            state: State) -> None:
        t = self.world.truth
        if driving:
            self.poses.append((t.x, t.y))
            self.speeds.append(t.speed)
            if image is not None and t.step % self.clip_every == 0:
                self.frames.append(image)
        if laps is not None and laps >= self.laps:
            self.reason = f"{laps} laps"
        elif off_track:
            self.reason = "left the track"
        elif state == State.ENDED:
            end = self.manager.history[-1]["end_reason"]
            self.reason = "step budget" if end == EndReason.TIME_LIMIT else end.replace("_", " ")
        if self.reason and self.stop is not None:
            self.stop()


def run_expert_demo(out: str | Path = "runs", track: str = "1", laps: int = 3, seed: int = 0,
             speed: float = 0.5, realtime: bool = False, clip_seconds: float = 8.0) -> dict:
    """Drive ``laps`` laps with the expert; returns the summary (also written as JSON)."""
    settings = L2DSettings(SIM=True, SIM_TRACK=track, SIM_SEED=seed, SIM_REALTIME=realtime)
    world = sim_world(settings)
    task = replace(get_task("steer"), fixed_speed=speed)  # the expert holds the demo's speed
    budget = int(laps * world.track.length / speed * L2DSettings.DRIVE_LOOP_HZ * 2)
    veh = new_safe_vehicle()
    step = add_car_step(veh, replace(settings, L2D_MAX_EPISODE_STEPS=budget), None,
                        PilotPart(ExpertPolicy(world, task), task), task, world=world,
                        episodes=1)
    rec = RunRecorder(world, step.manager, laps=laps, stop=lambda: setattr(veh, "on", False))
    veh.add(SimTruth(world), outputs=ch.SIM_TRUTH)
    veh.add(rec, inputs=[ch.CAM_IMAGE, ch.SIM_LAPS, ch.SIM_OFF_TRACK, ch.EPISODE_DRIVING,
                         ch.EPISODE_STATE])
    t0 = time.perf_counter()
    result = veh.start(rate_hz=settings.DRIVE_LOOP_HZ if realtime else 100_000)
    wall = time.perf_counter() - t0
    if result is None:  # Vehicle.start swallows exceptions and returns None
        raise RuntimeError("the vehicle loop failed; see the traceback above")
    return _report(world, rec, Path(out), seed, speed, wall, clip_seconds)


def _report(world: SimWorld, rec: RunRecorder, out: Path, seed: int, speed: float,
            wall: float, clip_seconds: float) -> dict:
    truth = world.truth
    run_dir = out / f"demo-expert-{world.track.name.replace(' ', '').lower()}-" \
                    f"{time.strftime('%Y%m%d-%H%M%S')}"
    run_dir.mkdir(parents=True, exist_ok=True)
    plot = plot_trajectories(world.track, [np.array(rec.poses)], run_dir / "trajectory.png",
                             title=f"expert, {world.track.name}: {truth.laps} laps",
                             speeds=[np.array(rec.speeds)],
                             disengagements=[rec.poses[-1]] if truth.off_track else ())
    fps = L2DSettings.DRIVE_LOOP_HZ / rec.clip_every
    clip = write_clip(rec.frames[-int(clip_seconds * fps):], run_dir / "camera.gif", fps=fps)
    summary = {
        "track": world.track.name, "seed": seed, "speed_setpoint_mps": speed,
        "laps": truth.laps, "lap_times_s": [round(x, 3) for x in truth.lap_times],
        "left_track": truth.off_track, "stop_reason": rec.reason, "steps": len(rec.poses),
        "sim_time_s": round(truth.t, 2), "wall_time_s": round(wall, 2),
        "mean_speed_mps": round(float(np.mean(rec.speeds)), 3),
        "files": {"trajectory": plot.name, "clip": clip.name},
    }
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    summary["run_dir"] = str(run_dir)
    return summary
