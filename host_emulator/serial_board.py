"""An emulated ESP32 with MicroPython on a serial line: what `mpremote` and `monitor` talk to.

    python -m host_emulator.serial_board --flash DIR [--port-file F] [--tcp-port N]
                                         [--start-mm 0,0] [--mp-version 1.24.1] ...

The board's flash is the directory DIR (empty: a board with only MicroPython on it). Its
serial line is a TCP server on 127.0.0.1, reached with the pyserial URL
`socket://127.0.0.1:PORT` (written to --port-file once it listens), one client at a time (a
second one is closed at once, as an exclusively opened tty refuses a second program). It
speaks what MicroPython's REPL speaks on an ESP32's UART, enough for the real `mpremote`:

- friendly REPL (`>>> `, one-line statements), Ctrl-A raw REPL, Ctrl-B back, Ctrl-C,
  Ctrl-D soft reboot (`MPY: soft reboot`; main.py runs again in the friendly REPL only);
- raw REPL (`raw REPL; CTRL-B to exit`, code + Ctrl-D -> `OK`, stdout, `\\x04`, traceback,
  `\\x04`, `>`) and raw-paste mode (`\\x05A\\x01` -> `R\\x01`, window flow control);
- code runs in CPython in a namespace shaped like MicroPython's: `os` (ilistdir, stat
  tuples, listdir, mkdir, remove, rename, rmdir, getcwd, chdir, uname, statvfs) and `open`
  rooted in the flash directory (no path leaves it), `sys`, `machine` (reset, soft_reset,
  WDT with the ESP32's reconfigure semantics), `time`, `gc`, hashlib, binascii, ...;
  errors print as MicroPython prints them (`OSError: [Errno 2] ENOENT`);
- power-on and `machine.reset()` (mpremote `reset`) boot `main.py` from the flash with the
  emulator's machine/network/umqtt modules and the actuator models (the same emulated
  hardware as host_emulator.run), real time; its console output goes out on the line;
  Ctrl-C on the line interrupts it (KeyboardInterrupt), as the UART's interrupt character
  does on the board, so mpremote can take over;
- the watchdog survives a soft reboot as on the ESP32 (esp_task_wdt is never removed): a
  firmware that armed `machine.WDT` resets the board in the REPL once it is not fed;
- a hard reset drops the UART input, closes the board's MQTT connections without DISCONNECT
  (the broker sends their wills), prints a ROM boot line and waits `--boot-ms` before
  main.py, as the ESP32's boot loader does.

Fault injection for tests: `--unplug-after-writes N` pulls the plug (the process dies at once,
the line closes, what is on the flash stays) when the N-th file is opened for writing.

The firmware runs in the main thread; the line is served by one I/O thread.
"""

import argparse
import builtins
import errno
import gc as _host_gc
import json
import os
import pathlib
import posixpath
import runpy
import select
import signal
import socket
import struct
import subprocess
import sys
import threading
import time as _host_time
import traceback
import types

from host_emulator import board as emulated
from host_emulator import clock, mptime, network, runtime
from host_emulator import world as emulated_world
from host_emulator import machine as emulated_machine
from host_emulator import run as emulator_run
from host_emulator.umqtt import simple as umqtt_simple

BANNER = ("MicroPython v%s on 2024-11-29; Generic ESP32 module with ESP32\r\n"
          "Type \"help()\" for more information.\r\n")
RAW_BANNER = b"raw REPL; CTRL-B to exit\r\n"
PASTE_WINDOW = 256
FLASH_BYTES = 2 * 1024 * 1024 - 4096 * 4  # a 4 MB module's default vfs partition, about
BLOCK = 4096
STDLIB = frozenset(("json", "struct", "math", "cmath", "select", "errno", "binascii",
                    "hashlib", "io", "re", "random", "array", "collections", "heapq",
                    "micropython", "network", "umqtt", "socket", "asyncio", "_thread"))
ALIASES = {"ujson": "json", "ustruct": "struct", "uerrno": "errno", "ubinascii": "binascii",
           "uhashlib": "hashlib", "uio": "io", "uselect": "select", "ure": "re",
           "urandom": "random", "ucollections": "collections", "uasyncio": "asyncio"}


