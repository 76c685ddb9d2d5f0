"""The IMU board's figures (printed, not asserted).

    .venv/bin/python bench/imu_board.py

1. Heap bytes per call in the genuine MicroPython VM (tools.dev.mpvm.heap_and_output): the node and
   driver on the fake BNO055 bus of tests/vm/fakehw.py, after a warm-up, mean of N calls less
   an empty call. Reading and checking a sample should show 0, also quiet (the link stale,
   docs/WIFI.md: the fake link's PINGREQ costs nothing); publishing it (three messages,
   formatted with %) allocates and is shown for scale.
2. The publication rate the node holds in the lockstep emulator: an IMU board on the
   register-level BNO055 model and the sine sea, over the in-process bus, 20 s of virtual
   time: messages per second, the largest gap between consecutive header stamps and between
   arrivals, and how fast the emulator ran.
"""

import json
import time

from heap_per_tick import print_table  # bench/: the script's directory (it puts the repo on
#                                        sys.path)

SETUP = """\
import sys, time
sys.path.insert(0, "/vm/mp")
import fakehw
from imu import defaults
from imu.bno055 import BNO055, run_steps
from imu.node import ImuNode, STATE_NAMES
bus = fakehw.BNO055Bus(boot_nacks=0)
chip = BNO055(bus)
link = fakehw.Link(record=False)
node = ImuNode({"node": "imu", "mqtt": {"prefix": "stewart"}, "imu": defaults.IMU}, chip, link,
               fakehw.OffsetsStore())
while node._job is not None:  # configure (the waits are the generator's, not slept here)
    node._step()
assert STATE_NAMES[node.state] == "RUN", STATE_NAMES[node.state]
NOW = time.ticks_ms()
"""

CHECK = 'print("CHECK", STATE_NAMES[node.state], node.samples, node.skipped, link.count)\n'

ROWS = [
    ("BNO055.read (54-byte burst, decode)", SETUP, "chip.read()\n", CHECK),
    (
        "BNO055.read + operating/sys_status/fusion/quaternion_ok",
        SETUP,
        """\
chip.read()
chip.operating()
chip.sys_status()
chip.fusion()
chip.quaternion_ok()
""",
        CHECK,
    ),
    (
        "ImuNode.sample, link down (read and checks only)",
        SETUP + "link.connected = False\n",
        "node.sample(NOW)\n",
        CHECK,
    ),
    (
        "ImuNode.sample, link stale (quiet: read, checks, a PINGREQ)",
        SETUP + "link.unanswered = 1000\n",
        "node.sample(NOW)\n",
        CHECK,
    ),
    (
        "ImuNode.sample, publishing Imu + Imu raw + MagneticField",
        SETUP,
        "node.sample(NOW)\n",
        CHECK,
    ),
]


def rate_row(seconds=20):
    from host_emulator.lockstep import Lockstep

    ls = Lockstep()
    try:
        arrivals = []
        stamps = []

        def on_imu(topic, payload):
            arrivals.append(ls.now_ms)
            stamps.append(json.loads(payload)["header"]["stamp"])

        ls.host.subscribe("stewart/imu", on_imu)
        b = ls.add_imu_board()
        assert ls.run(5000, lambda: b.state == "RUN"), "the IMU board did not start"
        arrivals.clear()
        stamps.clear()
        t0 = time.perf_counter()
        ls.run(seconds * 1000)
        wall = time.perf_counter() - t0
    finally:
        ls.close()
    gaps = [round((b - a) * 1000) for a, b in zip(stamps, stamps[1:])]
    arrival_gaps = [b - a for a, b in zip(arrivals, arrivals[1:])]
    print()
    print("## publication rate, lockstep emulator, BNO055 model on the sine sea, %d s" % seconds)
    print()
    print("stewart/imu messages per s       %8.2f" % (len(stamps) / seconds))
    print("largest stamp gap                %8d ms" % max(gaps))
    print("largest arrival gap              %8d ms" % max(arrival_gaps))
    print("lockstep speed (one IMU board)   %8.1f virtual s per wall s" % (seconds / wall))


def main():
    print("# .venv/bin/python bench/imu_board.py")
    print_table(ROWS, "state, samples, skipped, published")
    rate_row()


if __name__ == "__main__":
    main()
