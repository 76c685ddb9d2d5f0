"""The serial line: the board's UART as a TCP server on 127.0.0.1 (pyserial's socket://), one
client at a time, and the board's console (MicroPython's cooked stdout) on it."""

import select
import socket
import threading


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
