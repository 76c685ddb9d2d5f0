"""The TCP back end of the stand-in's sockets: a CPython socket with MicroPython's stream
semantics (host_emulator/umqtt/stream.py). It sets no socket option of its own: a board's
lwIP socket has Nagle on and TCP_NODELAY off until the firmware sets it (FACTS G). A call
that may block is a native blocking call for the emulated board (host_emulator.native):
its soft IRQs wait meanwhile, as on the board. A timeout waits as long as the ESP32 port's
does (stream.port_wait_s: 0.4 s waits 0.5 s).

A board whose WiFi is on when it connects receives through the air (host_emulator/umqtt/
air.py): what the host socket gives is held until the radio's next wake (modem sleep).
"""

import errno
import select
import socket

from host_emulator import clock as _clock
from host_emulator import native, network
from host_emulator.umqtt.air import Air
from host_emulator.umqtt.stream import Stream, port_wait_s


def _plain(e):
    """MicroPython's OSError has no subclasses (FACTS B3): OSError(errno, name)."""
    code = e.errno if e.errno is not None else errno.EIO
    return OSError(code, errno.errorcode.get(code, str(code)))


class TcpStream(Stream):
    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.peer = None
        self._air = None  # the board's last hop when its WiFi is on (connect())
        self._rx = bytearray()  # what reached the board through the air, not read yet
        self._eof = False  # the host socket gave EOF (after what is in the air)

    def __repr__(self):
        return "<tcp %s>" % (self.peer,)

    def settimeout(self, t):
        Stream.settimeout(self, t)
        self.sock.settimeout(port_wait_s(t))

    def setsockopt(self, level, opt, value):
        try:
            self.sock.setsockopt(level, opt, value)
        except OSError as e:
            raise _plain(e) from None

    def connect(self, addr):
        self.peer = "%s:%s" % addr
        radio = network.radio_of_active_board()
        self._air = Air(radio) if radio is not None else None
        try:
            if self.timeout == 0:
                self.sock.connect(addr)  # BlockingIOError: EINPROGRESS, as lwIP
                return
            with native.blocking():
                self.sock.connect(addr)
        except socket.timeout:
            raise OSError(errno.ETIMEDOUT, "ETIMEDOUT") from None
        except OSError as e:
            raise _plain(e) from None

    def _call(self, block, fn, *args):
        try:
            if block:
                with native.blocking():
                    return fn(*args)
            return fn(*args)
        except (BlockingIOError, InterruptedError):
            return None
        except socket.timeout:
            raise OSError(errno.ETIMEDOUT, "ETIMEDOUT") from None
        except OSError as e:
            raise _plain(e) from None

    def _recv(self, n, block):
        if self._air is None:
            return self._call(block, self.sock.recv, n)
        return self._recv_through_air(n, block)

    def _take_in(self):
        """Everything the host socket has now, into the air (never waits)."""
        while not self._eof and select.select([self.sock], [], [], 0)[0]:
            try:
                d = self.sock.recv(65536)  # readable: returns at once
            except (BlockingIOError, InterruptedError):
                return
            except OSError as e:
                raise _plain(e) from None
            if not d:
                self._eof = True
                return
            self._rx += self._air.send(d, _clock.now_us())

    def _recv_through_air(self, n, block):
        air = self._air
        clock = _clock.get()
        wait = port_wait_s(self.timeout) if block else 0
        deadline = None if wait is None else clock.now_us() + int(wait * 1e6)
        while True:
            if not self._rx:  # (the reader takes a byte at a time: serve those from _rx)
                self._take_in()
                if air.chunks:
                    self._rx += air.arrived(clock.now_us())
            if self._rx:
                out = bytes(self._rx[:n])
                del self._rx[:n]
                return out
            if self._eof and not air.chunks:
                return b""
            now = clock.now_us()
            if not block:
                return None
            if deadline is not None and now >= deadline:
                raise OSError(errno.ETIMEDOUT, "ETIMEDOUT")
            until = [t for t in (air.next_us(), deadline) if t is not None]
            wait_s = max(0, min(until) - now) / 1e6 if until else None
            with native.blocking():  # the next wake, or new bytes from the broker
                select.select([self.sock], [], [], wait_s)

    def _send(self, data, block):
        return self._call(block, self.sock.send, data)

    def close(self):
        try:
            self.sock.close()  # no DISCONNECT: the broker sees the connection drop
        except OSError:
            pass
