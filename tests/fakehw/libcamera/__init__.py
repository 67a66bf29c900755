"""Fake libcamera: the Transform that donkeycar's PiCamera passes to picamera2."""


class Transform:
    def __init__(self, hflip: bool = False, vflip: bool = False) -> None:
        self.hflip, self.vflip = bool(hflip), bool(vflip)