class HardReset(BaseException):
    """The chip resets: ROM boot, main.py. `cause` is the ESP32's reset reason text."""

    def __init__(self, cause="SW_CPU_RESET"):
        super().__init__(cause)
        self.cause = cause


class SoftReboot(BaseException):
    """Ctrl-D / machine.soft_reset(): the VM restarts, the hardware (and WDT) stay."""


class PowerOff(BaseException):
    """SIGTERM: the emulator process ends (drives off)."""


def _power_off(signum, frame):
    raise PowerOff()


# --- the serial line -----------------------------------------------------------------------

class Line:
    """The UART seen from the host: a TCP server; bytes in go to `inbox` (or, for Ctrl-C while
    the interrupt character is armed, to `interrupt()`), bytes out go to the client if one is
    connected and are lost otherwise (as on a UART nobody listens to)."""

    def __init__(self, host="127.0.0.1", port=0):
        self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.server.bind((host, port))
        self.server.listen(4)
        self.host, self.port = self.server.getsockname()[:2]
        self.url = "socket://%s:%d" % (self.host, self.port)
        self.client = None
        self._broken = None  # the client whose write failed, until the I/O thread drops it
        self._out = threading.Lock()
        self._cond = threading.Condition()
        self._inbox = bytearray()
        self.interrupt = None  # callable() -> True if the byte was taken as an interrupt
        self.closed = False
        self._thread = threading.Thread(target=self._serve, name="uart", daemon=True)

    def start(self):
        self._thread.start()

    def _serve(self):
        while not self.closed:
            try:
                self._serve_forever()
            except (OSError, ValueError):
                # A client socket went bad under select()/recv(): drop it and go on serving,
                # as a UART keeps answering whatever a host did to its end of the cable.
                if self.client is not None:
                    self._drop(self.client)

    def _serve_forever(self):
        """The I/O thread: the only one that closes a client socket (closing a socket that
        another thread is in select() on leaves that select() with a dead descriptor)."""
        while not self.closed:
            socks = [self.server] + ([self.client] if self.client is not None else [])
            ready, _, _ = select.select(socks, [], [], 0.5)
            # The client first: a program that closed the port just before the next one
            # opened it must be gone before the newcomer is judged.
            for s in sorted(ready, key=lambda x: x is self.server):
                if s is self.server:
                    conn, _ = self.server.accept()
                    if self.client is not None and self._gone(self.client):
                        self._drop(self.client)
                    if self.client is not None:
                        conn.close()  # in use by another program
                        continue
                    conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                    conn.settimeout(2.0)
                    with self._out:
                        self.client = conn
                        self._broken = None
                else:
                    try:
                        data = s.recv(4096)
                        # ACK at once: pyserial's socket:// does not set TCP_NODELAY, so
                        # its small writes would wait out our delayed ACKs (~40 ms each).
                        s.setsockopt(socket.IPPROTO_TCP, getattr(socket, "TCP_QUICKACK", 12), 1)
                    except OSError:
                        data = b""
                    if not data:
                        self._drop(s)
                        continue
                    self._received(data)

    def _received(self, data):
        keep = bytearray()
        for b in data:
            if b == 3 and self.interrupt is not None and self.interrupt():
                continue
            keep.append(b)
        if keep:
            with self._cond:
                self._inbox += keep
                del self._inbox[:-65536]  # the UART ring buffer is finite
                self._cond.notify_all()

    @staticmethod
    def _gone(s):
        try:
            r, _, _ = select.select([s], [], [], 0)
            return bool(r) and s.recv(1, socket.MSG_PEEK) == b""
        except OSError:
            return True

    def _drop(self, s):
        with self._out:
            if self.client is s:
                self.client = None
        try:
            s.close()
        except OSError:
            pass

    def write(self, data):
        """Bytes out (any thread). A host that has gone makes the write fail: the socket is
        shut down, which wakes the I/O thread's select(), and that thread closes it."""
        with self._out:
            c = self.client
            if c is None or c is self._broken:
                return
            try:
                c.sendall(data)
            except OSError:
                self._broken = c
                try:
                    c.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass

    def getc(self, timeout):
        """One byte from the host (int), or None after `timeout` seconds."""
        with self._cond:
            if not self._inbox:
                self._cond.wait(timeout)
            if not self._inbox:
                return None
            b = self._inbox[0]
            del self._inbox[0]
            return b

    def flush_input(self):
        with self._cond:
            self._inbox.clear()

    def unplug(self):
        """The cable is pulled: the client sees its connection close, nobody can connect."""
        self.closed = True
        with self._out:
            c, self.client = self.client, None
        for s in (c, self.server):
            if s is not None:
                try:
                    s.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass
                s.close()


