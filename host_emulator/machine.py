"""Stand-in for MicroPython's `machine` on the ESP32 port, as strict as the port.

Only what the firmware may use (SPEC §9.1) and the errors the port raises for misuse:
ESP32 `Pin.irq` accepts handler/trigger/wake only (FACTS B1: `hard=` raises TypeError) and is
always soft; PWM checks its ranges; I2C raises OSError(ENODEV) for an absent address.
"""

import errno

from host_emulator import board as _board
from host_emulator import clock as _clock
from host_emulator import mptime as _mptime
from host_emulator import world as _world
from host_emulator.board import BoardReset, INPUT_ONLY


class Pin:
    # ESP32 port values (ports/esp32/machine_pin.c, ESP-IDF gpio_types.h)
    IN = 1
    OUT = 3
    OPEN_DRAIN = 7
    PULL_UP = 1
    PULL_DOWN = 2
    IRQ_RISING = _board.IRQ_RISING
    IRQ_FALLING = _board.IRQ_FALLING
    WAKE_LOW = 4
    WAKE_HIGH = 5
    DRIVE_0, DRIVE_1, DRIVE_2, DRIVE_3 = 0, 1, 2, 3

    def __init__(self, id, mode=-1, pull=-1, *, value=None, drive=None, hold=None):
        if not isinstance(id, int):
            raise TypeError("can't convert %s to int" % type(id).__name__)
        self._board = _board.current()
        self._g = self._board.gpio(id)
        self.id = id
        self.init(mode, pull, value=value, drive=drive, hold=hold)

    def init(self, mode=-1, pull=-1, *, value=None, drive=None, hold=None):
        g = self._g
        if mode not in (-1, None, Pin.IN, Pin.OUT, Pin.OPEN_DRAIN):
            raise ValueError("invalid pin mode")
        if mode in (Pin.OUT, Pin.OPEN_DRAIN) and self.id in INPUT_ONLY:
            raise ValueError("pin can only be input")
        if pull not in (-1, None, Pin.PULL_UP, Pin.PULL_DOWN):
            raise ValueError("invalid pull")
        if value is not None:
            g.set_output(1 if value else 0)
        if mode == Pin.IN:
            g.mode = "in"
        elif mode == Pin.OUT:
            g.mode = "out"
        elif mode == Pin.OPEN_DRAIN:
            g.mode = "od"
        if pull == Pin.PULL_UP:
            g.pull = "up"
        elif pull == Pin.PULL_DOWN:
            g.pull = "down"
        elif pull is None:
            g.pull = None

    def value(self, *args):
        if len(args) > 1:
            raise TypeError("function takes at most 2 positional arguments")
        if not args:
            return self._g.level()
        _world.sync()
        self._g.set_output(1 if args[0] else 0)
        return None

    __call__ = value

    def on(self):
        self.value(1)

    def off(self):
        self.value(0)

    def irq(self, handler=None, trigger=IRQ_FALLING | IRQ_RISING, wake=None, **extra):
        if extra:  # `hard=`, `priority=`: not on the ESP32 port (py/argcheck.c)
            raise TypeError("extra keyword arguments given")
        if handler is not None and not callable(handler):
            raise TypeError("handler must be callable")
        if not isinstance(trigger, int) or trigger & ~(Pin.IRQ_RISING | Pin.IRQ_FALLING):
            raise ValueError("bad trigger")
        self._g.irq_handler = handler
        self._g.irq_trigger = trigger if handler is not None else 0
        self._g.irq_pin = self if handler is not None else None
        return _IRQ(self._g)

    def __repr__(self):
        return "Pin(%d)" % self.id


class _IRQ:
    def __init__(self, g):
        self._g = g

    def trigger(self):
        return self._g.irq_trigger


