"""One emulated ESP32: its GPIOs, PWM channels, I2C buses, scheduler queue and watchdog.

`machine` objects are thin handles onto the board that was active when they were made
(`with board.active():`), so several boards can live in one process (lockstep mode) while
the firmware, unmodified, just calls `machine.Pin(21)`.
"""

import collections

from host_emulator import world as _world
from host_emulator.i2c import I2CBus

# ESP32 (WROOM/WROVER) GPIOs usable by MicroPython; 34–39 are input only (ESP32 TRM §4.10).
VALID_GPIOS = frozenset(
    [
        0,
        1,
        2,
        3,
        4,
        5,
        12,
        13,
        14,
        15,
        16,
        17,
        18,
        19,
        21,
        22,
        23,
        25,
        26,
        27,
        32,
        33,
        34,
        35,
        36,
        37,
        38,
        39,
    ]
)
INPUT_ONLY = frozenset(range(34, 40))
SCHED_DEPTH = 8  # MICROPY_SCHEDULER_DEPTH on the ESP32 port (FACTS B1)
IRQ_RISING = 1  # machine.Pin.IRQ_RISING, IRQ_FALLING on the ESP32 port (ports/esp32/machine_pin.c)
IRQ_FALLING = 2


class BoardReset(BaseException):
    """machine.reset() or a watchdog bite: the board reboots. BaseException, so firmware's
    `except Exception` cannot swallow it, as no code survives a real reset."""


ELECTRICAL = frozenset(("mode", "pull", "out_level", "ext_level", "pwm"))


class Gpio:
    """The electrical state of one GPIO. Every change of it (and of its PWM's) counts in its
    board's `pin_changes`, so a device that reads pins every step (an ESCON) recomputes only
    when something changed."""

    def __init__(self, board, num):
        object.__setattr__(self, "board", board)
        self.num = num
        self.mode = None  # None (reset state: input, floating), "in", "out", "od"
        self.pull = None
        self.out_level = 0
        self.ext_level = None  # driven from outside (a sensor), None = floating
        self.irq_handler = None
        self.irq_trigger = 0
        self.irq_pin = None  # the machine.Pin the handler is called with
        self.pwm = None  # the PWM attached to this pin, if any

    def __setattr__(self, name, value):
        if name in ELECTRICAL:
            d = self.__dict__
            if name in d and d[name] is value:  # the same level written again: no change
                return
            self.board.pin_changes += 1
        object.__setattr__(self, name, value)

    def level(self):
        if self.mode in ("out", "od") and self.pwm is None:
            return self.out_level
        if self.ext_level is not None:
            return self.ext_level
        return 1 if self.pull == "up" else 0

    def set_output(self, level):
        self.out_level = level

    def drive(self, level):
        """A device outside drives the pin: fires the IRQ on a matching edge."""
        old = self.level()
        self.ext_level = level
        new = self.level()
        if old == new or self.irq_handler is None:
            return
        edge = IRQ_RISING if new else IRQ_FALLING
        if self.irq_trigger & edge:
            self.board.scheduler.push_irq(self.irq_handler, self.irq_pin)


class Scheduler:
    """micropython.schedule's queue: soft IRQs wait here until the VM is between bytecodes
    (here: until the world drains it). A full queue drops pin edges (FACTS B1)."""

    def __init__(self, depth=SCHED_DEPTH):
        self.depth = depth
        self.queue = collections.deque()
        self.dropped = 0
        self.ran = 0
        self.locked = 0  # machine.disable_irq() nesting

    def push(self, fn, arg):
        if len(self.queue) >= self.depth:
            raise RuntimeError("schedule queue full")
        self.queue.append((fn, arg))

    def push_irq(self, fn, arg):
        if len(self.queue) >= self.depth:
            self.dropped += 1  # the port ignores mp_sched_schedule's return value
            return
        self.queue.append((fn, arg))

    def run(self):
        if self.locked:
            return
        while self.queue:
            fn, arg = self.queue.popleft()
            self.ran += 1
            fn(arg)


