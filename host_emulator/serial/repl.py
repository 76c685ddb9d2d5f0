"""MicroPython's REPL as it is seen on the line: the friendly REPL (`>>> `, one-line statements,
Ctrl-A raw, Ctrl-B back, Ctrl-C, Ctrl-D soft reboot), the raw REPL (code + Ctrl-D -> `OK`,
stdout, `\\x04`, traceback, `\\x04`, `>`) and raw-paste mode (`\\x05A\\x01` -> `R\\x01`, window
flow control), enough for the real mpremote. A mixin of the serial board (serial/board.py),
which runs the code, writes to the line and reads from it."""

import struct

from host_emulator.serial import vm
from host_emulator.serial.resets import SoftReboot

BANNER = (
    "MicroPython v%s on 2024-11-29; Generic ESP32 module with ESP32\r\n"
    'Type "help()" for more information.\r\n'
)
RAW_BANNER = b"raw REPL; CTRL-B to exit\r\n"
PASTE_WINDOW = 256


class Repl:
    """The REPL's protocol over the board's `getc()`, `out()` and `run_user()`."""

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

    # -- executing what came in ------------------------------------------------------------
    def exec_code(self, src):
        """Raw REPL execution: stdout, \\x04, error text, \\x04."""
        try:
            code = compile(src, "<stdin>", "exec")
        except (SyntaxError, ValueError) as e:
            self.out(
                b"\x04"
                + (
                    'Traceback (most recent call last):\r\n  File "<stdin>", '
                    "line %s\r\n%s\r\n" % (getattr(e, "lineno", 1) or 1, vm.exception_line(e))
                ).encode()
                + b"\x04"
            )
            return
        err = self.run_user(lambda: exec(code, self.ns))
        self.out(
            b"\x04" + (self.traceback_text(err).encode() if err is not None else b"") + b"\x04"
        )

    def exec_line(self, src):
        try:
            code = compile(src, "<stdin>", "single")
        except SyntaxError as e:
            self.out(
                'Traceback (most recent call last):\r\n  File "<stdin>", line 1\r\n%s\r\n'
                % vm.exception_line(e)
            )
            return
        err = self.run_user(lambda: exec(code, self.ns))
        if err is not None:
            self.out(self.traceback_text(err))
