"""A fake joystick for donkeycar's real joystick classes: a js0 file whose events are read in
order, and the ioctls a PS4 pad answers (fixture ``joystick_device`` in conftest.py)."""

import array
import struct

JS_BUTTON, JS_AXIS = 0x01, 0x02
#: the kernel's codes of a PS4 pad: button 0 is cross (0x130), 1 circle; axis 0 the left
#: stick's horizontal, 4 the right stick's vertical (donkeycar's PS4 names)
BUTTON_CODES = [0x130, 0x131, 0x133, 0x134, 0x136, 0x137, 0x138, 0x139, 0x13a, 0x13b, 0x13c,
                0x13d, 0x13e]
AXIS_CODES = [0x00, 0x01, 0x02, 0x03, 0x04, 0x05, 0x10, 0x11]


def js_event(value, kind, number):
    return struct.pack("IhBB", 0, value, kind, number)


def fake_ps4(dev, monkeypatch):
    """Patch ``fcntl.ioctl`` to answer as a PS4 pad at ``dev`` does: 8 axes, 13 buttons, the
    kernel's button and axis codes, its name."""
    import fcntl

    def ioctl(fd, request, buf, *args):
        if request == 0x80016a11:
            buf[0] = len(AXIS_CODES)
        elif request == 0x80016a12:
            buf[0] = len(BUTTON_CODES)
        elif request == 0x80406a32:
            buf[:len(AXIS_CODES)] = array.array("B", AXIS_CODES)
        elif request == 0x80406a34:
            buf[:len(BUTTON_CODES)] = array.array("H", BUTTON_CODES)
        elif request & 0xFFFF == 0x6a13:
            name = b"Wireless Controller"
            buf[:len(name)] = array.array("B", name)
        return 0

    monkeypatch.setattr(fcntl, "ioctl", ioctl)
    return dev
