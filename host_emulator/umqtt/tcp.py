"""The TCP back end of the stand-in's sockets: a CPython socket with MicroPython's stream
semantics (host_emulator/umqtt/stream.py). It sets no socket option of its own: a board's
lwIP socket has Nagle on and TCP_NODELAY off until the firmware sets it (FACTS G). A call
that may block is a native blocking call for the emulated board (host_emulator.native):
its soft IRQs wait meanwhile, as on the board.
"""

import errno
import socket

from host_emulator import native
from host_emulator.umqtt.stream import Stream


def _plain(e):
    """MicroPython's OSError has no subclasses (FACTS B3): OSError(errno, name)."""
    code = e.errno if e.errno is not None else errno.EIO
    return OSError(code, errno.errorcode.get(code, str(code)))


class TcpStream(Stream):
    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.peer = None

    def __repr__(self):
        return "<tcp %s>" % (self.peer,)

    def settimeout(self, t):
        Stream.settimeout(self, t)
        self.sock.settimeout(t)

    def setsockopt(self, level, opt, value):
        try:
            self.sock.setsockopt(level, opt, value)
        except OSError as e:
            raise _plain(e) from None

    def connect(self, addr):
        self.peer = "%s:%s" % addr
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
        return self._call(block, self.sock.recv, n)

    def _send(self, data, block):
        return self._call(block, self.sock.send, data)

    def close(self):
        try:
            self.sock.close()  # no DISCONNECT: the broker sees the connection drop
        except OSError:
            pass
