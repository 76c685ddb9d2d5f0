"""MicroPython's stream semantics for a socket (py/stream.c mp_stream_rw, used by read,
readinto and write; ports/esp32/modsocket.c for the timeouts), over two primitives a back
end provides: `_recv(n, block)` and `_send(data, block)`.

- blocking (timeout None): read(n)/readinto return n bytes, fewer only at EOF; write writes
  all of it;
- timeout t > 0: the same, but when a wait of t brings nothing, OSError(ETIMEDOUT) if the
  call has nothing yet, else what it has;
- non-blocking (timeout 0): one attempt; nothing there is None, EOF is b"" or 0.
"""

import errno

POLL_US = 100000  # ports/esp32/modsocket.c SOCKET_POLL_US


def port_wait_s(t):
    """How long a blocking socket call with timeout t (s) may wait on the ESP32 port: it
    waits in steps of 100 ms, one more step than t holds whole (modsocket.c
    _socket_settimeout: retries = t / 100 ms; connect, recv, send: `i <= retries`), so 0.4 s
    waits up to 0.5 s. None (forever) and 0 (non-blocking) stay as they are."""
    if not t:
        return t
    return (int(t * 1000) * 1000 // POLL_US + 1) * POLL_US / 1e6


def data_of(buf, n=None):
    """The bytes a write(buf[, n]) sends: any buffer, or str (MicroPython takes its UTF-8)."""
    if isinstance(buf, str):
        buf = buf.encode("utf-8")
    try:
        mv = memoryview(buf).cast("B")
    except TypeError:
        raise TypeError("object with buffer protocol required") from None
    return bytes(mv if n is None else mv[:n])


class Stream:
    """Base of the back ends. `_recv(n, block)` returns 1..n bytes, b"" at EOF, or None
    (only when not block) if nothing is there; with block it raises OSError(ETIMEDOUT) after
    `timeout` seconds (never, when None). `_send(data, block)` returns bytes taken (>= 1 when
    block, else None if none)."""

    timeout = None

    def settimeout(self, t):
        if t is not None and t < 0:
            raise ValueError("timeout must be >= 0")
        self.timeout = t

    def setblocking(self, flag):
        self.settimeout(None if flag else 0)

    def read(self, n=-1):
        if self.timeout == 0:
            return self._recv(n if n >= 0 else 4096, False)
        out = b""
        while n < 0 or len(out) < n:
            try:
                d = self._recv(n - len(out) if n >= 0 else 4096, True)
            except OSError as e:
                if out and e.errno == errno.ETIMEDOUT:
                    return out
                raise
            if not d:
                break  # EOF
            out += d
        return out

    def readinto(self, buf, n=None):
        mv = memoryview(buf).cast("B")
        want = len(mv) if n is None else min(n, len(mv))
        # non-blocking (the firmware's every poll): read()'s one attempt, without the call
        d = self._recv(want, False) if self.timeout == 0 and want >= 0 else self.read(want)
        if d is None:
            return None
        mv[: len(d)] = d
        return len(d)

    def write(self, buf, n=None):
        data = data_of(buf, n)
        if self.timeout == 0:
            return self._send(data, False)
        done = 0
        while done < len(data):
            try:
                done += self._send(data[done:], True)
            except OSError as e:
                if done and e.errno == errno.ETIMEDOUT:
                    return done
                raise
        return done
