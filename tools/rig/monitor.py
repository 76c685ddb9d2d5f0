"""Watch what the boards print on their serial consoles, several at once.

    stewart monitor --site site/thesis-rig.json [BOARD ...]   # all by default
    stewart monitor --port /dev/ttyUSB0 [--port motor2=/dev/ttyUSB1 ...]
        [--log FILE] [--soft-reboot] [--until REGEX] [--seconds S] [--wait S]

Every line is printed as `HH:MM:SS.mmm node | text` (a partial line, such as a `>>> ` prompt,
after 0.3 s of quiet). A board that is unplugged is reported and reconnected when it comes
back. Ports are pyserial URLs or device paths (serial.serial_for_url: /dev/ttyUSB0,
/dev/serial/by-id/..., socket://host:port, rfc2217://host:port). The port is opened with DTR
and RTS released, so the ESP32's auto-reset wiring does not reset the board.

--soft-reboot sends Ctrl-C, Ctrl-D to each board once connected: main.py stops and runs
again from the start (MicroPython's soft reset), to see the boot messages. --until ends the
monitor (exit 0) when a line matches; --seconds ends it after that long (exit 0, or 1 with
--until when nothing matched, or when a board never connected). A port that cannot be opened
is reported with the reason (missing: the ports that exist; no permission: the dialout group;
busy: the program holding it); when no board has connected within --wait seconds (default
30) the monitor ends with exit 1 instead of waiting forever. Ctrl-C ends it.
"""

import argparse
import datetime
import os
import re
import sys
import threading
import time

import serial  # pyserial, pinned in requirements.txt

from tools.rig import serial_ports, site as sitemod

QUIET_S = 0.3
RETRY_S = 0.5


class Monitor:
    """One thread per port; `emit(node, text)` writes a stamped line to stdout and the log."""

    def __init__(self, ports, log=None, out=None, soft_reboot=False, until=None, baudrate=115200):
        self.ports = ports  # [(node, port)]
        self.out = out or sys.stdout
        self.log = open(log, "a", encoding="utf-8") if log else None
        self.soft_reboot = soft_reboot
        self.until = re.compile(until) if until else None
        self.baudrate = baudrate
        self.matched = threading.Event()
        self.connected = set()  # nodes whose port opened at least once
        self.problems = {}  # node -> why its port does not open (latest)
        self.stop = threading.Event()
        self._lock = threading.Lock()
        self._threads = []
        self.width = max(len(n) for n, _ in ports)

    def emit(self, node, text):
        now = datetime.datetime.now()
        line = "%s.%03d %-*s | %s" % (
            now.strftime("%H:%M:%S"),
            now.microsecond // 1000,
            self.width,
            node,
            text,
        )
        with self._lock:
            self.out.write(line + "\n")
            self.out.flush()
            if self.log is not None:
                self.log.write(line + "\n")
                self.log.flush()
        if self.until is not None and self.until.search(text):
            self.matched.set()

    def start(self):
        for node, port in self.ports:
            t = threading.Thread(
                target=self._watch, args=(node, port), daemon=True, name="monitor-%s" % node
            )
            t.start()
            self._threads.append(t)

    def close(self):
        self.stop.set()
        for t in self._threads:
            t.join(timeout=2)
        if self.log is not None:
            self.log.close()
            self.log = None

    def _open(self, port):
        s = serial.serial_for_url(port, do_not_open=True, baudrate=self.baudrate, timeout=0.1)
        s.dtr = False  # EN and IO0 both released on the ESP32's auto-reset transistors
        s.rts = False
        s.open()
        return s

    def _watch(self, node, port):
        was_connected = False
        reported_down = False
        while not self.stop.is_set():
            try:
                s = self._open(port)
            except (serial.SerialException, OSError, ValueError) as e:
                if not reported_down:  # diagnosed once per outage (it reads /proc)
                    why = _diagnose(port, e) or _reason(e)
                    self.problems[node] = why
                    self.emit(
                        node,
                        "-- %s: cannot open: %s; waiting for it" % (port, why)
                        if not was_connected
                        else "-- %s: unplugged (%s); waiting for it to come back" % (port, why),
                    )
                    reported_down = True
                self.stop.wait(RETRY_S)
                continue
            self.emit(node, "-- %s: %s" % (port, "back" if was_connected else "connected"))
            was_connected, reported_down = True, False
            self.connected.add(node)
            self.problems.pop(node, None)
            if self.soft_reboot:
                try:
                    s.write(b"\x03\x03\x04")
                except (serial.SerialException, OSError):
                    pass
            reason = self._read(node, s)
            try:
                s.close()
            except (serial.SerialException, OSError):
                pass
            if reason is not None and not self.stop.is_set():
                self.emit(
                    node, "-- %s: unplugged (%s); waiting for it to come back" % (port, reason)
                )
                reported_down = True

    def _read(self, node, s):
        buf = b""
        last = time.monotonic()
        while not self.stop.is_set():
            try:
                data = s.read(4096)
            except (serial.SerialException, OSError) as e:
                if buf:
                    self._line(node, buf)
                return _reason(e)
            now = time.monotonic()
            if data:
                buf += data
                last = now
                *lines, buf = buf.split(b"\n")
                for ln in lines:
                    self._line(node, ln)
            elif buf and now - last >= QUIET_S:
                self._line(node, buf)
                buf = b""
        return None

    def _line(self, node, raw):
        text = raw.decode("utf-8", "replace").replace("\r", "").replace("\x04", "")
        if text.strip():
            self.emit(node, text.rstrip())


