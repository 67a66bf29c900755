"""Car-side donkeycar parts: small classes with plain inputs and outputs, no training code.

``from donkey_l2d.parts import PilotPart`` imports only the part's own module (a car without a
broker never loads paho, one without a T265 never looks for pyrealsense2)."""

from ..agents import lazy_attributes

__all__ = ["CarLink", "DisengagementDetector", "EndReason", "EpisodeManager", "EpisodeRecorder",
           "LinkGate", "LinkStatus", "OdometryError", "PDSpeedController", "PilotPart",
           "SafetyGate", "T265Odometry", "WheelOdometry"]

__getattr__ = lazy_attributes(__name__, {
    "CarLink": "link", "DisengagementDetector": "disengagement", "EndReason": "episode",
    "EpisodeManager": "episode", "EpisodeRecorder": "recorder", "LinkGate": "link_gate",
    "LinkStatus": "link", "OdometryError": "odometry",
    "PDSpeedController": "speed_controller", "PilotPart": "pilot", "SafetyGate": "safety",
    "T265Odometry": "odometry", "WheelOdometry": "odometry"})