class PWM:
    """LEDC PWM: 1 Hz … 40 MHz; duty_u16 0…65535, duty_ns 0…period, legacy duty 0…1023."""

    _OUTPUT = frozenset(("active", "freq_hz", "_u16", "invert"))  # what the pin carries

    def __init__(self, dest, *, freq=None, duty=None, duty_u16=None, duty_ns=None, invert=False):
        pin = dest if isinstance(dest, Pin) else Pin(dest)
        self._pin = pin
        self._g = pin._g
        self.active = False
        self.freq_hz = 5000
        self._u16 = 0
        self.invert = bool(invert)
        self.init(freq=freq, duty=duty, duty_u16=duty_u16, duty_ns=duty_ns)

    def init(self, *, freq=None, duty=None, duty_u16=None, duty_ns=None, invert=None):
        given = [x for x in (duty, duty_u16, duty_ns) if x is not None]
        if len(given) > 1:
            raise ValueError("only one of parameters 'duty', 'duty_u16' or 'duty_ns' is allowed")
        if freq is not None:
            self._set_freq(freq)
        if invert is not None:
            self.invert = bool(invert)
        self.active = True
        self._g.pwm = self
        if duty is not None:
            self.duty(duty)
        elif duty_u16 is not None:
            self.duty_u16(duty_u16)
        elif duty_ns is not None:
            self.duty_ns(duty_ns)

    def deinit(self):
        _world.sync()
        self.active = False
        if self._g.pwm is self:
            self._g.pwm = None

    def __setattr__(self, name, value):
        if name in PWM._OUTPUT:  # the pin's signal changed (board.Gpio: pin_changes)
            d = self.__dict__
            if name in d and d[name] == value and type(d[name]) is type(value):
                return  # the same duty written again (every tick): no change
            self._g.board.pin_changes += 1
        object.__setattr__(self, name, value)

    def _check(self):
        if not self.active:
            raise ValueError("PWM not initialised: call init()")

    def _set_freq(self, f):
        if not isinstance(f, int) or isinstance(f, bool):
            raise TypeError("can't convert %s to int" % type(f).__name__)
        if not 1 <= f <= 40_000_000:
            raise ValueError("frequency must be from 1Hz to 40MHz")
        _world.sync()
        self.freq_hz = f

    def freq(self, f=None):
        if f is None:
            return self.freq_hz
        self._check()
        self._set_freq(f)

    def duty_u16(self, value=None):
        self._check()
        if value is None:
            return self._u16
        if not isinstance(value, int) or isinstance(value, bool):
            raise TypeError("can't convert %s to int" % type(value).__name__)
        if not 0 <= value <= 65535:
            raise ValueError("duty_u16 must be from 0 to 65535")
        _world.sync()
        self._u16 = value

    def duty(self, value=None):
        if value is None:
            return self.duty_u16() >> 6
        if not 0 <= value <= 1023:
            raise ValueError("duty must be from 0 to 1023")
        self.duty_u16(value * 65535 // 1023)

    def duty_ns(self, value=None):
        period_ns = 1_000_000_000 // self.freq_hz
        if value is None:
            return self.duty_u16() * period_ns // 65535
        if not 0 <= value <= period_ns:
            raise ValueError("duty_ns must be from 0 to %d ns" % period_ns)
        self.duty_u16(value * 65535 // period_ns)

    def duty_fraction(self):
        d = self._u16 / 65535
        return 1 - d if self.invert else d

    def __repr__(self):
        return "PWM(Pin(%d), freq=%d, duty_u16=%d)" % (self._pin.id, self.freq_hz, self._u16)


class WDT:
    def __init__(self, id=0, timeout=5000):
        if id != 0:
            raise ValueError("WDT id must be 0")
        if timeout <= 0:
            raise ValueError("WDT timeout too short")
        b = _board.current()
        self._board = b
        # ms as given: since v1.21 the port hands them to esp_task_wdt_reconfigure (before,
        # whole seconds: the quickref's "1s is the minimum"); FACTS B4
        b.wdt_timeout_ms = int(timeout) if b.wdt_timeout_ms is None else b.wdt_timeout_ms
        b.wdt_fed_us = _clock.now_us()

    def feed(self):
        self._board.wdt_fed_us = _clock.now_us()


HW_I2C_MAX_TIMEOUT_US = 13107  # ESP32: I2C_LL_MAX_TIMEOUT, a 20-bit count of 80 MHz APB cycles


def _int_arg(x):
    if not isinstance(x, int) or isinstance(x, bool):
        raise TypeError("can't convert %s to int" % type(x).__name__)
    return x


def _read_buffer(buf):
    """bytes of an object with the buffer protocol (MicroPython: str too), else TypeError."""
    if isinstance(buf, str):
        return buf.encode()
    try:
        return memoryview(buf).cast("B").tobytes()
    except TypeError:
        raise TypeError("object with buffer protocol required") from None


def _write_buffer(buf):
    """A writable byte view of buf, else TypeError (bytes and str are read-only buffers)."""
    try:
        mv = memoryview(buf)
    except TypeError:
        raise TypeError("object with buffer protocol required") from None
    if mv.readonly:
        raise TypeError("object with buffer protocol required")
    return mv.cast("B")


def _memaddr(memaddr, addrsize):
    _int_arg(memaddr)
    _int_arg(addrsize)
    if addrsize & 7 or not 0 <= addrsize <= 32:  # extmod/machine_i2c.c fill_memaddr_buf
        raise ValueError("invalid addrsize")
    n = addrsize // 8
    return (memaddr & ((1 << addrsize) - 1) if n else None), n


class I2C:
    """Hardware I2C: I2C(id, scl=, sda=, freq=400000, timeout=50000 µs).

    Every transfer takes its bus time (host_emulator.i2c: 9 bits per byte at `freq`, plus
    the device's clock stretching) and the emulator's time advances by it. The clock-stretch
    timeout is clamped to HW_I2C_MAX_TIMEOUT_US (ports/esp32/machine_i2c.c, FACTS A6);
    stretching beyond it raises OSError(ETIMEDOUT), a NACK OSError(ENODEV)."""

    _DEFAULT_PINS = {0: (18, 19), 1: (25, 26)}  # ESP32 quickref

    def __init__(self, id=0, *, scl=None, sda=None, freq=400000, timeout=50000):
        if id not in (0, 1):
            raise ValueError("I2C(%s) doesn't exist" % id)
        d_scl, d_sda = self._DEFAULT_PINS[id]
        self._setup(
            scl if scl is not None else d_scl, sda if sda is not None else d_sda, freq, timeout
        )

    def _setup(self, scl, sda, freq, timeout):
        scl = scl if isinstance(scl, Pin) else Pin(scl)
        sda = sda if isinstance(sda, Pin) else Pin(sda)
        _int_arg(freq)
        _int_arg(timeout)
        if freq <= 0:
            raise ValueError("freq must be positive")
        self.freq = freq
        self.timeout_us = timeout
        self._bus = _board.current().i2c_bus(scl.id, sda.id)

    @property
    def effective_timeout_us(self):
        return min(self.timeout_us, HW_I2C_MAX_TIMEOUT_US)

    def _xfer(self, addr, **kw):
        return self._bus.transfer(_int_arg(addr), self.freq, self.effective_timeout_us, **kw)

    def scan(self):
        return [
            a for a in range(0x08, 0x78) if self._bus.probe(a, self.freq, self.effective_timeout_us)
        ]

    def readfrom_mem(self, addr, memaddr, nbytes, *, addrsize=8):
        mem, n = _memaddr(memaddr, addrsize)
        if _int_arg(nbytes) < 0:
            raise ValueError("negative length")
        return self._xfer(addr, memaddr=mem, memaddr_len=n, nread=nbytes)

    def readfrom_mem_into(self, addr, memaddr, buf, *, addrsize=8):
        mv = _write_buffer(buf)
        mem, n = _memaddr(memaddr, addrsize)
        mv[:] = self._xfer(addr, memaddr=mem, memaddr_len=n, nread=len(mv))

    def writeto_mem(self, addr, memaddr, buf, *, addrsize=8):
        data = _read_buffer(buf)
        mem, n = _memaddr(memaddr, addrsize)
        self._xfer(addr, memaddr=mem, memaddr_len=n, data=data)

    def readfrom(self, addr, nbytes, stop=True):
        if _int_arg(nbytes) < 0:
            raise ValueError("negative length")
        return self._xfer(addr, nread=nbytes)

    def readfrom_into(self, addr, buf, stop=True):
        mv = _write_buffer(buf)
        mv[:] = self._xfer(addr, nread=len(mv))

    def writeto(self, addr, buf, stop=True):
        data = _read_buffer(buf)
        self._xfer(addr, data=data)
        return len(data)  # the number of ACKs: every byte


class SoftI2C(I2C):
    """Bit-banged I2C: SoftI2C(scl, sda, *, freq=400000, timeout=50000 µs); its clock-stretch
    timeout is the one given (no clamp)."""

    def __init__(self, scl, sda, *, freq=400000, timeout=50000):
        self._setup(scl, sda, freq, timeout)

    @property
    def effective_timeout_us(self):
        return self.timeout_us


def reset():
    raise BoardReset("machine.reset()")


def soft_reset():
    raise BoardReset("machine.soft_reset()")


def unique_id():
    return bytes(b"\x24\x0a\xc4") + _board.current().name.encode()[:3].ljust(3, b"\0")


def freq(hz=None):
    return 240_000_000 if hz is None else None


def disable_irq():
    s = _board.current().scheduler
    s.locked += 1
    return s.locked - 1


def enable_irq(state=0):
    s = _board.current().scheduler
    s.locked = state
    if not state:
        s.run()


def idle():
    _mptime.sleep_us(100)


__all__ = [
    "Pin",
    "PWM",
    "WDT",
    "I2C",
    "SoftI2C",
    "reset",
    "soft_reset",
    "unique_id",
    "freq",
    "disable_irq",
    "enable_irq",
    "idle",
    "BoardReset",
    "errno",
]


class Timer:
    """ESP32 `machine.Timer` (FACTS B1): hardware timers 0-3, `init(mode=, period= ms or
    freq= Hz, callback=)`. The callback is always soft: queued on the board's scheduler like a
    pin IRQ (dropped when the queue is full), so it runs between bytecodes and inside sleeps,
    never while the VM is in a native blocking call. `hard=True` raises ValueError."""

    ONE_SHOT = 0
    PERIODIC = 1

    def __init__(self, id, **kwargs):
        if not isinstance(id, int) or not 0 <= id <= 3:
            raise ValueError("invalid Timer number")
        self._board = _board.current()
        self._due_us = None
        self._world = None
        if kwargs:
            self.init(**kwargs)

    def init(self, *, mode=PERIODIC, period=-1, freq=-1, callback=None, hard=False):
        if hard:
            raise ValueError("hard Timer callbacks are not supported")
        if period > 0:
            self._period_us = int(period) * 1000
        elif freq > 0:
            self._period_us = max(1, int(1_000_000 / freq))
        else:
            raise ValueError("period or freq must be given")
        self._mode = mode
        self._callback = callback
        self._due_us = _clock.now_us() + self._period_us
        if self._world is None:
            self._world = _world.current()
            self._world.add_device(self)

    def deinit(self):
        self._due_us = None
        if self._world is not None:
            self._world.devices.remove(self)
            self._world = None

    def step(self, t0, t1):
        """World device: queue the callback at each expiry up to t1; no pin events.

        Real time: when the world is catching up on time the process did not get (the host
        ran something else), the board's VM did not run either, so the expiries of that span
        are one callback, queued once the world has caught up: late, as after a native call
        on the board (pin edges are replayed as they came; a timer is not)."""
        clock = _clock.get()
        if clock.realtime and clock._real_us() - t1 > self._period_us:  # catching up
            return []
        fired = False
        while self._due_us is not None and self._due_us <= t1:
            if self._callback is not None and not fired:
                self._board.scheduler.push_irq(self._callback, self)
                fired = True
            self._due_us = self._due_us + self._period_us if self._mode == Timer.PERIODIC else None
        return []
