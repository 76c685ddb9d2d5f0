"""How late the IMU board's 100 Hz stream reaches the broker, over the stand-in and the
genuine umqtt.simple (1.3.4 from the package registry), with and without the TCP_NODELAY
the firmware sets (common/link.py; no umqtt.simple release sets it, FACTS G).

    .venv/bin/python bench/link_delay.py [--seconds 10]

An IMU board (the firmware in the real-time emulator, on the register-level BNO055 model)
publishes to a Mosquitto on 127.0.0.1; a paho subscriber notes each stewart/imu arrival.
The delay of a message is its arrival time minus its header stamp (the board's uptime),
less the smallest such difference of the run: the time it spent beyond the fastest one.
Printed per variant: p50, p99 and max of that delay, each the median over `--rounds`
rounds in which the variants run one after the other (so a hiccup of a loaded host moves
one round, not the figure).
"""

import argparse
import json
import os
import sys
import threading
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests"))

import paho.mqtt.client as paho

import genuine_umqtt
from tools.dev import brokers
from host_emulator import board as emulated
from host_emulator import clock, runtime
from host_emulator import run as emulator_run
from host_emulator.bno055 import BNO055
from host_emulator.lockstep import FIRMWARE
from host_emulator.sea import SineSea


def percentile(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * len(xs)))] if xs else float("nan")


class Arrivals:
    def __init__(self, broker):
        self.stamps = []  # (arrival s, header stamp s)
        self.c = paho.Client(paho.CallbackAPIVersion.VERSION2, protocol=paho.MQTTv311)
        self.c.on_message = self._on
        ready = threading.Event()
        self.c.on_subscribe = lambda *a: ready.set()
        self.c.connect(broker.host, broker.port)
        self.c.loop_start()
        self.c.subscribe("stewart/imu")
        assert ready.wait(5)

    def _on(self, c, u, m):
        self.stamps.append((time.monotonic(), json.loads(m.payload)["header"]["stamp"]))

    def close(self):
        self.c.loop_stop()
        self.c.disconnect()


def run_board(broker, client_module, nodelay, seconds):
    """One IMU board for `seconds` of wall time; returns the delays (ms) of its messages."""
    world = runtime.install(clock.RealClock())
    if client_module is not None:
        sys.modules["umqtt.simple"] = client_module
    emulator_run.forget_firmware_modules()
    from imu import board as imu_board

    cfg = {
        "node": "imu-bench",
        "kind": "imu",
        "mqtt": {"host": broker.host, "port": broker.port},
        "imu": {
            "offsets_file": os.path.join(os.environ.get("TMPDIR", "/tmp"), "imu-bench-offsets.json")
        },
    }
    pins = imu_board.settings(cfg)["pins"]
    hw = world.add_board(emulated.EmulatedBoard(cfg["node"]))
    hw.i2c_bus(pins["scl"], pins["sda"]).attach(pins["address"], BNO055(SineSea()))
    arrivals = Arrivals(broker)
    try:
        with hw.active():
            node = imu_board.build(cfg)
            node.link.nodelay = nodelay
            end = time.monotonic() + seconds + 3
            while time.monotonic() < end:
                time.sleep_ms(node.poll())
            node.link.sock.close()
        time.sleep(0.2)
    finally:
        arrivals.close()
    t = arrivals.stamps[100:]  # after start-up
    d = [a - s for a, s in t]
    lo = min(d)
    return [(x - lo) * 1000 for x in d]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="per variant and round")
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    if str(FIRMWARE) not in sys.path:
        sys.path.insert(0, str(FIRMWARE))
    broker = brokers.start_mosquitto()
    stand_in = None
    try:
        genuine = genuine_umqtt.load()
    except genuine_umqtt.Unavailable as e:
        print("genuine umqtt.simple not available: %s" % e)
        genuine = None
    try:
        variants = [
            ("stand-in (1.8.0 behaviour)", None, True),
            ("stand-in (1.8.0 behaviour)", None, False),
        ]
        if genuine is not None:
            variants += [
                ("genuine umqtt.simple 1.3.4", genuine, True),
                ("genuine umqtt.simple 1.3.4", genuine, False),
            ]
        figures = {k: [] for k in range(len(variants))}
        for _ in range(args.rounds):
            for k, (_name, module, nodelay) in enumerate(variants):
                runtime.install(clock.RealClock())
                stand_in = stand_in or sys.modules["umqtt.simple"]
                sys.modules["umqtt.simple"] = stand_in
                d = run_board(broker, module, nodelay, args.seconds)
                figures[k].append((len(d), percentile(d, 0.5), percentile(d, 0.99), max(d)))
        rows = []
        for k, (name, _module, nodelay) in enumerate(variants):
            f = figures[k]
            rows.append(
                (name, "set" if nodelay else "not set", sum(x[0] for x in f))
                + tuple(percentile([x[i] for x in f], 0.5) for i in (1, 2, 3))
            )
    finally:
        broker.stop()
    print(
        "IMU stream (100 Hz) to Mosquitto on 127.0.0.1, %d rounds of %g s: delay beyond the "
        "fastest message of the run (medians over the rounds)" % (args.rounds, args.seconds)
    )
    print(
        "%-28s %-12s %6s %8s %8s %8s"
        % ("client", "TCP_NODELAY", "msgs", "p50 ms", "p99 ms", "max ms")
    )
    for r in rows:
        print("%-28s %-12s %6d %8.1f %8.1f %8.1f" % r)


if __name__ == "__main__":
    main()
