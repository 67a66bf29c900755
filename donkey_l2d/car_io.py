"""The car's sensors and motors, sim or real: the one place ``drive`` and ``drive --manual``
(and the benchmarks and demos that build a car) get their camera, odometry and actuators, so
a car drives the same hardware the same way by hand and by policy."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from . import channels as ch
from .config import L2DSettings

if TYPE_CHECKING:
    from .sim.world import SimWorld


def sim_world(s: L2DSettings) -> SimWorld:
    """The sim car's world, as ``SIM_TRACK``, ``SIM_SEED`` and ``SIM_LOOK`` set it."""
    from .sim.world import SimConfig, SimWorld

    return SimWorld(SimConfig(track=s.SIM_TRACK, seed=s.SIM_SEED, look=s.SIM_LOOK))


def add_sources(veh: Any, s: L2DSettings, cfg: Any, world: SimWorld | None, started: list,
                buttons: bool = True) -> object:
    """Camera and odometry, and the real car's episode buttons unless ``buttons`` is False
    (manual drive starts no episodes); returns the odometry part."""
    sensors: list[tuple[Any, list, list, bool]]  # (part, inputs, outputs, threaded)
    if world is not None:
        from .sim.devices import SimCamera, SimOdometry

        sensors = [(SimCamera(world), [], [ch.CAM_IMAGE], False),
                   (SimOdometry(world), [], ch.ODOMETRY, False)]
    else:
        from .hardware import make_camera, make_real_odometry

        odometry_parts = make_real_odometry(cfg, s)  # first: an L2D car most often lacks a T265
        started.extend(p for p, *_ in odometry_parts)
        camera_parts = make_camera(cfg)
        started.extend(p for p, *_ in camera_parts)
        sensors = [*camera_parts, *odometry_parts]
    for part, inputs, outputs, threaded in sensors:
        veh.add(part, inputs=inputs, outputs=outputs, threaded=threaded)
    if world is None and buttons:
        from .hardware import add_buttons

        add_buttons(veh, cfg, s, started)
    return sensors[-1][0]


def add_actuators(veh: Any, cfg: Any, world: SimWorld | None, started: list) -> None:
    if world is not None:
        from .sim.devices import SimActuator

        actuators = [(SimActuator(world), [ch.ANGLE, ch.THROTTLE], False)]
    else:
        from .hardware import make_actuators

        actuators = make_actuators(cfg)
    for part, inputs, _threaded in actuators:
        # run in the loop, not threaded: donkeycar's PWM threads spin without sleeping, and a
        # pulse written by the loop cannot race the neutral pulse of a stop
        started.append(part)
        veh.add_motor(part, inputs=inputs)
