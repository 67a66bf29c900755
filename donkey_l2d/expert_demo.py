"""``donkey-l2d demo --expert``: the sim car, driven by the expert through a real donkeycar
Vehicle loop, drives N laps of a track; writes a trajectory plot, a camera clip and a summary
to a run folder. A one-minute look at the sim, the parts and the reports, with no learning.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import channels as ch
from ._donkeycar import new_vehicle
from .parts.speed_controller import PDSpeedController
from .sim.parts import ExpertPilot, SimActuator, SimCamera, SimOdometry, SimTruth
from .sim.report import plot_trajectories, write_clip
from .sim.world import SimConfig, SimWorld


@dataclass(eq=False)  # donkeycar's profiler keys parts by identity
class RunRecorder:
    """Part: keeps the trajectory and the camera frames of a run, and stops the vehicle when
    the target lap count is reached, the car leaves the track, or the step budget runs out."""

    world: SimWorld
    laps: int
    max_steps: int
    clip_every: int = 2
    stop: object = None
    poses: list = field(default_factory=list)
    speeds: list = field(default_factory=list)
    frames: list = field(default_factory=list)
    reason: str = ""

    def run(self, image, laps, off_track) -> None:
        t = self.world.truth
        self.poses.append((t.x, t.y))
        self.speeds.append(t.speed)
        if image is not None and t.step % self.clip_every == 0:
            self.frames.append(image)
        if laps is not None and laps >= self.laps:
            self.reason = f"{laps} laps"
        elif off_track:
            self.reason = "left the track"
        elif t.step >= self.max_steps:
            self.reason = "step budget"
        if self.reason and self.stop is not None:
            self.stop()


def run_expert_demo(out: str | Path = "runs", track: str = "1", laps: int = 3, seed: int = 0,
             speed: float = 0.5, realtime: bool = False, clip_seconds: float = 8.0) -> dict:
    """Drive ``laps`` laps with the expert; returns the summary (also written as JSON)."""
    world = SimWorld(SimConfig(track=track, seed=seed))
    veh = new_vehicle()
    rec = RunRecorder(world, laps=laps, max_steps=int(laps * world.track.length / speed * 20 * 2))
    rec.stop = lambda: setattr(veh, "on", False)
    veh.add(SimCamera(world), outputs=[ch.CAM_IMAGE])
    veh.add(SimOdometry(world), outputs=ch.ODOMETRY)
    veh.add(SimTruth(world), outputs=ch.SIM_TRUTH)
    veh.add(ExpertPilot(world, speed=speed), inputs=[ch.SPEED],
            outputs=[ch.PILOT_ANGLE, ch.PILOT_SPEED])
    veh.add(PDSpeedController(), inputs=[ch.PILOT_SPEED, ch.SPEED], outputs=[ch.PILOT_THROTTLE])
    veh.add(SimActuator(world), inputs=[ch.PILOT_ANGLE, ch.PILOT_THROTTLE])
    veh.add(rec, inputs=[ch.CAM_IMAGE, ch.SIM_LAPS, ch.SIM_OFF_TRACK])
    t0 = time.perf_counter()
    result = veh.start(rate_hz=20 if realtime else 100_000, max_loop_count=rec.max_steps + 10)
    wall = time.perf_counter() - t0
    if result is None:  # Vehicle.start swallows exceptions and returns None
        raise RuntimeError("the vehicle loop failed; see the traceback above")

    truth = world.truth
    run_dir = Path(out) / f"demo-expert-{world.track.name.replace(' ', '').lower()}-" \
                          f"{time.strftime('%Y%m%d-%H%M%S')}"
    run_dir.mkdir(parents=True, exist_ok=True)
    plot = plot_trajectories(world.track, [np.array(rec.poses)], run_dir / "trajectory.png",
                             title=f"expert, {world.track.name}: {truth.laps} laps",
                             speeds=[np.array(rec.speeds)],
                             disengagements=[rec.poses[-1]] if truth.off_track else ())
    keep = int(clip_seconds * 20 / rec.clip_every)
    clip = write_clip(rec.frames[-keep:], run_dir / "camera.gif", fps=20 / rec.clip_every)
    summary = {
        "track": world.track.name, "seed": seed, "speed_setpoint_mps": speed,
        "laps": truth.laps, "lap_times_s": [round(x, 3) for x in truth.lap_times],
        "left_track": truth.off_track, "stop_reason": rec.reason, "steps": truth.step,
        "sim_time_s": round(truth.t, 2), "wall_time_s": round(wall, 2),
        "mean_speed_mps": round(float(np.mean(rec.speeds)), 3),
        "files": {"trajectory": plot.name, "clip": clip.name},
    }
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    summary["run_dir"] = str(run_dir)
    return summary
