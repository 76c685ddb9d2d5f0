"""The `socket` module as umqtt.simple and the firmware see it on MicroPython, for the
stand-in client (host_emulator/umqtt/simple.py).

A socket is a stream with MicroPython's methods: `read`, `readinto`, `write`, `setblocking`,
`settimeout`, `setsockopt`, `close` (ports/esp32/modsocket.c, py/stream.c):

- blocking (timeout None): `read(n)`/`readinto(buf)` return n bytes, fewer only at EOF;
  `write` writes all;
- timeout t > 0: the same, but a call that makes no progress for t raises
  OSError(ETIMEDOUT); one that made some returns what it did;
- non-blocking (timeout 0, `setblocking(False)`): one attempt; nothing there is None,
  EOF is b"" (`read`) or 0 (`readinto`).

No option is set but those the caller sets. `connect(addr)` picks the back end: the
in-process bus registered at addr (host_emulator/umqtt/bus_stream.py), else TCP
(host_emulator/umqtt/tcp.py).
"""

import errno
import socket as _host
import weakref

from host_emulator import bus as _bus
from host_emulator.umqtt import bus_stream, tcp

AF_INET = _host.AF_INET
SOCK_STREAM = _host.SOCK_STREAM
SOL_SOCKET = _host.SOL_SOCKET
SO_REUSEADDR = _host.SO_REUSEADDR
IPPROTO_TCP = _host.IPPROTO_TCP
TCP_NODELAY = _host.TCP_NODELAY

_open = weakref.WeakSet()  # every connected stream, for close_all()


def getaddrinfo(host, port, af=0, type=0, proto=0, flags=0):
    """As MicroPython: [(family, type, proto, canonname, (ip, port))]; a name is resolved
    by the host (a bus is addressed by the name it was registered under)."""
    if _bus.lookup(host, port) is not None:
        return [(AF_INET, SOCK_STREAM, IPPROTO_TCP, "", (str(host), int(port)))]
    try:
        infos = _host.getaddrinfo(host, port, _host.AF_INET, _host.SOCK_STREAM)
    except _host.gaierror:
        raise OSError(-2, "getaddrinfo failed") from None  # MicroPython: OSError(-2)
    return [(AF_INET, SOCK_STREAM, IPPROTO_TCP, "", i[4]) for i in infos]


class socket:
    """A socket before connect() holds its timeout and options; connect() hands them to
    the back end it picks."""

    def __init__(self, af=AF_INET, type=SOCK_STREAM, proto=IPPROTO_TCP):
        self._timeout = None
        self._options = []
        self._stream = None
        self._closed = False

    def __repr__(self):
        return "<socket %r>" % (self._stream,)

    @property
    def stream(self):
        """The back end (bus_stream.BusStream or tcp.TcpStream), None before connect()."""
        return self._stream

    def _live(self):
        if self._closed:
            raise OSError(errno.EBADF, "EBADF")
        if self._stream is None:
            raise OSError(errno.ENOTCONN, "ENOTCONN")
        return self._stream

    def connect(self, addr):
        if self._closed:
            raise OSError(errno.EBADF, "EBADF")
        host, port = addr[0], addr[1]
        bus = _bus.lookup(host, port)
        if bus is not None:
            stream = bus_stream.BusStream(bus)
        else:
            stream = tcp.TcpStream()
        stream.settimeout(self._timeout)
        for level, opt, value in self._options:
            stream.setsockopt(level, opt, value)
        stream.connect((host, port))
        self._stream = stream
        _open.add(stream)

    def settimeout(self, t):
        self._timeout = t
        if self._stream is not None:
            self._stream.settimeout(t)

    def setblocking(self, flag):
        self.settimeout(None if flag else 0)

    def setsockopt(self, level, opt, value):
        if self._stream is None:
            self._options.append((level, opt, value))
        else:
            self._stream.setsockopt(level, opt, value)

    def read(self, n=-1):
        return self._live().read(n)

    def readinto(self, buf, n=None):
        stream = self._stream  # (_live() inline: a board reads here on every poll)
        if stream is None or self._closed:
            stream = self._live()
        return stream.readinto(buf, n)

    def write(self, buf, n=None):
        stream = self._stream
        if stream is None or self._closed:
            stream = self._live()
        return stream.write(buf, n)

    def close(self):
        self._closed = True
        if self._stream is not None:
            self._stream.close()


def close_all():
    """Close every emulated connection of this process without DISCONNECT, as a board's
    reset does (the brokers publish the wills)."""
    for s in list(_open):
        try:
            s.close()
        except OSError:  # already gone
            pass
    _open.clear()
