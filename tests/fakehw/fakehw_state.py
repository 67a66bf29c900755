"""State the fake hardware libraries share within one process: channel pulses and an event log.

The log also goes to ``$FAKEHW_LOG`` (JSON lines, ``time.monotonic()`` stamps, which Linux
keeps system-wide) so a test can read what a car process did to its hardware.
"""

from __future__ import annotations

import json
import os
import threading
import time

import numpy as np

LOCK = threading.Lock()
events: list[dict] = []
pulses: dict[int, int] = {}  #: PCA9685 channel -> latest OFF count (12-bit pulse)


def log(kind: str, **data) -> None:
    event = {"t": time.monotonic(), "kind": kind, **data}
    with LOCK:
        events.append(event)
        path = os.environ.get("FAKEHW_LOG")
        if path:
            with open(path, "a") as f:
                f.write(json.dumps(event) + "\n")


def set_pulse(channel: int, off: int) -> None:
    with LOCK:
        changed = pulses.get(channel) != off
        pulses[channel] = off
    if changed:
        log("pulse", channel=channel, pulse=off)


def throttle_fraction() -> float:
    """Forward throttle in [0, 1] from the ESC channel's pulse (0 before any pulse)."""
    channel, neutral, forward = (int(v) for v in
                                 os.environ.get("FAKEHW_THROTTLE", "0,370,500").split(","))
    with LOCK:
        pulse = pulses.get(channel)
    if pulse is None:
        return 0.0
    return min(max((pulse - neutral) / (forward - neutral), 0.0), 1.0)


def flag(name: str) -> bool:
    return os.environ.get(name, "") not in ("", "0")


def seconds(name: str) -> float | None:
    value = os.environ.get(name)
    return float(value) if value else None


def frame(width: int, height: int) -> np.ndarray:
    """An RGB frame: ``$FAKEHW_IMAGE`` resized, or a grey floor with a dark track ahead."""
    path = os.environ.get("FAKEHW_IMAGE")
    if path:
        from PIL import Image

        return np.asarray(Image.open(path).convert("RGB").resize((width, height)))
    img = np.full((height, width, 3), (150, 120, 90), np.uint8)  # oak-ish floor
    img[height // 2:, width // 5: width - width // 5] = (25, 25, 28)  # black sheet
    return img
