"""An I2C bus that device models attach to, with the bus time a transfer takes.

A transfer, as the master sees it (FACTS A6):
1. START and the address byte. An absent device, or one that does not ACK (booting, a
   fault), ends it here: OSError(ENODEV), the ESP32 port's code for a NACK
   (ports/esp32/machine_i2c.c error map).
2. A device that ACKs says how long it will stretch the clock in this transfer
   (`I2CDevice.ack()`); longer than the master's timeout: OSError(ETIMEDOUT) once the
   timeout has elapsed.
3. The memory-address bytes, (for a read) a repeated START and the address again, the data
   bytes, STOP: 9 bit times per byte (8 bits + ACK) plus START/STOP, at the master's `freq`,
   plus the stretching. The emulator's time advances by that (the bus's `spend_us`, given by
   its board: host_emulator.world.spend_us moves the world on without draining the scheduler
   queue, as in a native call).

The device's `read`/`write` run after the address (and memory-address) bytes, so a device
that reads the clock sees the time its data is latched.
"""

import errno

BITS_PER_BYTE = 9  # 8 data bits + ACK/NACK
START_STOP_BITS = 2  # START (or repeated START) and STOP, about a bit time each


def nack_error():
    """The OSError the ESP32 port raises when the address is not ACKed: [Errno 19] ENODEV."""
    return OSError(errno.ENODEV, "ENODEV")


def timeout_error():
    return OSError(errno.ETIMEDOUT, "ETIMEDOUT")


class I2CDevice:
    """Base of a register-level device model: override read/write (and ack for NACKs and
    clock stretching). `memaddr` is None for a plain readfrom/writeto (no register address:
    a device with a register pointer uses the first written byte as the pointer)."""

    def ack(self):
        """Called at the address byte of every transfer: raise nack_error() to NACK; return
        how long (µs) the device will stretch the clock during this transfer."""
        return 0

    def read(self, memaddr, n):
        raise OSError(errno.EIO)

    def write(self, memaddr, data):
        raise OSError(errno.EIO)


class I2CBus:
    def __init__(self, spend_us):
        self._spend_us = spend_us  # spend_us(us): the world moves on by a transfer's bus time
        self.devices = {}
        self.transfers = 0  # transfers started (including NACKed ones)
        self.bus_us = 0.0  # total bus time spent
        self._frac = 0.0  # sub-µs remainder of bus time not yet spent

    def attach(self, addr, device):
        if not 0x08 <= addr <= 0x77:
            raise ValueError("7-bit address 0x%02x is reserved" % addr)
        self.devices[addr] = device

    def detach(self, addr):
        self.devices.pop(addr, None)

    def device(self, addr, master=None):
        d = self.devices.get(addr)
        if d is None:
            raise nack_error()
        return d

    def _spend_bits(self, bits, freq, extra_us=0.0):
        us = bits * 1e6 / freq + extra_us + self._frac
        whole = int(us)
        self._frac = us - whole
        self.bus_us += bits * 1e6 / freq + extra_us
        self._spend_us(whole)

    def probe(self, addr, freq, timeout_us):
        """An address-only transfer (scan): True when the address is ACKed."""
        try:
            self.transfer(addr, freq, timeout_us, nread=0, data=b"")
            return True
        except OSError:
            return False

    def transfer(self, addr, freq, timeout_us, memaddr=None, memaddr_len=0, nread=None, data=b""):
        """One transaction: a read of `nread` bytes (after writing `memaddr_len` bytes of
        `memaddr`, with a repeated START) or a write of `data` (after the memaddr bytes).
        Returns the bytes read (reads) or None."""
        self.transfers += 1
        d = self.devices.get(addr)
        if d is None:
            self._spend_bits(BITS_PER_BYTE + START_STOP_BITS, freq)
            raise nack_error()
        try:
            stretch = d.ack()
        except OSError:
            self._spend_bits(BITS_PER_BYTE + START_STOP_BITS, freq)
            raise
        head = 1 + memaddr_len + (1 if nread is not None and memaddr_len else 0)
        if stretch > timeout_us:
            self._spend_bits(head * BITS_PER_BYTE + START_STOP_BITS, freq, timeout_us)
            raise timeout_error()
        # The device answers as of the address phase (the BNO055 latches a burst's data
        # registers when it starts); the whole transaction's bus time is spent after it,
        # in one step of the world.
        head_bits = head * BITS_PER_BYTE + START_STOP_BITS
        if nread is not None:
            out = bytes(d.read(memaddr, nread)) if nread else b""
            if len(out) != nread:
                raise RuntimeError("device model returned %d bytes, not %d" % (len(out), nread))
            self._spend_bits(head_bits + nread * BITS_PER_BYTE, freq, stretch)
            return out
        if data or memaddr_len:
            d.write(memaddr, bytes(data))
        self._spend_bits(head_bits + len(data) * BITS_PER_BYTE, freq, stretch)
        return None
