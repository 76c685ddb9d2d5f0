# Fake hardware for the scenarios, the same in the MicroPython VM and under CPython.
# Why not host_emulator/machine.py, the one strict emulation: the VM cannot import it (it lives
# in the emulator's world of boards, clocks and devices, built on CPython's contextlib, time and
# memoryview), and these must not allocate where the firmware's control path calls them (the
# VM measures its heap). mp/machine.py, the VM's `machine`, is built on these; what they offer
# stays a subset of the strict emulation's (tests/test_fake_machines.py checks it).
# No *args anywhere: a call with *args builds a tuple on the heap, and the firmware calls these
# from its control path (Drive.command), which must not allocate; the ESP32's are C functions.


class Pin:
    IN = 1  # ESP32 port values
    OUT = 3
    OPEN_DRAIN = 7
    PULL_UP = 1
    PULL_DOWN = 2
    IRQ_RISING = 1
    IRQ_FALLING = 2

    def __init__(self, id=None, mode=-1, pull=-1, value=None):
        self.id = id
        self.mode = mode
        self.level = 1 if value else 0
        self.writes = 0
        self.handler = None
        self.trigger = None

    def value(self, v=None):
        if v is None:
            return self.level
        self.level = 1 if v else 0
        self.writes += 1
        return None

    def irq(self, handler=None, trigger=None):
        self.handler = handler
        self.trigger = trigger
        return None


class PWM:
    def __init__(self, pin=None, freq=5000, duty_u16=0):
        self.pin = pin
        self.freq = freq
        self.duty = 0
        self.writes = 0
        self.duty_u16(duty_u16)

    def duty_u16(self, value=None):
        if value is None:
            return self.duty
        if not 0 <= value <= 65535:
            raise ValueError("duty_u16 must be from 0 to 65535")
        self.duty = value
        self.writes += 1
        return None


class Link:
    """What MotorNode needs of common.link.Link. record=False keeps only a count and the last
    message, so publishing through it allocates nothing of its own (for heap figures)."""

    def __init__(self, record=True):
        self.connected = True
        self.record = record
        self.published = []  # (topic, payload, retain) when recording
        self.count = 0
        self.last_topic = None
        self.last_payload = None
        self.polls = 0
        self.probes = 0
        self.unanswered = 0  # ms a PINGREQ has waited (the IMU node goes quiet past stale_ms)
        # set by MotorNode
        self.subscriptions = []
        self.latest = set()
        self.will = None
        self.on_message = None
        self.on_oversize = None
        self.on_up = None
        self.on_down = None
        self.before_block = None
        self.after_poll = None
        self.faults = 0
        self.last_error = None
        self.max_packet = 2048
        self.wifi_pm = None  # no WLAN

    def publish(self, topic, payload, retain=False):
        self.count += 1
        self.last_topic = topic
        self.last_payload = payload
        if self.record:
            self.published.append((topic, payload, retain))
        return True

    def probe(self, now_ms):
        self.probes += 1  # a PINGREQ

    def unanswered_ms(self, now_ms):
        return self.unanswered  # 0: every PINGREQ answered at once

    def poll(self, now_ms):
        self.polls += 1
        if self.after_poll is not None:
            self.after_poll(now_ms)


class BNO055Bus:
    """An I2C bus with a minimal BNO055 at 0x28 (FACTS A1): chip id, OPR_MODE (outputs zero
    in CONFIG), offsets and axis map writable in CONFIG only, RST_SYS, a fixed sample pattern
    in the other modes, CALIB_STAT; `nack` transfers fail with OSError(ENODEV) (after a
    reset: `boot_nacks`). The host emulator's register model (host_emulator/bno055/) is the full
    chip; this one also runs in the MicroPython VM. Reads allocate nothing."""

    def __init__(self, nack=0, boot_nacks=3):
        self.regs = bytearray(0x80)
        self.nack = nack
        self.boot_nacks = boot_nacks
        self.writes = []  # (register, bytes) of every write
        self.resets = 0
        self.k = 0  # samples read
        self.calib = 0x00
        self.power_on()

    def power_on(self):
        r = self.regs
        i = 0
        while i < len(r):
            r[i] = 0
            i += 1
        r[0x00] = 0xA0
        r[0x41] = 0x24
        r[0x36] = 0x0F

    def reset(self):
        self.power_on()
        self.resets += 1
        self.nack = self.boot_nacks

    def _check(self, addr):
        if addr != 0x28:
            raise OSError(19)
        if self.nack > 0:
            self.nack -= 1
            raise OSError(19)

    def _fill(self):
        r = self.regs
        mode = r[0x3D]
        z = 0
        if mode == 0:
            while z < 0x34 - 0x08:  # ACC .. GRV read zero in CONFIG
                r[0x08 + z] = 0
                z += 1
            r[0x35] = 0
            r[0x39] = 0
            return
        self.k += 1
        k = self.k
        r[0x20] = 0x00  # QUA w = 16384 - k (a unit quaternion near identity, then x)
        w = 16384 - (k & 63)
        r[0x20] = w & 0xFF
        r[0x21] = w >> 8
        x = 1400 + (k & 63) * 20  # QUA x
        r[0x22] = x & 0xFF
        r[0x23] = x >> 8
        g = -160 + k % 320  # GYR x: -10 ... +10 dps
        r[0x14] = g & 0xFF
        r[0x15] = (g >> 8) & 0xFF
        r[0x28] = 40  # LIA x: 0.40 m/s²
        r[0x0C] = 0xD4  # ACC z: 0x03D4 = 980 LSB = 9.80 m/s² (gravity, the board level)
        r[0x0D] = 0x03
        r[0x0E] = 0x20  # MAG x: 0x0320 = 800 LSB = 50 µT
        r[0x0F] = 0x03
        r[0x35] = self.calib
        r[0x39] = 5  # fusion running

    def readfrom_mem_into(self, addr, reg, buf):
        self._check(addr)
        if reg == 0x08:  # the driver's burst starts at ACC_DATA
            self._fill()
        r = self.regs
        n = len(buf)
        i = 0
        while i < n:
            buf[i] = r[reg + i]
            i += 1

    def writeto_mem(self, addr, reg, data):
        self._check(addr)
        self.writes.append((reg, bytes(data)))
        r = self.regs
        if reg == 0x3F and data[0] & 0x20:
            self.reset()
            return
        config = r[0x3D] == 0
        if reg == 0x41 and data[0] in (0x24, 0x21):
            if config:
                r[reg] = data[0]
            return
        if reg == 0x3D or config:
            i = 0
            while i < len(data):
                r[reg + i] = data[i]
                i += 1


class OffsetsStore:
    """What ImuNode needs of imu.offsets_file.OffsetsFile, in memory."""

    def __init__(self, stored=None):
        self.stored = stored
        self.saves = 0

    def load(self):
        return self.stored

    def save(self, offsets):
        self.stored = offsets
        self.saves += 1

    def clear(self):
        self.stored = None
