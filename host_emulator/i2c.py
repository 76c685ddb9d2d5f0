"""An I2C bus that device models attach to (the BNO055 model will be one)."""

import errno


class I2CDevice:
    """Base of a register-level device model: override read/write."""

    def read(self, memaddr, n):
        raise OSError(errno.EIO)

    def write(self, memaddr, data):
        raise OSError(errno.EIO)


class I2CBus:
    def __init__(self):
        self.devices = {}

    def attach(self, addr, device):
        if not 0x08 <= addr <= 0x77:
            raise ValueError("7-bit address 0x%02x is reserved" % addr)
        self.devices[addr] = device

    def detach(self, addr):
        self.devices.pop(addr, None)

    def device(self, addr, master):
        d = self.devices.get(addr)
        if d is None:
            raise OSError(errno.ENODEV)  # no ACK: ports/esp32/machine_i2c.c error map
        return d
