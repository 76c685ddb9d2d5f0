"""A TCP proxy for fault injection in tests: put it between a client and a real broker
(127.0.0.1 only) and make the link misbehave, each direction on its own.

    proxy = FaultProxy(broker.host, broker.port)      # listens on proxy.host:proxy.port
    proxy.down.hold_after(3)     # broker -> client: 3 more bytes, then nothing until release()
    proxy.down.release()
    proxy.up.delay_s = 0.05      # client -> broker: every chunk 50 ms late
    proxy.silent = True          # new connections are accepted and never forwarded
    proxy.half_open()            # every connection goes quiet, no FIN, no RST
    proxy.drop()                 # every connection is closed (the broker sees EOF)
    proxy.close()

`down` is broker -> client, `up` is client -> broker; `down.forwarded` counts bytes.
"""

import socket
import threading
import time

HOST = "127.0.0.1"
_STEP_S = 0.005  # how often a pipe looks at its flags when idle


class Pipe:
    """One direction of every connection through the proxy (flags shared by them)."""

    def __init__(self):
        self.hold = None  # bytes still let through, None: no limit
        self.delay_s = 0.0
        self.quiet = False  # forward nothing, keep the connection (half-open)
        self.forwarded = 0
        self._lock = threading.Lock()

    def hold_after(self, n):
        with self._lock:
            self.hold = n

    def release(self):
        with self._lock:
            self.hold = None

    def _allowed(self, n):
        with self._lock:
            if self.quiet:
                return 0
            if self.hold is None:
                return n
            k = min(n, self.hold)
            self.hold -= k
            return k

    def run(self, src, dst, alive):
        pending = []  # [due time, bytes]
        src.settimeout(_STEP_S)
        try:
            while alive():
                try:
                    chunk = src.recv(65536)
                    if not chunk:
                        break
                    pending.append([time.monotonic() + self.delay_s, chunk])
                except socket.timeout:
                    pass
                now = time.monotonic()
                while pending and pending[0][0] <= now:
                    data = pending[0][1]
                    k = self._allowed(len(data))
                    if k == 0:
                        break
                    dst.sendall(data[:k])
                    self.forwarded += k
                    if k < len(data):
                        pending[0][1] = data[k:]
                    else:
                        pending.pop(0)
        except OSError:
            pass  # one side went away
        finally:
            for s in (src, dst):
                try:
                    s.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass


class FaultProxy:
    def __init__(self, upstream_host, upstream_port):
        self.upstream = (upstream_host, upstream_port)
        self.up = Pipe()
        self.down = Pipe()
        self.silent = False
        self.accepted = 0
        self._conns = []  # (client socket, broker socket or None, alive flag)
        self._lock = threading.Lock()
        self._srv = socket.create_server((HOST, 0))
        self.host, self.port = self._srv.getsockname()
        self._open = True
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self):
        while self._open:
            try:
                client, _ = self._srv.accept()
            except OSError:
                return
            self.accepted += 1
            alive = [True]
            if self.silent:
                with self._lock:
                    self._conns.append((client, None, alive))
                continue
            try:
                broker = socket.create_connection(self.upstream, timeout=5)
            except OSError:
                client.close()
                continue
            for s in (client, broker):
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)  # faults are ours
            with self._lock:
                self._conns.append((client, broker, alive))
            ok = lambda a=alive: a[0] and self._open  # noqa: E731
            threading.Thread(target=self.up.run, args=(client, broker, ok), daemon=True).start()
            threading.Thread(target=self.down.run, args=(broker, client, ok), daemon=True).start()

    def half_open(self, quiet=True):
        """Every connection goes quiet both ways (a partition: no FIN, no RST)."""
        self.up.quiet = self.down.quiet = quiet

    def drop(self):
        """Close every connection now."""
        with self._lock:
            conns, self._conns = self._conns, []
        for client, broker, alive in conns:
            alive[0] = False
            for s in (client, broker):
                if s is not None:
                    try:
                        s.shutdown(socket.SHUT_RDWR)
                    except OSError:
                        pass
                    s.close()

    def close(self):
        self._open = False
        self._srv.close()
        self.drop()
