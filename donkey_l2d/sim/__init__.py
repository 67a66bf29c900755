"""The embedded simulator of the three L2D tracks: camera, motors and odometry for a car
without hardware (``SimWorld``), as donkeycar parts (``SimCamera``, ``SimOdometry``,
``SimActuator``), each imported from its module on first use."""

from ..agents import lazy_attributes

__all__ = ["SimActuator", "SimCamera", "SimConfig", "SimOdometry", "SimWorld", "load_track"]

__getattr__ = lazy_attributes(__name__, {
    "SimActuator": "devices", "SimCamera": "devices", "SimOdometry": "devices",
    "SimConfig": "world", "SimWorld": "world", "load_track": "tracks"})
