"""Heap bytes the motor firmware allocates per call, in the genuine MicroPython VM (figures
printed, not asserted).

    .venv/bin/python bench/heap_per_tick.py

Each row is one VM run (tools.dev.mpvm): the set-up builds the objects on fake hardware
(tests/vm/fakehw.py) with the VM's own `time` module, then the call runs once to warm up and
n times with gc.collect() before and the GC disabled; the mean of gc.mem_alloc() growth per call
is shown, less that of an empty call (tools.dev.mpvm.heap_and_output). The control path
(hall handler, a channel's tick, the node's control tick) should show 0; message handling and
publishing allocate and are shown for scale.
"""

import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from tools.dev import mpvm  # noqa: E402

PATHS = {"/lib": "firmware", "/vm": "tests/vm"}
N = 100

# Module level in the VM. The VM's own time stays (the harness has imported it already);
# /vm/mp is on the path for `machine` only (motor/hall.py imports Pin).
SETUP = """\
import sys, time
sys.path.insert(0, "/vm/mp")
assert not getattr(time, "__file__", "").startswith("/vm")
import fakehw
from motor import defaults
from motor.channel import Channel
from motor.drive import Drive
from motor.hall import HallCounter
from motor.node import MotorNode, STATE_NAMES

T = [0]  # the hall counters' ticks_us, moved by the calls (small ints only)
def fake_ticks():
    return T[0]

def make_channel(leg):
    hall = HallCounter(None, debounce_us=5000, ticks_us=fake_ticks)
    drive = Drive(fakehw.PWM(fakehw.Pin(14 + leg)), fakehw.Pin(leg))
    return Channel(leg, hall, drive, defaults.MOTION, defaults.GAINS)
"""

# A board in DRIVE, both legs heading for 300 from 100: homed by stalling (no edges while
# retracting), parked, then `drive` and one set point. now_ms then stays the time of that set
# point (no link timeout; each measured control tick counts as 1 ms); the hall ticks are virtual.
NODE = (
    SETUP
    + """\
A = make_channel(1)
B = make_channel(2)
link = fakehw.Link(record=False)
node = MotorNode({"node": "motor1", "motion": defaults.MOTION, "mqtt": {"prefix": "stewart"}},
                 [A, B], fakehw.Pin(19), link)
node.on_message(b"stewart/cmd", b'{"cmd": "home"}')
NOW_MS = time.ticks_ms()
for _ in range(40):  # the ticks' own clock moves with them: a stall needs 300 ms of them,
    T[0] += 10000  # or three pitches of modelled travel
    NOW_MS = time.ticks_add(NOW_MS, 10)
    node.control_tick(T[0], NOW_MS)
    if node.state != 0:
        break
assert STATE_NAMES[node.state] == "IDLE", STATE_NAMES[node.state]
for _ in range(20):  # parking: moving out
    T[0] += 10000
    NOW_MS = time.ticks_add(NOW_MS, 10)
    A.hall.on_edge(None)
    B.hall.on_edge(None)
    node.control_tick(T[0], NOW_MS)
node.on_message(b"stewart/cmd", b'{"cmd": "drive"}')
SP_TOPIC = b"stewart/setpoints"
SP_MSG = b'{"stamp": 1.5, "set_point": [300, 300, 100, 100, 100, 100]}'
node.on_message(SP_TOPIC, SP_MSG)
NOW_MS = node._since_ms
assert STATE_NAMES[node.state] == "DRIVE" and node.halted is None
"""
)

CHECK_NODE = """\
print("CHECK", STATE_NAMES[node.state], node.halted, A.count, B.count, A.command, B.command)
"""

