"""The VM's environment on the serial board: MicroPython's built-in modules (sys, os, time, gc,
vfs, machine), its import (the flash's modules, the built-in library) and its error text."""

import errno
import sys
import time as _host_time
import types

from host_emulator import clock, mptime
from host_emulator import machine as emulated_machine
from host_emulator.serial.resets import HardReset, SoftReboot

STDLIB = frozenset(
    (
        "json",
        "struct",
        "math",
        "cmath",
        "select",
        "errno",
        "binascii",
        "hashlib",
        "io",
        "re",
        "random",
        "array",
        "collections",
        "heapq",
        "micropython",
        "network",
        "umqtt",
        "socket",
        "asyncio",
        "_thread",
    )
)
ALIASES = {
    "ujson": "json",
    "ustruct": "struct",
    "uerrno": "errno",
    "ubinascii": "binascii",
    "uhashlib": "hashlib",
    "uio": "io",
    "uselect": "select",
    "ure": "re",
    "urandom": "random",
    "ucollections": "collections",
    "uasyncio": "asyncio",
}


def modules(board):
    """The modules MicroPython has built in, as the board's REPL and main.py see them."""
    osm = board.flash.module(board.release)
    sysm = types.ModuleType("sys")
    major, minor, micro = (int(x) for x in (board.release.split(".") + ["0", "0"])[:3])
    sysm.implementation = types.SimpleNamespace(
        name="micropython",
        version=(major, minor, micro, ""),
        _machine="Generic ESP32 module with ESP32",
        _mpy=0x0A06 if minor < 23 else 0x0B06,
    )
    sysm.version = "3.4.0; MicroPython v%s on 2024-11-29" % board.release
    sysm.version_info = (3, 4, 0)
    sysm.platform = "esp32"
    sysm.byteorder = "little"
    sysm.maxsize = 2**31 - 1
    sysm.path = ["", ".frozen", "/lib"]
    sysm.argv = []
    sysm.modules = {}
    sysm.stdout = sys.stdout
    sysm.stderr = sys.stdout
    sysm.stdin = None
    sysm.exit = sys.exit
    sysm.print_exception = lambda e, f=None: board.out(board.traceback_text(e))
    timem = types.ModuleType("time")
    for name in mptime.NAMES:
        setattr(timem, name, getattr(mptime, name))
    timem.sleep = lambda s: mptime.sleep_us(int(s * 1e6))
    timem.time = _host_time.time
    timem.time_ns = _host_time.time_ns
    timem.localtime = _host_time.localtime
    timem.gmtime = _host_time.gmtime
    timem.mktime = _host_time.mktime
    gcm = types.ModuleType("gc")
    gcm.collect = lambda: None
    gcm.mem_free = lambda: 110000
    gcm.mem_alloc = lambda: 10000
    gcm.enable = gcm.disable = lambda: None
    vfsm = types.ModuleType("vfs")

    def mount(*a, **k):
        raise OSError(errno.EPERM, "EPERM")  # one littlefs at "/", not remountable here

    vfsm.mount = mount
    mods = {
        "os": osm,
        "sys": sysm,
        "time": timem,
        "gc": gcm,
        "machine": machine_module(board),
        "vfs": vfsm,
    }
    for alias, name in (("uos", "os"), ("usys", "sys"), ("utime", "time")):
        mods[alias] = mods[name]
    return mods


def machine_module(board):
    """The emulator's `machine` (host_emulator.machine) with the ESP32's WDT and resets of
    this board."""
    m = types.ModuleType("machine")
    for name in (
        "Pin",
        "PWM",
        "I2C",
        "SoftI2C",
        "unique_id",
        "freq",
        "disable_irq",
        "enable_irq",
        "idle",
    ):
        setattr(m, name, getattr(emulated_machine, name))

    class WDT:
        """ESP32: a new WDT() reconfigures the one task watchdog (its timeout too)."""

        def __init__(self, id=0, timeout=5000):
            if id != 0:
                raise ValueError("")
            if timeout <= 0:
                raise ValueError("WDT timeout too short")
            board.hw.wdt_timeout_ms = int(timeout)  # ms, as v1.21+ (FACTS B4)
            board.hw.wdt_fed_us = clock.now_us()

        def feed(self):
            board.hw.wdt_fed_us = clock.now_us()

    def reset():
        raise HardReset("SW_CPU_RESET")

    def soft_reset():
        raise SoftReboot()

    m.WDT = WDT
    m.reset = reset
    m.soft_reset = soft_reset
    m.reset_cause = lambda: 5
    return m


def exception_line(e):
    """The last line of a MicroPython traceback for `e`."""
    if isinstance(e, OSError):
        code = e.errno
        if code is not None:
            return "OSError: [Errno %d] %s" % (code, errno.errorcode.get(code, str(code)))
        return "OSError: %s" % (e.args[0] if e.args else "")
    if isinstance(e, SyntaxError):
        return "SyntaxError: %s" % (e.msg or "invalid syntax")
    name = type(e).__name__
    if isinstance(e, ImportError):
        name = "ImportError"
    msg = str(e)
    if isinstance(e, KeyError) and e.args:
        msg = repr(e.args[0])
    return "%s: %s" % (name, msg) if msg else "%s: " % name
