"""The sim parts drive a real donkeycar Vehicle loop; the demo and bench commands run end to end."""

import json

import numpy as np

from donkey_l2d import channels as ch
from donkey_l2d._donkeycar import new_vehicle
from donkey_l2d.agents.simple import ExpertPolicy
from donkey_l2d.cli import main
from donkey_l2d.parts.pilot import PilotPart
from donkey_l2d.parts.speed_controller import PDSpeedController
from donkey_l2d.sim.devices import SimActuator, SimCamera, SimOdometry, SimTruth
from donkey_l2d.sim.world import SimConfig, SimWorld
from donkey_l2d.tasks import get_task


def test_sim_parts_in_a_donkeycar_vehicle():
    world, task = SimWorld(SimConfig(track="1", seed=3)), get_task("steer")
    veh = new_vehicle()
    veh.mem[ch.EPISODE_DRIVING] = True  # no episode manager here: the pilot always drives
    veh.add(SimCamera(world), outputs=[ch.CAM_IMAGE])
    veh.add(SimOdometry(world), outputs=ch.ODOMETRY)
    veh.add(SimTruth(world), outputs=ch.SIM_TRUTH)
    veh.add(PilotPart(ExpertPolicy(world, task), task), inputs=[ch.CAM_IMAGE, ch.SPEED,
                                                                ch.EPISODE_DRIVING],
            outputs=[ch.PILOT_ANGLE, ch.PILOT_SPEED, ch.POLICY_VERSION])
    veh.add(PDSpeedController(), inputs=[ch.PILOT_SPEED, ch.SPEED], outputs=[ch.PILOT_THROTTLE])
    veh.add(SimActuator(world), inputs=[ch.PILOT_ANGLE, ch.PILOT_THROTTLE])
    loops, _ = veh.start(rate_hz=100_000, max_loop_count=200)
    assert loops == 200
    mem = veh.mem
    img = mem[ch.CAM_IMAGE]
    assert img.shape == (120, 160, 3) and img.dtype == np.uint8
    assert 0.3 < mem[ch.SPEED] < 0.7  # the PD got the car to about 0.5 m/s
    assert mem[ch.SIM_PROGRESS] > 1.5 and not mem[ch.SIM_OFF_TRACK]
    assert world.truth.step == 200  # one control period per loop
    assert mem[ch.CONFIDENCE] == 3


def test_actuator_treats_missing_commands_as_stop():
    world = SimWorld(SimConfig(track="1", seed=0))
    act = SimActuator(world)
    for _ in range(20):
        act.run(None, None)
    assert world.truth.speed == 0.0 and world.truth.step == 20


def test_expert_demo_writes_plot_clip_and_summary(tmp_path, capsys):
    rc = main(["demo", "--expert", "--laps", "1", "--out", str(tmp_path), "--track", "3"])
    out = capsys.readouterr().out
    assert rc == 0, out
    run_dir = next(tmp_path.iterdir())
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["laps"] == 1 and not summary["left_track"]
    assert (run_dir / "trajectory.png").stat().st_size > 10_000
    assert (run_dir / "camera.gif").read_bytes()[:6] == b"GIF89a"
    assert str(run_dir) in out


def test_bench_sim_prints_json(capsys):
    assert main(["bench", "sim", "--steps", "50", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["steps"] == 50 and result["steps_per_s"] > 0 and result["render_ms_p50"] > 0


def test_unknown_track_is_one_clear_error(capsys):
    assert main(["demo", "--track", "moon", "--out", "/nonexistent"]) == 2
    err = capsys.readouterr().err
    assert "unknown track 'moon'" in err and "Traceback" not in err