ROWS = [
    # (what, set-up, call, check after)
    (
        "HallCounter.on_edge, edge accepted",
        SETUP
        + """\
h = HallCounter(None, debounce_us=5000, ticks_us=fake_ticks)
""",
        """\
T[0] += 6000
h.on_edge(None)
""",
        'print("CHECK edges", h.edges, "rejected", h.rejected)\n',
    ),
    (
        "HallCounter.on_edge, bounce rejected",
        SETUP
        + """\
h = HallCounter(None, debounce_us=5000, ticks_us=fake_ticks)
""",
        """\
h.on_edge(None)
""",
        'print("CHECK edges", h.edges, "rejected", h.rejected)\n',
    ),
    (
        "Channel.sense+position_step+speed_step, moving (1 edge/tick)",
        SETUP
        + """\
ch = make_channel(1)
ch.enable(True)
ch.hold(300)
for _ in range(20):
    T[0] += 10000
    ch.hall.on_edge(None)
    ch.sense(T[0], 10)
    ch.position_step()
    ch.speed_step()
""",
        """\
T[0] += 7000
ch.hall.on_edge(None)
ch.sense(T[0], 10)
ch.position_step()
ch.speed_step()
""",
        'print("CHECK count", ch.count, "speed", ch.speed, "command", ch.command)\n',
    ),
    (
        "Channel.sense+position_step+speed_step, holding on target",
        SETUP
        + """\
ch = make_channel(1)
ch.enable(True)
ch.hold(0)
""",
        """\
T[0] += 10000
ch.sense(T[0], 10)
ch.position_step()
ch.speed_step()
""",
        'print("CHECK count", ch.count, "speed", ch.speed, "command", ch.command)\n',
    ),
    (
        "Channel.apply+sense, reversing each tick (model crosses 0)",
        SETUP
        + """\
ch = make_channel(1)
ch.enable(True)
ch.homing = True  # no soft range: the command reverses freely
S = [10000]
X = [0]  # ticks in which the modelled speed crossed zero
""",
        """\
S[0] = -S[0]
ch.apply(S[0])
T[0] += 10000
ch.hall.on_edge(None)
c = ch.est._cross_us
ch.sense(T[0], 10)
if ch.est._cross_us != c:
    X[0] += 1
""",
        'print("CHECK crossings", X[0], "model", ch.est.model, "sign", ch.est._sign)\n',
    ),
    (
        "MotorNode.control_tick, DRIVE, both legs moving",
        NODE,
        """\
T[0] += 10000
A.hall.on_edge(None)
B.hall.on_edge(None)
node.control_tick(T[0], NOW_MS)
""",
        CHECK_NODE,
    ),
    (
        "MotorNode.publish_state (4 messages)",
        NODE,
        """\
node.publish_state()
""",
        CHECK_NODE,
    ),
    (
        "MotorNode.on_message, one set point",
        NODE,
        """\
node.on_message(SP_TOPIC, SP_MSG)
""",
        CHECK_NODE,
    ),
]


def measure(setup, call, check, n=N):
    bytes_per_call, out = mpvm.heap_and_output(setup, call, check, n=n, paths=PATHS)
    checks = [ln[6:] for ln in out.splitlines() if ln.startswith("CHECK ")]
    return bytes_per_call, checks[-1] if checks else ""


def print_table(rows, after="state after", n=N):
    """One line per (what, set-up, call, check) row: heap bytes per call in the VM."""
    version = mpvm.run("import sys\nprint(sys.implementation._machine, sys.version)").strip()
    print(
        "# heap bytes per call, MicroPython VM (%s), mean of %d calls after a warm-up"
        % (version, n)
    )
    print()
    w = max(len(r[0]) for r in rows)
    print("%-*s  %10s  %s" % (w, "call", "bytes/call", after))
    print("%s  %s  %s" % ("-" * w, "-" * 10, "-" * len(after)))
    for what, setup, call, check in rows:
        b, state = measure(setup, call, check, n)
        print("%-*s  %10.1f  %s" % (w, what, b, state))


def main():
    print("# .venv/bin/python bench/heap_per_tick.py")
    print_table(ROWS)


if __name__ == "__main__":
    main()
