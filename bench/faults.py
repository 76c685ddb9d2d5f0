"""The fault campaign, as a table: each fault injected into the whole platform in lockstep
(three motor boards, the IMU board, the controller: host_emulator/platform.py) while it
compensates, and what followed.

    .venv/bin/python bench/faults.py [--after 3]

Columns: the fault, how it is injected, what is expected, then observed over `--after`
seconds: ms until every leg is still (all six under 1 mm/s and staying so; "-" if they keep
moving: compensation goes on), legs past the soft range (0 ... 354 pulses, true positions),
error reports on stewart/node/+/error after the fault, the boards' states at the end, and
whether the run survived (no exception escaped a board). Faults that need the controller to
watch its boards (power loss, WiFi partition, IMU chip reset) are not in it yet.
"""

import argparse
import contextlib
import io
import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from host_emulator.platform import Platform
from host_emulator.sea import SineSea
from tools.rig.controller import PlatformController

SEED = 1
STILL_MM_S = 1.0
SOFT = (0, 354)


def controller_crash(p):
    p.controller.poll = lambda: None  # the controller process dies: no more set points
    p.ls.host._filters["stewart/#"] = lambda topic, payload: None


def partial_message(p):
    p.motor_boards[0].node.link.sock.stream.hold = 3  # the next packet stops after 3 bytes


def flood(p):
    def garbage(now_us):
        if (now_us // 1000) % 1 == 0 and now_us < p.fault_us + 2_000_000:
            for k in range(2):
                p.ls.host.publish("stewart/setpoints", b'{"set_point": [1e9, "x"]}%d' % k)
    p.ls.hooks.append(garbage)


def oversize(p):
    p.ls.host.publish("stewart/setpoints", json.dumps({"set_point": [100] * 6,
                                                       "pad": "x" * 200000}))


def absurd_gains(p):
    for m in range(1, 7):
        p.ls.host.publish("stewart/M%d/P_Controller_Setting" % m, json.dumps({"p": 1e12}))
        p.ls.host.publish("stewart/M%d/V_Controller_Setting" % m, json.dumps({"i": -5}))


class _NoBroker:
    """The host's client while the broker is gone: what it sends is lost."""

    def publish(self, *args, **kwargs):
        pass

    def subscribe(self, *args, **kwargs):
        pass


def broker_restart(p):
    ls = p.ls
    ls.bus.stop()
    ls.host = _NoBroker()

    def back(now_us):
        if now_us >= p.fault_us + 500_000 and not ls.bus.running:
            ls.bus.start()
            ls.host = ls.bus.host_client("host")  # the controller reconnects and resubscribes
            ls.host.subscribe("stewart/#", p.controller.on_message)
            ls.host.subscribe("stewart/node/+/error", p.on_error)
    ls.hooks.append(back)


def leg_stall(p):
    p.motor_boards[0].actuators[0].jammed = True


def imu_hang(p):
    p.ls.boards.remove(p.imu_board)  # its loop stops: no more samples, no will


def motor_board_hang(p):
    p.ls.boards.remove(p.motor_boards[1])  # its loop stops with the last duty on its drives


FAULTS = [
    ("controller crash", "controller stops, no set points", "still <= 500 ms + lag (set-point "
     "timeout)", controller_crash),
    ("partial message", "motor1's broker stream stops 3 bytes into a packet",
     "motor1 still <= 500 ms (stall 200 ms: link fault), loop runs on", partial_message),
    ("flood", "2 garbage set points per ms for 2 s", "refused, counted, compensation goes on",
     flood),
    ("oversize payload", "one 200 kB stewart/setpoints", "dropped unread, reported, goes on",
     oversize),
    ("absurd gains", "p = 1e12, i = -5 on every leg", "refused, reported, goes on", absurd_gains),
    ("broker restart", "broker gone for 0.5 s", "still <= 200 ms (link lost: ESCON lag)",
     broker_restart),
    ("leg stall", "M1 jammed", "motor1 ERROR (stall 300 ms), drives off", leg_stall),
    ("IMU hang", "the IMU board's loop stops", "still <= 500 ms", imu_hang),
    ("motor board hang", "motor2's loop stops (a native call that never returns)",
     "other legs still <= 500 ms; motor2 only by its watchdog", motor_board_hang),
]


def run_one(fault, after_s):
    name, how, expected, inject = fault
    with contextlib.redirect_stdout(io.StringIO()):
        p = Platform(SineSea(), lambda pub, now: PlatformController(pub, now), seed=SEED)
    try:
        errors = []
        p.on_error = lambda t, m: errors.append(json.loads(m))
        p.ls.host.subscribe("stewart/node/+/error", p.on_error)
        with contextlib.redirect_stdout(io.StringIO()):
            p.start()
            p.ls.run(2000)
        actuators = [a for b in p.motor_boards for a in b.actuators]
        p.fault_us = t0 = p.ls.clock.now_us()
        n_errors = len(errors)
        trace = []  # (t_us, all still, any out of range)

        def watch(now_us):
            still = all(abs(a.v) < STILL_MM_S for a in actuators)
            out = [k for k, a in enumerate(actuators)
                   if not SOFT[0] - 0.5 <= a.position_pulses <= SOFT[1] + 0.5]
            trace.append((now_us, still, out))
        p.ls.hooks.append(watch)
        survived = True
        with contextlib.redirect_stdout(io.StringIO()):
            inject(p)
            try:
                p.ls.run(after_s * 1000)
            except Exception as e:
                survived = "no: %r" % e
        still_ms = None
        for t, still, _ in trace:  # the first moment from which every leg stays still
            if not still:
                still_ms = None
            elif still_ms is None:
                still_ms = (t - t0) / 1000
        out = sorted({k for _, _, o in trace for k in o})
        states = " ".join("%s:%s" % (b.node.name, b.state) for b in p.motor_boards)
        return (name, how, expected, "-" if still_ms is None else "%.0f" % still_ms,
                len(out), len(errors) - n_errors, states + " ctl:" + p.controller.state,
                "yes" if survived is True else survived)
    finally:
        p.close()


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--after", type=float, default=3.0, help="seconds observed after a fault")
    ap.add_argument("--only", help="run only the faults whose name contains this")
    args = ap.parse_args()
    print("# .venv/bin/python bench/faults.py%s" % (" " + " ".join(sys.argv[1:])
                                                   if sys.argv[1:] else ""))
    print("# lockstep, sine sea, seed %d; fault injected after 2 s of compensation, observed "
          "%g s" % (SEED, args.after))
    head = "| fault | how | expected | still ms | legs out | errors | states after | survived |"
    print(head)
    print("|---|---|---|---|---|---|---|---|")
    t0 = time.perf_counter()
    for f in FAULTS:
        if args.only and args.only not in f[0]:
            continue
        print("| %s | %s | %s | %s | %d | %d | %s | %s |" % run_one(f, args.after))
        sys.stdout.flush()
    print("# %.0f s" % (time.perf_counter() - t0))


if __name__ == "__main__":
    main()
