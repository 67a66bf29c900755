"""Fake SMBus holding a PCA9685's registers: each channel's OFF count is its servo pulse.

PCA9685 registers: LED<n>_ON_L = 6 + 4n .. LED<n>_OFF_H = 9 + 4n; a write to OFF_H completes a
channel's pulse, which goes to fakehw_state (and its log) with the time it was written.
"""

import fakehw_state as state

LED0_OFF_L = 0x08
PCA9685_ADDRESS = 0x40


class SMBus:
    def __init__(self, bus: int | None = None) -> None:
        if state.flag("FAKEHW_NO_I2C"):
            raise FileNotFoundError(2, "No such file or directory", f"/dev/i2c-{bus}")
        self.bus = bus
        self.registers: dict[tuple[int, int], int] = {}

    def _device(self, addr: int) -> None:
        if addr not in (PCA9685_ADDRESS, 0x00):
            raise OSError(121, "Remote I/O error")  # nothing answers at that address

    def write_byte_data(self, addr: int, register: int, value: int) -> None:
        self._device(addr)
        self.registers[(addr, register)] = value & 0xFF
        if 6 <= register < 6 + 4 * 16 and (register - 6) % 4 == 3:  # LED<n>_OFF_H
            channel = (register - 6) // 4
            low = self.registers.get((addr, LED0_OFF_L + 4 * channel), 0)
            state.set_pulse(channel, ((value & 0x0F) << 8) | low)

    def read_byte_data(self, addr: int, register: int) -> int:
        self._device(addr)
        return self.registers.get((addr, register), 0)

    def write_byte(self, addr: int, value: int) -> None:
        self._device(addr)

    def close(self) -> None:
        pass
