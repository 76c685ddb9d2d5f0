"""What a motor board's watchdog must outlast (docs/WIFI.md): the longest blocking calls the
firmware makes, measured in the emulator. Figures printed, not asserted.

    .venv/bin/python bench/blocking.py

1. One connect attempt of the firmware's link (common/link.py over the umqtt.simple
   stand-in, `mqtt.connect_timeout` 0.4 s), real time, over TCP on 127.0.0.1, against a
   broker that accepts TCP and never sends CONNACK, and against one whose listen backlog is
   full (the SYN is dropped: the TCP connect itself waits). The stand-in waits as the ESP32
   port does (host_emulator/umqtt/stream.py port_wait_s: 0.4 s waits 0.5 s), so each is the
   port's bound; a real attempt may meet both, one after the other.
2. learned.json written by the firmware's LearnedFile on the host's disk (the emulator's
   flash): the chip's own figures are its flash's (FACTS B4), not measurable here.
"""

import contextlib
import io
import os
import socket
import sys
import tempfile
import threading
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from host_emulator import board as emulated
from host_emulator import clock, runtime
from host_emulator.lockstep import FIRMWARE

CONNECT_TIMEOUT_S = 0.4  # firmware/common/defaults.py mqtt.connect_timeout
ROUNDS = 3


def silent_broker():
    """A TCP server that accepts and never answers; (port, stop)."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(8)
    held = []
    done = threading.Event()

    def serve():
        srv.settimeout(0.1)
        while not done.is_set():
            try:
                held.append(srv.accept()[0])
            except OSError:
                pass

    threading.Thread(target=serve, daemon=True).start()

    def stop():
        done.set()
        for c in held:
            c.close()
        srv.close()

    return srv.getsockname()[1], stop


def full_backlog():
    """A listener that never accepts, its backlog filled: a new SYN is dropped; (port,
    stop)."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(0)
    port = srv.getsockname()[1]
    fillers = []
    for _ in range(4):  # Linux queues backlog + 1; the rest wait in SYN_SENT
        c = socket.socket()
        c.setblocking(False)
        with contextlib.suppress(BlockingIOError):
            c.connect(("127.0.0.1", port))
        fillers.append(c)
    time.sleep(0.2)

    def stop():
        for c in fillers:
            c.close()
        srv.close()

    return port, stop


def connect_attempt_s(port):
    """Wall seconds of one connect attempt of the firmware's Link to 127.0.0.1:port, and
    the reason it gave."""
    from common.link import Link  # the firmware's, under the installed runtime

    link = Link({"host": "127.0.0.1", "port": port, "connect_timeout": CONNECT_TIMEOUT_S})
    t0 = time.monotonic()
    link.poll(0)
    return time.monotonic() - t0, link.last_error


def measure_connects():
    runtime.install(clock.RealClock())
    sys.path.insert(0, str(FIRMWARE))
    hw = emulated.EmulatedBoard("bench")
    rows = []
    with hw.active(), contextlib.redirect_stdout(io.StringIO()):
        for name, make in (("no CONNACK", silent_broker), ("SYN dropped", full_backlog)):
            worst, why = 0.0, None
            for _ in range(ROUNDS):
                port, stop = make()
                try:
                    s, why = connect_attempt_s(port)
                finally:
                    stop()
                worst = max(worst, s)
            rows.append((name, worst, why))
    runtime.uninstall()
    return rows


def measure_learned_write():
    sys.path.insert(0, str(FIRMWARE))
    with runtime.installed():
        from motor.learned_file import LearnedFile

        with tempfile.TemporaryDirectory() as d:
            f = LearnedFile(os.path.join(d, "learned.json"))
            speeds = {1: (71.9, 60.2, 48.5), 2: (70.1, 58.3, 31.0)}
            worst = 0.0
            for _ in range(20):
                t0 = time.perf_counter()
                f.save(speeds)
                worst = max(worst, time.perf_counter() - t0)
    return worst


def main():
    print("# .venv/bin/python bench/blocking.py")
    print("| operation | where | worst | note |")
    print("|---|---|---|---|")
    for name, s, why in measure_connects():
        print(
            "| MQTT connect attempt, %s | emulator, real time, TCP, connect_timeout %.1f s, "
            "%d rounds | %.0f ms | %s |"
            % (name, CONNECT_TIMEOUT_S, ROUNDS, s * 1000, why.split(" (")[-1].rstrip(")"))
        )
    w = measure_learned_write()
    print("| learned.json write (20 times) | emulator, host disk | %.2f ms | |" % (w * 1000))


if __name__ == "__main__":
    main()