class EmulatedBoard:
    """`spend_us(us)`: what the time of a native blocking call does to the world (the I2C
    buses' transfers spend it); by default the current world's (host_emulator.world)."""

    def __init__(self, name="board", spend_us=None):
        self.name = name
        # by default the current world's, blocking this board's soft IRQs only
        self.spend_us = spend_us or (lambda us: _world.spend_us(us, self))
        self.gpios = {}
        self.pin_changes = 0  # counts every change of a pin's electrical state (Gpio)
        self.scheduler = Scheduler()
        self.i2c_buses = {}  # (scl, sda) -> I2CBus
        self.wdt_timeout_ms = None
        self.wdt_fed_us = 0
        self.reset_cause = None
        self.resets = 0
        self.wifi = None  # its WiFi station (host_emulator.network), made on first use

    def gpio(self, num):
        if num not in VALID_GPIOS:
            raise ValueError("invalid pin")
        g = self.gpios.get(num)
        if g is None:
            g = self.gpios[num] = Gpio(self, num)
        return g

    def i2c_bus(self, scl, sda):
        key = (scl, sda)
        if key not in self.i2c_buses:
            self.i2c_buses[key] = I2CBus(self.spend_us)
        return self.i2c_buses[key]

    def pwm_duty(self, num):
        """(duty fraction, freq) of the PWM on GPIO num, or None when it carries none."""
        g = self.gpios.get(num)
        if g is None or g.pwm is None or not g.pwm.active:
            return None
        return g.pwm.duty_fraction(), g.pwm.freq_hz

    def check_watchdog(self, t_us):
        """The task watchdog bites when it was not fed for its timeout: the chip resets at
        once (ESP-IDF's panic handler, trigger_panic), whatever the firmware is doing, even
        inside a native call that never returns: its pins are released now; the firmware
        learns of it (BoardReset) at its next sleep or native call."""
        if self.wdt_timeout_ms is not None and self.reset_cause is None:
            if t_us - self.wdt_fed_us > self.wdt_timeout_ms * 1000:
                self.reset_cause = "watchdog"
                self.release_pins()

    def raise_reset(self):
        """The firmware's run ends here: the chip was reset (`reset_cause`)."""
        raise BoardReset(self.reset_cause)

    def release_pins(self):
        """Every pin back to a floating input, PWM off: the ESCONs see their enable input
        low and stop."""
        for g in self.gpios.values():
            g.mode = None
            g.pull = None
            g.out_level = 0
            g.irq_handler = None
            g.irq_trigger = 0
            g.irq_pin = None
            if g.pwm is not None:
                g.pwm.active = False
                g.pwm = None

    def hard_reset(self):
        """What a reset does to the hardware: pins released, soft IRQs and watchdog gone."""
        self.release_pins()
        self.scheduler = Scheduler()
        self.wdt_timeout_ms = None
        self.reset_cause = None
        self.wifi = None  # the radio is off, its power save back to the default
        self.resets += 1

    def active(self):
        """`with board.active():` makes this board the one `machine` objects attach to."""
        return _Active(self)


class _Active:
    """The context of EmulatedBoard.active() (a class, not contextlib.contextmanager: the
    lockstep enters one per board poll, and a generator per poll is a measurable cost)."""

    __slots__ = ("board", "prev")

    def __init__(self, board):
        self.board = board

    def __enter__(self):
        global _current
        self.prev = _current
        _current = self.board
        return self.board

    def __exit__(self, *exc):
        global _current
        _current = self.prev
        return False


_current = None


def active_or_none():
    return _current


def make_active(board):
    """Make `board` the active one (None: none); returns the one it replaces (the lockstep's
    poll loop: `with board.active()` without its object, per poll)."""
    global _current
    prev, _current = _current, board
    return prev


def current():
    if _current is None:
        raise RuntimeError("no emulated board is active (use `with board.active():`)")
    return _current
