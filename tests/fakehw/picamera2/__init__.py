"""Fake picamera2 (the subset donkeycar's PiCamera uses): frames from fakehw_state."""

import time

import fakehw_state as state


class Picamera2:
    def __init__(self, camera_num: int = 0) -> None:
        if state.flag("FAKEHW_NO_CAMERA"):
            # what picamera2 0.3 raises when libcamera lists no camera
            raise IndexError("list index out of range")
        self.size = (640, 480)
        self.format = "RGB888"
        self.started = False

    def create_preview_configuration(self, main=None, transform=None, **kwargs):
        return {"main": dict(main or {}), "transform": transform}

    def configure(self, config) -> None:
        self.size = tuple(config["main"].get("size", self.size))
        self.format = config["main"].get("format", self.format)

    def set_controls(self, controls) -> None:
        self.controls = dict(controls)

    def start(self) -> None:
        self.started = True
        state.log("camera_start", size=list(self.size), format=self.format)

    def capture_array(self, name: str = "main"):
        if not self.started:
            raise RuntimeError("Camera must be started before capture_array")
        time.sleep(0.01)  # a real capture waits for the next frame
        # "BGR888" is libcamera's name for what numpy sees as RGB (donkeycar relies on it)
        img = state.frame(*self.size)
        return img if self.format == "BGR888" else img[..., ::-1].copy()

    def close(self) -> None:
        self.started = False
        state.log("camera_close")
