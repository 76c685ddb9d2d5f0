"""Firmware updates over the broker (docs/UPDATES.md): how long `stewart update`'s engine
(tools/rig/update.py) takes for one board and for all four, for a one-file change (the
version) and for a full image (every module changed), the bytes it sends, and the worst
period of the motor boards' control loop while they stage.

    .venv/bin/python bench/update.py [--quick]

The boards are the firmware in the real-time emulator (`python -m host_emulator.run`, one
process each, v1 images with a site key) on a Mosquitto on 127.0.0.1. The loop's period is
read from the boards' P_Controller_State stamps (board uptime, one every second 10 ms tick):
the largest gap between two of a leg's stamps from the begin until the board switches
(nominal 20 ms; the first row: the same boards for 3 s without an update). The emulator's
flash is the host's disk: the time of a flash write on an ESP32 is not modelled, so the gap
shows the firmware's own work per poll, not the chip's.
"""

import argparse
import json
import os
import sys
import threading
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import paho.mqtt.client as paho

from tools.dev import brokers
from tools.dev.realtime import platform_boards
from tools.rig import ota, update

KEY = os.urandom(32)


class Stamps:
    """The P_Controller_State stamps per leg, as they arrive (paho thread)."""

    def __init__(self, broker):
        self.lock = threading.Lock()
        self.by_leg = {}
        self.c = paho.Client(paho.CallbackAPIVersion.VERSION2, client_id="bench-update-stamps")
        self.c.on_message = self._on
        self.c.connect(broker.host, broker.port)
        self.c.subscribe("stewart/+/P_Controller_State")
        self.c.loop_start()

    def _on(self, c, u, msg):
        d = json.loads(msg.payload)
        with self.lock:
            self.by_leg.setdefault(msg.topic.split("/")[1], []).append(
                (time.monotonic(), d["header"]["stamp"])
            )

    def worst_gap_ms(self, t0, t1):
        worst = 0.0
        with self.lock:
            for xs in self.by_leg.values():
                s = [stamp for t, stamp in xs if t0 <= t <= t1]
                for a, b in zip(s, s[1:]):
                    if b > a:  # (a reboot starts the stamps again)
                        worst = max(worst, (b - a) * 1000)
        return worst


def plan(board, version, full):
    files = ota.image_files(board.flash)
    files["common/version.py"] = ("VERSION = %r\n" % version).encode()
    if full:  # every module different: the board has none of them
        files = {p: d + ("\n# %s\n" % version).encode() for p, d in files.items()}
    cfg = board.board_json
    return update.plan_for(cfg["node"], cfg["kind"], files, version, KEY)


def row(link, stamps, boards, nodes, version, full):
    plans = [plan(boards[n], version, full) for n in nodes]
    t0 = time.monotonic()
    results = update.run(link, plans, out=lambda s: None, timeout_s=300)
    t1 = time.monotonic()
    ok = all(r[0] for r in results.values())
    staged = max(p.staged_s or 0 for p in plans)
    sent = sum(p.sender.bytes_sent + p.manifest_sender.bytes_sent for p in plans)
    files = sum(len({k for k, _, _ in p.sender.seq or ()}) for p in plans)
    gap = stamps.worst_gap_ms(t0, t0 + staged)
    print(
        "%-10s %-10s %5s %8d %9d %9.2f %9.2f %9.0f"
        % (
            "+".join(nodes) if len(nodes) < 4 else "all four",
            "full" if full else "one file",
            "ok" if ok else "FAIL",
            files,
            sent,
            staged,
            t1 - t0,
            gap,
        ),
        flush=True,
    )
    return ok


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the one-file rows only")
    args = ap.parse_args(argv)
    broker = brokers.start_mosquitto()
    boards = {}
    try:
        boards = platform_boards(broker.host, broker.port, key=KEY, version_text="v1")
        link = update.Broker(broker.host, broker.port, "stewart")
        stamps = Stamps(broker)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and len(link.status) < 4:
            time.sleep(0.1)
        print(
            "%-10s %-10s %5s %8s %9s %9s %9s %9s"
            % ("boards", "image", "", "files", "bytes", "staged s", "total s", "worst ms")
        )
        t0 = time.monotonic()
        time.sleep(3.0)
        print(
            "%-10s %-10s %5s %8s %9s %9s %9s %9.0f"
            % ("no update", "(3 s)", "", "", "", "", "", stamps.worst_gap_ms(t0, time.monotonic()))
        )
        n = 1
        for full in (False, True) if not args.quick else (False,):
            for nodes in (["motor1"], list(boards)):
                n += 1
                row(link, stamps, boards, nodes, "v%d" % n, full)
                time.sleep(1.0)
        link.close()
    finally:
        for b in boards.values():
            b.close()
        broker.stop()


if __name__ == "__main__":
    main()
