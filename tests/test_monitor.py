"""tools/rig/monitor.py: several consoles at once, stamped lines prefixed with the node's name,
a log file, reconnection when a board is unplugged and comes back. The boards here are TCP
servers reached with pyserial's socket:// URLs (the end-to-end run against the emulated
ESP32 is in test_deploy.py)."""

import queue
import re
import socket
import threading

from tools.rig import monitor

TIMEOUT = 10.0  # guards only
LINE = re.compile(r"^\d\d:\d\d:\d\d\.\d{3} (\S+) +\| (.*)$")


class FakeBoard:
    """A serial line that a board prints on: a TCP server; the test takes each connection
    (`connection()`), writes to it, closes it (the cable is pulled). The board speaks only
    once the monitor says it is connected: pyserial drops what arrived before its open()
    returned (it resets the input buffer), as a UART drops what nobody listened to."""

    def __init__(self):
        self.server = socket.socket()
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.server.bind(("127.0.0.1", 0))
        self.server.listen(4)
        self.url = "socket://127.0.0.1:%d" % self.server.getsockname()[1]
        self.conns = queue.Queue()
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self):
        while True:
            try:
                conn, _ = self.server.accept()
            except OSError:
                return
            self.conns.put(conn)

    def connection(self):
        return self.conns.get(timeout=TIMEOUT)

    def close(self):
        self.server.close()


class Out:
    def __init__(self):
        self.lines = []
        self.cond = threading.Condition()

    def write(self, s):
        with self.cond:
            self.lines += [ln for ln in s.split("\n") if ln]
            self.cond.notify_all()

    def flush(self):
        pass

    def wait_for(self, pred, what):
        with self.cond:
            assert self.cond.wait_for(lambda: pred(self.lines), TIMEOUT), (what, self.lines)


def parsed(lines):
    out = []
    for ln in lines:
        m = LINE.match(ln)
        assert m, ln
        out.append((m.group(1), m.group(2)))
    return out


def connected(url, n=1):
    return lambda ls: (
        sum(ln.endswith("| -- %s: %s" % (url, "connected" if n == 1 else "back")) for ln in ls) >= 1
    )


def test_lines_are_stamped_prefixed_logged_and_a_board_that_comes_back_is_followed(tmp_path):
    b = FakeBoard()
    out = Out()
    log = tmp_path / "mon.log"
    m = monitor.Monitor([("motor1", b.url)], log=str(log), out=out)
    m.start()
    try:
        c = b.connection()
        out.wait_for(connected(b.url), "connected")
        c.sendall(b"boot\r\n1234 link mqtt: con")
        c.sendall(b"nected\r\n")
        out.wait_for(lambda ls: "mqtt: connected" in ls[-1], "the second line")
        c.close()  # unplugged
        c = b.connection()  # and back
        out.wait_for(connected(b.url, 2), "back")
        c.sendall(b"MPY: soft reboot\r\n>>> ")  # the prompt has no newline
        out.wait_for(lambda ls: ls[-1].endswith("| >>>"), "the prompt after reconnecting")
        c.close()
    finally:
        m.close()
        b.close()
    got = parsed(out.lines)
    texts = [t for _, t in got]
    assert {n for n, _ in got} == {"motor1"}
    assert texts[0] == "-- %s: connected" % b.url
    assert texts[1:3] == ["boot", "1234 link mqtt: connected"]
    assert texts[3].startswith("-- %s: unplugged" % b.url)
    assert texts[4] == "-- %s: back" % b.url
    assert texts[5:7] == ["MPY: soft reboot", ">>>"]
    assert log.read_text().splitlines() == out.lines


def test_several_boards_at_once_and_until():
    a, b = FakeBoard(), FakeBoard()
    out = Out()
    m = monitor.Monitor([("motor1", a.url), ("imu", b.url)], out=out, until=r"^ready$")
    m.start()
    try:
        ca, cb = a.connection(), b.connection()
        out.wait_for(lambda ls: connected(a.url)(ls) and connected(b.url)(ls), "both")
        ca.sendall(b"hello from a\n")
        out.wait_for(lambda ls: "hello from a" in ls[-1], "a's line")
        cb.sendall(b"hello from b\nready\n")
        assert m.matched.wait(TIMEOUT)
    finally:
        m.close()
        a.close()
        b.close()
    got = parsed(out.lines)
    assert ("motor1", "hello from a") in got and ("imu", "hello from b") in got
    assert ("imu", "ready") in got
    bars = {ln.index("|") for ln in out.lines}  # names padded to one width: the bars line up
    assert len(bars) == 1


def test_soft_reboot_sends_ctrl_c_ctrl_d():
    b = FakeBoard()
    m = monitor.Monitor([("motor1", b.url)], out=Out(), soft_reboot=True)
    m.start()
    try:
        c = b.connection()
        c.settimeout(TIMEOUT)
        got = b""
        while len(got) < 3:
            got += c.recv(10)
        assert got == b"\x03\x03\x04"
    finally:
        m.close()
        b.close()


def test_a_port_that_is_not_there_is_waited_for():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    out = Out()
    m = monitor.Monitor([("motor3", "socket://127.0.0.1:%d" % port)], out=out)
    m.start()
    try:
        out.wait_for(lambda ls: any("cannot open" in ln for ln in ls), "the wait message")
    finally:
        m.close()
    assert len(out.lines) == 1  # said once, not on every retry


def test_command_line_needs_boards(capsys):
    try:
        monitor.main([])
    except SystemExit as e:
        assert e.code == 2