class Console:
    """sys.stdout of the board: MicroPython's cooked output (\\n -> \\r\\n) onto the line."""

    encoding = "utf-8"
    errors = "replace"

    def __init__(self, line):
        self.line = line
        self.buffer = self  # sys.stdout.buffer.write(bytes), as on MicroPython

    def write(self, s):
        if isinstance(s, str):
            data = s.encode("utf-8", "replace")
        else:
            data = bytes(s)
        self.line.write(data.replace(b"\r\n", b"\n").replace(b"\n", b"\r\n"))
        return len(s)

    def flush(self):
        pass

    def isatty(self):
        return False


# --- the flash filesystem, as MicroPython's os sees it --------------------------------------

class Flash:
    """The board's filesystem rooted in a host directory. Paths are MicroPython paths ('/' is
    the flash root, relative to the board's cwd); no path resolves outside the root."""

    S_IFDIR = 0x4000
    S_IFREG = 0x8000

    def __init__(self, root, on_write_open=None):
        self.root = os.path.realpath(root)
        self.cwd = "/"
        self.on_write_open = on_write_open

    def board_path(self, path):
        if isinstance(path, bytes):
            path = path.decode()
        if not isinstance(path, str):
            raise TypeError("can't convert %s to str" % type(path).__name__)
        p = posixpath.normpath(posixpath.join(self.cwd, path)) if path else self.cwd
        return posixpath.normpath("/" + p.lstrip("/"))  # "/.." is "/": nothing above the root

    def host(self, path):
        rel = self.board_path(path).lstrip("/")
        real = os.path.join(self.root, rel) if rel else self.root
        parts = rel.split("/") if rel else []
        cur = self.root
        for part in parts:  # no symlinks on a board's flash: never follow one out
            cur = os.path.join(cur, part)
            if os.path.islink(cur):
                raise OSError(errno.ENOENT, "ENOENT")
        return real

    @staticmethod
    def _oserror(e):
        code = e.errno if isinstance(e, OSError) and e.errno else errno.EIO
        return OSError(code, errno.errorcode.get(code, str(code)))

    def open(self, path, mode="r", *args, **kwargs):
        real = self.host(path)
        if any(c in mode for c in "wax+") and self.on_write_open is not None:
            self.on_write_open(self.board_path(path))
        try:
            return builtins.open(real, mode, *args, **kwargs)
        except OSError as e:
            raise self._oserror(e) from None

    def stat_tuple(self, path):
        try:
            st = os.stat(self.host(path))
        except OSError as e:
            raise self._oserror(e) from None
        is_dir = os.path.isdir(self.host(path))
        mode = self.S_IFDIR if is_dir else self.S_IFREG
        size = 0 if is_dir else st.st_size
        t = int(st.st_mtime)
        return (mode, 0, 0, 0, 0, 0, size, t, t, t)

    def used_bytes(self):
        n = 0
        for dirpath, dirnames, filenames in os.walk(self.root):
            n += BLOCK * len(dirnames)
            for f in filenames:
                n += (os.path.getsize(os.path.join(dirpath, f)) + BLOCK - 1) // BLOCK * BLOCK
        return n

    def module(self, release):
        """A MicroPython-shaped `os` module over this flash."""
        fs = self
        m = types.ModuleType("os")
        m.sep = "/"

        def wrap(fn):
            def f(*a):
                try:
                    return fn(*a)
                except OSError as e:
                    raise fs._oserror(e) from None
            f.__name__ = fn.__name__
            return f

        def ilistdir(path=""):
            real = fs.host(path)
            if not os.path.isdir(real):
                raise OSError(errno.ENOENT if not os.path.exists(real) else errno.ENOTDIR,
                              "ENOENT")
            out = []
            for name in sorted(os.listdir(real)):
                p = os.path.join(real, name)
                if os.path.islink(p):
                    continue
                if os.path.isdir(p):
                    out.append((name, fs.S_IFDIR, 0, 0))
                else:
                    out.append((name, fs.S_IFREG, 0, os.path.getsize(p)))
            return iter(out)

        def listdir(path=""):
            return [t[0] for t in ilistdir(path)]

        def mkdir(path):
            os.mkdir(fs.host(path))

        def remove(path):
            real = fs.host(path)
            if os.path.isdir(real):
                raise OSError(errno.EISDIR, "EISDIR")
            os.remove(real)

        def rmdir(path):
            real = fs.host(path)
            if fs.board_path(path) == "/":
                raise OSError(errno.EINVAL, "EINVAL")
            os.rmdir(real)

        def rename(old, new):
            os.rename(fs.host(old), fs.host(new))

        def getcwd():
            return fs.cwd

        def chdir(path):
            real = fs.host(path)
            if not os.path.isdir(real):
                raise OSError(errno.ENOENT, "ENOENT")
            fs.cwd = fs.board_path(path)

        def stat(path):
            return fs.stat_tuple(path)

        def statvfs(path):
            fs.stat_tuple(path)
            blocks = FLASH_BYTES // BLOCK
            free = max(0, blocks - fs.used_bytes() // BLOCK)
            return (BLOCK, BLOCK, blocks, free, free, 0, 0, 0, 0, 255)

        class uname_result(tuple):
            sysname = property(lambda s: s[0])
            nodename = property(lambda s: s[1])
            release = property(lambda s: s[2])
            version = property(lambda s: s[3])
            machine = property(lambda s: s[4])

        def uname():
            return uname_result(("esp32", "esp32", release, "v%s on 2024-11-29" % release,
                                 "Generic ESP32 module with ESP32"))

        for fn in (ilistdir, listdir, mkdir, remove, rmdir, rename, getcwd, chdir, stat,
                   statvfs):
            setattr(m, fn.__name__, wrap(fn))
        m.uname = uname
        m.sync = lambda: None
        m.urandom = os.urandom
        return m


# --- the board -------------------------------------------------------------------------------

class SerialBoard:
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
                fn = real[len(self.flash_dir) + 1:]
            lines.append('  File "%s", line %d, in %s' % (fn, fr.lineno, fr.name))
        lines.append(exception_line(e))
        return "\r\n".join(lines) + "\r\n"

    # -- the VM's environment -----------------------------------------------------------------
    def new_namespace(self):
        b = dict(vars(builtins))
        b["open"] = self.flash.open
        b["__import__"] = self._import
        b["exit"] = b["quit"] = sys.exit
        self.modules = self._repl_modules()
        return {"__name__": "__main__", "__builtins__": b}

    def _repl_modules(self):
        osm = self.flash.module(self.release)
        sysm = types.ModuleType("sys")
        major, minor, micro = (int(x) for x in (self.release.split(".") + ["0", "0"])[:3])
        sysm.implementation = types.SimpleNamespace(
            name="micropython", version=(major, minor, micro, ""),
            _machine="Generic ESP32 module with ESP32", _mpy=0x0A06 if minor < 23 else 0x0B06)
        sysm.version = "3.4.0; MicroPython v%s on 2024-11-29" % self.release
        sysm.version_info = (3, 4, 0)
        sysm.platform = "esp32"
        sysm.byteorder = "little"
        sysm.maxsize = 2 ** 31 - 1
        sysm.path = ["", ".frozen", "/lib"]
        sysm.argv = []
        sysm.modules = {}
        sysm.stdout = sys.stdout
        sysm.stderr = sys.stdout
        sysm.stdin = None
        sysm.exit = sys.exit
        sysm.print_exception = lambda e, f=None: self.out(self.traceback_text(e))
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
        mods = {"os": osm, "sys": sysm, "time": timem, "gc": gcm, "machine": self._machine(),
                "vfs": vfsm}
        for alias, name in (("uos", "os"), ("usys", "sys"), ("utime", "time")):
            mods[alias] = mods[name]
        return mods

    def _machine(self):
        board = self
        m = types.ModuleType("machine")
        for name in ("Pin", "PWM", "I2C", "SoftI2C", "unique_id", "freq", "disable_irq",
                     "enable_irq", "idle"):
            setattr(m, name, getattr(emulated_machine, name))

        class WDT:
            """ESP32: a new WDT() reconfigures the one task watchdog (its timeout too)."""

            def __init__(self, id=0, timeout=5000):
                if id != 0:
                    raise ValueError("")
                if timeout <= 0:
                    raise ValueError("WDT timeout too short")
                board.hw.wdt_timeout_ms = max(int(timeout), 1000)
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

    def _import(self, name, globals=None, locals=None, fromlist=(), level=0):
        if level:
            raise ImportError("can't perform relative import")
        name = ALIASES.get(name, name)
        if name in self.modules:
            return self.modules[name]
        top = name.partition(".")[0]
        if top in STDLIB:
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
            raise HardReset("TG1WDT_SYS_RESET" if "watchdog" in str(e) else "SW_CPU_RESET")
        except (HardReset, SoftReboot, PowerOff):
            raise
        except SystemExit:
            raise SoftReboot()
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
            key = (kind, json.dumps(emulator_run.board_pins(self.flash_dir, kind, cfg),
                                    sort_keys=True))
        except Exception as e:  # no or broken board.json: the firmware will say so itself
            sys.__stderr__.write("serial_board: no hardware attached (%r)\n" % (e,))
            return
        if key == self.device_key:
            return
        positions = [getattr(d, "x", p) for d, p in zip(self.devices, self.positions)] \
            if self.devices and kind == "motor" else self.positions
        for d in self.devices:
            if d in self.world.devices:
                self.world.devices.remove(d)
        self.hw.i2c_buses = {}
        self.devices = emulator_run.attach_models(
            self.world, self.hw, kind, self.flash_dir, cfg, v_max=self.opt.v_max,
            lag_ms=self.opt.lag_ms, start_mm=positions, sea=self.opt.sea)
        self.device_key = key

    def exec_code(self, src):
        """Raw REPL execution: stdout, \\x04, error text, \\x04."""
        try:
            code = compile(src, "<stdin>", "exec")
        except (SyntaxError, ValueError) as e:
            self.out(b"\x04" + ("Traceback (most recent call last):\r\n  File \"<stdin>\", "
                                "line %s\r\n%s\r\n" % (getattr(e, "lineno", 1) or 1,
                                                       exception_line(e))).encode() + b"\x04")
            return
        err = self.run_user(lambda: exec(code, self.ns))
        self.out(b"\x04" + (self.traceback_text(err).encode() if err is not None else b"")
                 + b"\x04")

    def exec_line(self, src):
        try:
            code = compile(src, "<stdin>", "single")
        except SyntaxError as e:
            self.out("Traceback (most recent call last):\r\n  File \"<stdin>\", line 1\r\n%s\r\n"
                     % exception_line(e))
            return
        err = self.run_user(lambda: exec(code, self.ns))
        if err is not None:
            self.out(self.traceback_text(err))

    # -- the chip's life ---------------------------------------------------------------------
    def idle(self):
        """While the REPL waits: the world goes on, and so does the watchdog."""
        with self.hw.active():
            emulated_world.sync()
        hw = self.hw
        if hw.wdt_timeout_ms is not None:
            hw.check_watchdog(clock.now_us())
            if hw.reset_cause is not None:
                self.out("E (%d) task_wdt: Task watchdog got triggered.\r\n"
                         % (clock.now_us() // 1000))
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
        self.out("\r\nets Jul 29 2019 12:21:46\r\n\r\nrst:%s,boot:0x13 (SPI_FAST_FLASH_BOOT)\r\n"
                 % {"POWERON_RESET": "0x1 (POWERON_RESET)",
                    "TG1WDT_SYS_RESET": "0x8 (TG1WDT_SYS_RESET)"}.get(cause,
                                                                      "0xc (SW_CPU_RESET)"))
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
                err = self.run_user(lambda: exec(compile(pathlib.Path(path).read_text(),
                                                         script, "exec"), self.ns))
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

    def repl(self):
        while True:
            try:
                if self.raw:
                    self.raw_repl()
                else:
                    self.friendly_repl()
            except SoftReboot:
                self.soft_reset()
                if self.raw:
                    self.start_vm()
                    self.out(RAW_BANNER)
                    self._raw_entered = True
                else:
                    self.start_vm()
            except KeyboardInterrupt:
                pass  # a Ctrl-C that arrived as code ended: nothing left to interrupt

    def friendly_repl(self):
        self.out(BANNER % self.release)
        self.out(">>> ")
        buf = bytearray()
        more = []
        while True:
            c = self.getc()
            if c == 0x01:
                self.out(b"\r\n" + RAW_BANNER)
                self.raw = True
                self._raw_entered = True
                return
            if c == 0x02:
                self.out(b"\r\n")
                return
            if c == 0x03:
                buf.clear()
                more = []
                self.out(b"\r\n>>> ")
            elif c == 0x04:
                if not buf and not more:
                    self.out(b"\r\n")
                    raise SoftReboot()
            elif c in (0x08, 0x7F):
                if buf:
                    del buf[-1]
                    self.out(b"\x08 \x08")
            elif c == 0x0D:
                self.out(b"\r\n")
                text = buf.decode("utf-8", "replace")
                buf.clear()
                if more or text.rstrip().endswith(":"):
                    more.append(text)
                    if text.strip():
                        self.out(b"... ")
                        continue
                    text = "\n".join(more) + "\n"
                    more = []
                if text.strip():
                    self.exec_line(text)
                self.out(b">>> ")
            elif c == 0x0A:
                pass
            elif c >= 0x20 or c == 0x09:
                buf.append(c)
                self.out(bytes([c]))

    def raw_repl(self):
        if not getattr(self, "_raw_entered", False):
            self.out(RAW_BANNER)
        self._raw_entered = False
        while True:
            self.out(b">")
            buf = bytearray()
            while True:
                c = self.getc()
                if c == 0x01:
                    if len(buf) == 2 and buf[0] == 0x05:
                        self.raw_paste(buf[1])
                    else:
                        self.out(RAW_BANNER)
                    break
                if c == 0x02:
                    self.out(b"\r\n")
                    self.raw = False
                    return
                if c == 0x03:
                    buf.clear()
                    continue
                if c == 0x04:
                    self.out(b"OK")
                    if not buf:
                        self.out(b"\r\n")
                        raise SoftReboot()
                    self.exec_code(bytes(buf).decode("utf-8", "replace"))
                    break
                buf.append(c)

    def raw_paste(self, mode):
        if mode != ord("A"):
            self.out(b"R\x00")
            return
        self.out(b"R\x01" + struct.pack("<H", PASTE_WINDOW))
        data = bytearray()
        remain = PASTE_WINDOW
        while True:
            c = self.getc()
            if c == 0x04:
                self.out(b"\x04")
                break
            data.append(c)
            remain -= 1
            if remain == 0:
                remain = PASTE_WINDOW
                self.out(b"\x01")
        self.exec_code(bytes(data).decode("utf-8", "replace"))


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


class SerialBoardProcess:
    """`python -m host_emulator.serial_board` as a subprocess, for tests and trials: a board on
    the bench. `unplug()` kills it (cable and power gone; the flash stays), `plug()` starts it
    again on the same flash and the same TCP port, so the same URL reaches it."""

    def __init__(self, flash, name="board", extra_args=(), python=None):
        self.flash = pathlib.Path(flash)
        self.name = name
        self.extra_args = list(extra_args)
        self.python = python or sys.executable
        self.tcp_port = 0
        self.url = None
        self.proc = None
        self.port_file = self.flash.parent / (self.flash.name + ".port")
        self.log_path = self.flash.parent / (self.flash.name + ".log")

    def plug(self, extra_args=None, timeout=15.0):
        if extra_args is not None:
            self.extra_args = list(extra_args)
        self.port_file.unlink(missing_ok=True)
        repo = str(pathlib.Path(__file__).resolve().parent.parent)
        env = dict(os.environ)
        env["PYTHONPATH"] = repo + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH")
                                    else "")
        args = [self.python, "-m", "host_emulator.serial_board", "--flash", str(self.flash),
                "--port-file", str(self.port_file), "--tcp-port", str(self.tcp_port),
                "--name", self.name] + self.extra_args
        log = open(self.log_path, "ab")
        try:
            self.proc = subprocess.Popen(args, cwd=repo, env=env, stdin=subprocess.DEVNULL,
                                         stdout=log, stderr=subprocess.STDOUT)
        finally:
            log.close()
        deadline = _host_time.monotonic() + timeout
        while not self.port_file.exists():
            if self.proc.poll() is not None or _host_time.monotonic() > deadline:
                raise RuntimeError("serial board %s did not start:\n%s" % (self.name, self.log()))
            _host_time.sleep(0.02)
        self.url = self.port_file.read_text().strip()
        self.tcp_port = int(self.url.rsplit(":", 1)[1])
        return self.url

    start = plug

    def alive(self):
        return self.proc is not None and self.proc.poll() is None

    def unplug(self):
        if self.alive():
            self.proc.kill()
        if self.proc is not None:
            self.proc.wait(timeout=10)

    def stop(self, timeout=5.0):
        if self.alive():
            self.proc.terminate()
            try:
                self.proc.wait(timeout=timeout)
            except Exception:
                self.proc.kill()
                self.proc.wait(timeout=10)

    def wait_exit(self, timeout):
        return self.proc.wait(timeout=timeout)

    def log(self):
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flash", required=True, help="the board's flash (a directory; made if missing)")
    ap.add_argument("--port-file", help="write the pyserial URL here once listening")
    ap.add_argument("--tcp-port", type=int, default=0, help="TCP port on 127.0.0.1 (0: a free one)")
    ap.add_argument("--name", default="esp32", help="the board's name in emulator messages")
    ap.add_argument("--mp-version", default="1.24.1", help="MicroPython release it reports")
    ap.add_argument("--boot-ms", type=int, default=700, help="ROM boot time before main.py")
    ap.add_argument("--start-mm", default="0,0", help="actuator positions at power-up, mm")
    ap.add_argument("--v-max", type=float, default=112.0, help="actuator speed at 90 %% duty")
    ap.add_argument("--lag-ms", type=float, default=30.0, help="actuator speed lag")
    ap.add_argument("--sea", default="sine", choices=["sine", "irregular", "still"],
                    help="IMU board: the boat's motion")
    ap.add_argument("--wifi-ssid", help="the emulated access point's SSID (default: any)")
    ap.add_argument("--wifi-password", help="its key (default: any)")
    ap.add_argument("--unplug-after-writes", type=int, default=0,
                    help="tests: pull the plug when the N-th file is opened for writing")
    args = ap.parse_args(argv)

    flash = pathlib.Path(args.flash)
    flash.mkdir(parents=True, exist_ok=True)
    runtime.install(clock.RealClock())
    if args.wifi_ssid is not None:
        network.environment.ssid = args.wifi_ssid
    if args.wifi_password is not None:
        network.environment.password = args.wifi_password

    line = Line(port=args.tcp_port)
    b = SerialBoard(flash, line, args)
    signal.signal(signal.SIGINT, b._on_sigint)
    signal.signal(signal.SIGTERM, _power_off)
    sys.stdout = Console(line)
    line.start()
    if args.port_file:
        tmp = args.port_file + ".tmp"
        with open(tmp, "w") as f:
            f.write(line.url + "\n")
        os.replace(tmp, args.port_file)
    sys.__stderr__.write("serial_board: %s on %s, flash %s\n" % (args.name, line.url, flash))
    sys.__stderr__.flush()
    try:
        b.run()
    except PowerOff:
        return 0
    finally:
        try:
            with b.hw.active():
                b.hw.hard_reset()  # power off: drives off
        except Exception:
            pass
        b.drop_links()
        line.unplug()


if __name__ == "__main__":
    sys.exit(main())
