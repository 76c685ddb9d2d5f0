"""The serial board: an ESP32 running MicroPython, its life as seen on the line (power-on,
boot.py and main.py, soft reboot, hard reset, the watchdog, Ctrl-C while code runs), the VM's
environment and the hardware around the chip; the REPL itself is serial/repl.py.
The firmware runs in the main thread; the line is served by its own I/O thread."""

import builtins
import gc as _host_gc
import json
import os
import pathlib
import runpy
import signal
import sys
import threading
import time as _host_time
import traceback

from host_emulator import board as emulated
from host_emulator import clock
from host_emulator import run as emulator_run
from host_emulator import world as emulated_world
from host_emulator.serial import vm
from host_emulator.serial.flash import Flash
from host_emulator.serial.repl import Repl
from host_emulator.serial.resets import HardReset, PowerOff, SoftReboot
from host_emulator.umqtt import simple as umqtt_simple


class SerialBoard(Repl):
    def __init__(self, flash, line, options):
        self.flash_dir = str(pathlib.Path(flash).resolve())
        self.line = line
        self.opt = options
        self.release = options.mp_version
        self.writes = 0
        self.flash = Flash(self.flash_dir, on_write_open=self._write_opened)
        self.hw = emulated.EmulatedBoard(options.name)
        self.world = emulated_world.current()
        self.world.add_board(self.hw)
        self.devices = []
        self.device_key = None
        self.positions = [float(x) for x in options.start_mm.split(",")]
        self.raw = False
        self.ns = None
        self._intr_armed = False  # the interrupt character is live (user code is running)
        self._intr_lock = threading.Lock()
        self._main_ident = threading.main_thread().ident
        line.interrupt = self._interrupt

    # -- interrupt character ---------------------------------------------------------------
    def _interrupt(self):
        with self._intr_lock:
            if not self._intr_armed:
                return False
            signal.pthread_kill(self._main_ident, signal.SIGINT)
            return True

    def _on_sigint(self, signum, frame):
        with self._intr_lock:
            armed = self._intr_armed
            if armed:
                self._intr_armed = False
        if armed:
            raise KeyboardInterrupt

    def _arm(self, on):
        with self._intr_lock:
            self._intr_armed = on

    def _write_opened(self, path):
        self.writes += 1
        n = self.opt.unplug_after_writes
        if n and self.writes >= n:
            sys.__stderr__.write("serial_board: unplugged while opening %s for writing\n" % path)
            sys.__stderr__.flush()
            self.line.unplug()
            os._exit(3)

    # -- output ------------------------------------------------------------------------------
    def out(self, data):
        self.line.write(data if isinstance(data, bytes) else data.encode())

    def traceback_text(self, e):
        lines = ["Traceback (most recent call last):"]
        for fr in traceback.extract_tb(e.__traceback__):
            fn = fr.filename
            if fn.startswith("<") and fn != "<stdin>":
                continue  # CPython's frozen modules (runpy)
            if fn != "<stdin>":
                real = os.path.realpath(fn)
                if not real.startswith(self.flash_dir + os.sep):
                    continue  # the emulator's own frames: not on a board
                fn = real[len(self.flash_dir) + 1 :]
            lines.append('  File "%s", line %d, in %s' % (fn, fr.lineno, fr.name))
        lines.append(vm.exception_line(e))
        return "\r\n".join(lines) + "\r\n"

    # -- the VM's environment -----------------------------------------------------------------
    def new_namespace(self):
        b = dict(vars(builtins))
        b["open"] = self.flash.open
        b["__import__"] = self._import
        b["exit"] = b["quit"] = sys.exit
        self.modules = vm.modules(self)
        return {"__name__": "__main__", "__builtins__": b}

    def _import(self, name, globals=None, locals=None, fromlist=(), level=0):
        """MicroPython's import, emulated (the VM's __import__): its built-in modules, the
        u-aliases, then the flash's modules; nothing from the host."""
        if level:
            raise ImportError("can't perform relative import")
        name = vm.ALIASES.get(name, name)
        if name in self.modules:
            return self.modules[name]
        top = name.partition(".")[0]
        if top in vm.STDLIB:
            return builtins.__import__(name, globals, locals, fromlist, 0)
        base = os.path.join(self.flash_dir, *top.split("/"))
        if os.path.isfile(base + ".py") or os.path.isdir(base):
            sys.path.insert(0, self.flash_dir)
            try:
                return builtins.__import__(name, globals, locals, fromlist, 0)
            finally:
                sys.path.remove(self.flash_dir)
        raise ImportError("no module named '%s'" % name)

    # -- running code ------------------------------------------------------------------------
    def run_user(self, fn):
        """Run fn() as the VM runs code: Ctrl-C armed, resets turned into HardReset. Returns
        the exception to report (or None)."""
        self._arm(True)
        try:
            with self.hw.active():
                fn()
            return None
        except emulated.BoardReset as e:
            raise HardReset(
                "TG1WDT_SYS_RESET" if "watchdog" in str(e) else "SW_CPU_RESET"
            ) from None
        except (HardReset, SoftReboot, PowerOff):
            raise
        except SystemExit:
            raise SoftReboot() from None
        except BaseException as e:  # KeyboardInterrupt included: the VM prints it
            return e
        finally:
            self._arm(False)

    def run_main(self):
        if not os.path.isfile(os.path.join(self.flash_dir, "main.py")):
            return
        self.attach_devices()

        def go():
            os.chdir(self.flash_dir)
            sys.path.insert(0, self.flash_dir)
            try:
                runpy.run_path("main.py", run_name="__main__")
            finally:
                sys.path.remove(self.flash_dir)
                emulator_run.forget_firmware_modules()

        err = self.run_user(go)
        if err is not None:
            self.out(self.traceback_text(err))
            del err

    def attach_devices(self):
        """The hardware around the chip, wired as the flash's board.json says (host_emulator.run
        attach_models: a motor board's actuators, an IMU board's BNO055). It stays across
        resets: a leg does not move because its board rebooted."""
        try:
            cfg = json.loads(pathlib.Path(self.flash_dir, "board.json").read_text())
            kind = cfg.get("kind")
            key = (
                kind,
                json.dumps(emulator_run.board_pins(self.flash_dir, kind, cfg), sort_keys=True),
            )
        except Exception as e:  # no or broken board.json: the firmware will say so itself
            sys.__stderr__.write("serial_board: no hardware attached (%r)\n" % (e,))
            return
        if key == self.device_key:
            return
        positions = (
            [getattr(d, "x", p) for d, p in zip(self.devices, self.positions)]
            if self.devices and kind == "motor"
            else self.positions
        )
        for d in self.devices:
            if d in self.world.devices:
                self.world.devices.remove(d)
        self.hw.i2c_buses = {}
        self.devices = emulator_run.attach_models(
            self.world,
            self.hw,
            kind,
            self.flash_dir,
            cfg,
            v_max=self.opt.v_max,
            lag_ms=self.opt.lag_ms,
            start_mm=positions,
            sea=self.opt.sea,
        )
        self.device_key = key

    # -- the chip's life ---------------------------------------------------------------------
    def idle(self):
        """While the REPL waits: the world goes on, and so does the watchdog."""
        with self.hw.active():
            emulated_world.sync()
        hw = self.hw
        if hw.wdt_timeout_ms is not None:
            hw.check_watchdog(clock.now_us())
            if hw.reset_cause is not None:
                self.out(
                    "E (%d) task_wdt: Task watchdog got triggered.\r\n" % (clock.now_us() // 1000)
                )
                raise HardReset("TG1WDT_SYS_RESET")

    def getc(self):
        while True:
            c = self.line.getc(0.05)
            if c is not None:
                return c
            self.idle()

    def drop_links(self):
        umqtt_simple.close_all()
        _host_gc.collect()

    def hard_reset(self, cause):
        self.drop_links()
        self.line.flush_input()
        self.hw.hard_reset()
        self.hw.reset_cause = None
        self.raw = False
        self.flash.cwd = "/"
        self.out(
            "\r\nets Jul 29 2019 12:21:46\r\n\r\nrst:%s,boot:0x13 (SPI_FAST_FLASH_BOOT)\r\n"
            % {
                "POWERON_RESET": "0x1 (POWERON_RESET)",
                "TG1WDT_SYS_RESET": "0x8 (TG1WDT_SYS_RESET)",
            }.get(cause, "0xc (SW_CPU_RESET)")
        )
        deadline = _host_time.monotonic() + self.opt.boot_ms / 1000
        while _host_time.monotonic() < deadline:
            _host_time.sleep(0.01)
            with self.hw.active():
                emulated_world.sync()

    def soft_reset(self):
        self.drop_links()
        hw = self.hw
        wdt = (hw.wdt_timeout_ms, hw.wdt_fed_us)
        hw.hard_reset()  # pins and PWM back to reset state; the task watchdog stays
        hw.wdt_timeout_ms, hw.wdt_fed_us = wdt
        hw.reset_cause = None
        self.flash.cwd = "/"
        self.out("MPY: soft reboot\r\n")

    def start_vm(self):
        """What main.c does after a (soft) reset: fresh VM, boot.py, main.py if friendly."""
        self.ns = self.new_namespace()
        for script in ("boot.py",) + (() if self.raw else ("main.py",)):
            if script == "main.py":
                self.run_main()
            elif os.path.isfile(os.path.join(self.flash_dir, script)):
                path = os.path.join(self.flash_dir, script)
                err = self.run_user(
                    lambda: exec(compile(pathlib.Path(path).read_text(), script, "exec"), self.ns)
                )
                if err is not None:
                    self.out(self.traceback_text(err))

    def run(self):
        cause = "POWERON_RESET"
        while True:
            try:
                self.hard_reset(cause)
                self.start_vm()
                self.repl()
            except HardReset as e:
                cause = e.cause