def _diagnose(port, e):
    try:
        return serial_ports.diagnose(port, e)
    except OSError:
        return None


def _reason(e):
    text = str(e) or type(e).__name__
    return text.splitlines()[0]


def ports_from_args(args):
    ports = []
    if args.site:
        s = sitemod.load(args.site, args.secrets)
        for b in s.select(args.boards):
            ports.append((b.node, b.port))
    for p in args.port or []:
        m = re.match(r"^([A-Za-z0-9_-]+)=(.+)$", p)
        if m:
            ports.append((m.group(1), m.group(2)))
        else:
            ports.append((p.split("://", 1)[1] if "://" in p else p.rsplit("/", 1)[-1], p))
    return ports


def main(argv=None):
    ap = argparse.ArgumentParser(prog="stewart monitor", description=__doc__.splitlines()[0])
    ap.add_argument("boards", nargs="*", help="node names of the site (default: all)")
    ap.add_argument(
        "--site",
        default=os.environ.get("STEWART_SITE"),
        help="site file: the boards' names and ports (default: $STEWART_SITE)",
    )
    ap.add_argument("--secrets", help="(not needed; accepted for symmetry with deploy)")
    ap.add_argument("--port", action="append", help="[NAME=]PORT, repeatable")
    ap.add_argument("--log", help="append every line to this file too")
    ap.add_argument(
        "--soft-reboot",
        action="store_true",
        help="Ctrl-C, Ctrl-D once connected: main.py starts again",
    )
    ap.add_argument("--until", help="end (exit 0) when a line matches this regular expression")
    ap.add_argument("--seconds", type=float, help="end after this many seconds")
    ap.add_argument(
        "--wait",
        type=float,
        default=30.0,
        help="end (exit 1) if no board has connected after this many seconds "
        "(default 30; 0: wait for ever)",
    )
    ap.add_argument("--baud", type=int, default=115200, help="(default 115200)")
    args = ap.parse_args(argv)
    if not args.site and not args.port:
        ap.error("name the boards with --site (or $STEWART_SITE) or --port")
    try:
        ports = ports_from_args(args)
    except ValueError as e:
        print("monitor: %s" % e, file=sys.stderr)
        return 2
    if not ports:
        print("monitor: no boards", file=sys.stderr)
        return 2
    m = Monitor(
        ports, log=args.log, soft_reboot=args.soft_reboot, until=args.until, baudrate=args.baud
    )
    m.start()
    start = time.monotonic()
    deadline = start + args.seconds if args.seconds else None
    gave_up = False
    try:
        while not m.matched.is_set():
            now = time.monotonic()
            if deadline is not None and now >= deadline:
                break
            if args.wait and not m.connected and now - start >= args.wait:
                gave_up = True
                break
            m.matched.wait(0.1)
    except KeyboardInterrupt:
        pass
    finally:
        m.close()
    never = [(n, p) for n, p in ports if n not in m.connected]
    for node, port in never:
        print(
            "monitor: %s never connected on %s: %s"
            % (node, port, m.problems.get(node, "nothing answered")),
            file=sys.stderr,
        )
    if gave_up:
        print("monitor: no board connected within %g s (--wait)" % args.wait, file=sys.stderr)
        return 1
    if m.until is not None:
        return 0 if m.matched.is_set() else 1
    return 1 if never else 0


if __name__ == "__main__":
    from tools.rig.cli import exit_cleanly

    exit_cleanly(main)
