"""The fault campaign, as a table: each fault injected into the whole platform in lockstep
(three motor boards, the IMU board, the controller: host_emulator/platform.py) while it
compensates, and what followed.

    .venv/bin/python bench/faults.py [--after 3] [--wifi lab boat bad] [--only NAME]

Over each WiFi profile (host_emulator/wifi.py, docs/WIFI_PROFILES.md; every board a station
of its own, seed 1; "none": no added latency at all), one table each.

Columns: the fault, how it is injected, what is expected, then observed over `--after`
seconds: ms until every judged leg is still (under 1 mm/s and staying so; a hung board's own
legs are shown apart, "/ own N": nothing but its watchdog stops them; "-" if they keep moving:
compensation goes on; "held A-B": still from A ms while the controller holds, until it
resumes at B), legs past the soft range (0 ... 354 pulses, true positions), who reported the
fault (each board's error reports on stewart/node/+/error, with the ms of the first; the
controller's abort reason or the gaps it held the legs still through, IMU or boards, with the
ms it acted at), the boards' states at the end (/stop: halted by the controller's stop), and
whether the run survived (no exception escaped a board). "Still" means under 1 mm/s: a
stopped ESCON's speed decays with its lag (the emulated actuators' spread, 30-50 ms),
150-200 ms from full speed. A row whose run resumed after a hold reads "held A-B".
"""

import argparse
import contextlib
import io
import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from host_emulator import wifi
from host_emulator.bno055 import LEVER_ARM_M
from host_emulator.platform import Platform
from host_emulator.sea import SineSea
from tools.rig.controller import PlatformController

SEED = 1
# the attitude a rig compensates: the IMU board in AMG, the own estimate (docs/ATTITUDE.md)
OWN = {"attitude": "own", "lever_arm": LEVER_ARM_M}
STILL_MM_S = 1.0
SOFT = (0, 354)


def controller_crash(p):
    p.controller.poll = lambda: None  # the controller process dies: no more set points
    p.ls.host.subscribe("stewart/#", lambda topic, payload: None)  # replaces its callback


def partial_message(p):
    p.motor_boards[0].node.link.sock.stream.hold = 3  # the next packet stops after 3 bytes


def flood(p):
    def garbage(now_us):
        if (now_us // 1000) % 1 == 0 and now_us < p.fault_us + 2_000_000:
            for k in range(2):
                p.ls.host.publish("stewart/setpoints", b'{"set_point": [1e9, "x"]}%d' % k)

    p.ls.hooks.append(garbage)


def oversize(p):
    p.ls.host.publish(
        "stewart/setpoints", json.dumps({"set_point": [100] * 6, "pad": "x" * 200000})
    )


def absurd_gains(p):
    for m in range(1, 7):
        p.ls.host.publish("stewart/M%d/P_Controller_Setting" % m, json.dumps({"p": 1e12}))
        p.ls.host.publish("stewart/M%d/V_Controller_Setting" % m, json.dumps({"i": -5}))


def broker_restart(p):
    ls = p.ls
    ls.broker_gone()

    def back(now_us):
        if now_us >= p.fault_us + 500_000 and not ls.bus.running:
            ls.broker_back(  # the controller reconnects and resubscribes
                (("stewart/#", p.controller.on_message), ("stewart/node/+/error", p.on_error))
            )

    ls.hooks.append(back)


def leg_stall(p):
    p.motor_boards[0].actuators[0].jammed = True


def imu_hang(p):
    p.ls.boards.remove(p.imu_board)  # its loop stops: no more samples, no will


def imu_chip_reset(p):
    p.imu_board.chip.reset()  # the BNO055 resets: 1.1-1.35 s until it streams again


def motor_board_hang(p):
    p.ls.boards.remove(p.motor_boards[1])  # its loop stops with the last duty on its drives


def _board_gone(p, board):
    """The board stops at once with its drives off (a reset, a brown-out: the enable pin
    falls), connected but silent: no will until the broker notices."""
    p.ls.boards.remove(board)
    with board.hw.active():
        board.node.shutdown()


def power_loss(p):
    _board_gone(p, p.motor_boards[2])  # the broker keeps the session for 1.5 x keepalive


def motor_board_reboot(p):
    board = p.motor_boards[2]
    _board_gone(p, board)

    def will(now_us):  # the rebooted board connects again: the broker drops the old session
        if now_us >= p.fault_us + 1_000_000 and board.node.name in p.ls.bus.clients():
            p.ls.bus.clients()[board.node.name].drop()

    p.ls.hooks.append(will)


def wifi_partition(p):
    name = p.motor_boards[2].node.name
    session = p.ls.bus.clients()[name]
    session._offer = lambda msg: None  # nothing reaches it ...
    air = p.ls.bus.on_publish  # (the WiFi profile's uplinks, or None)
    p.ls.bus.on_publish = lambda msg: msg.sender == name or bool(air and air(msg))  # ... nor out
    healed = []

    def heal(now_us):
        if now_us >= p.fault_us + 2_000_000 and not healed:
            healed.append(now_us)
            p.ls.bus.on_publish = air
            del session._offer

    p.ls.hooks.append(heal)


class Fault:
    """judge: the legs whose stillness counts; own: a hung board's legs, stopped by nothing
    but its watchdog, judged apart (the row shows both)."""

    def __init__(self, name, how, expected, inject, judge=range(6), ends=True, own=()):
        self.name, self.how, self.expected, self.inject = name, how, expected, inject
        self.judge = [k for k in judge if k not in own]
        self.own = list(own)
        self.ends = ends  # the fault ends compensation (False: it goes on, or is held)


FAULTS = [
    Fault(
        "controller crash",
        "controller stops, no set points",
        "the boards notice only at link_timeout_ms (300): still <= 500 ms (300 ms + lag)",
        controller_crash,
    ),
    Fault(
        "motor board reboot",
        "motor3 resets (drives off), its will 1 s later",
        "stop to the others <= 250 ms (heartbeat_s: a gap held), still <= 500 ms; abort at "
        "the will",
        motor_board_reboot,
    ),
    Fault(
        "power loss",
        "motor3 gone (drives off), no will",
        "stop to the others <= 250 ms (heartbeat_s: a gap held), still <= 500 ms; abort at "
        "2 s (ride_through_s)",
        power_loss,
    ),
    Fault(
        "WiFi partition 2 s",
        "motor3 cut off both ways for 2 s",
        "stop to the others <= 250 ms; motor3 stops itself at link_timeout_ms (300) + "
        "lag: still <= 500 ms; abort at 2 s (ride_through_s: the gap is not over)",
        wifi_partition,
    ),
    Fault(
        "broker restart",
        "broker gone for 0.5 s",
        "the boards see the link lost at once: standstill, still <= 500 ms (ESCON lag)",
        broker_restart,
    ),
    Fault(
        "IMU hang",
        "the IMU board's loop stops",
        "every board stopped at 200 ms (imu_hold_s), still <= 500 ms; abort at 2 s (imu_abort_s)",
        imu_hang,
    ),
    Fault(
        "IMU chip reset",
        "BNO055 reset (1.1-1.35 s silent)",
        "every board stopped at 200 ms (imu_hold_s), driven again, resumes; no abort",
        imu_chip_reset,
        ends=False,
    ),
    Fault("leg stall", "M1 jammed", "motor1 ERROR (stall 300 ms), drives off", leg_stall),
    Fault(
        "motor board hang",
        "motor2's loop stops (a native call that never returns)",
        "stop to the others <= 250 ms, M1 M2 M5 M6 still <= 500 ms; M3 M4 (motor2's, "
        "own) only by its watchdog (wdt_ms 1.2 s): still <= 1.5 s; abort at 2 s "
        "(ride_through_s)",
        motor_board_hang,
        own=(2, 3),
    ),
    Fault(
        "partial message",
        "motor1's broker stream stops 3 bytes into a packet",
        "motor1 still <= 500 ms (stall 200 ms: link fault), loop runs on",
        partial_message,
    ),
    Fault(
        "flood",
        "2 garbage set points per ms for 2 s",
        "refused, counted, compensation goes on",
        flood,
        ends=False,
    ),
    Fault(
        "oversize payload",
        "one 200 kB stewart/setpoints",
        "dropped unread, reported, goes on",
        oversize,
        ends=False,
    ),
    Fault(
        "absurd gains",
        "p = 1e12, i = -5 on every leg",
        "refused, reported, goes on",
        absurd_gains,
        ends=False,
    ),
]


def _still_from(samples, t0):
    """ms after t0 from which the legs stay still ((t_us, still) samples), or "-"."""
    still_ms = None
    for t, still in samples:
        if not still:
            still_ms = None
        elif still_ms is None:
            still_ms = (t - t0) / 1000
    return "-" if still_ms is None else "%.0f" % still_ms


def _reporters(errors, ctl, gaps0, acted_ms):
    """Who reported the fault: the boards' error topics (node x count, the first one's ms
    after the fault) and the controller (its abort reason, or the gaps it held, with the ms
    it acted at). gaps0: (IMU gaps, board gaps) before the fault."""
    by = {}
    for node, t in errors:
        n, first = by.get(node, (0, t))
        by[node] = (n + 1, first)
    out = ["%s x%d @%.0f" % (node, n, t) for node, (n, t) in sorted(by.items())]
    at = "" if acted_ms is None else " @%.0f" % acted_ms
    held = []
    if ctl.imu_gaps > gaps0[0]:
        held.append("%d IMU gap held" % (ctl.imu_gaps - gaps0[0]))
    if ctl.board_gaps > gaps0[1]:
        held.append(
            "%d board gap ridden through (%.2f s)"
            % (ctl.board_gaps - gaps0[1], ctl.last_hold["held_s"])
        )
    if ctl.state == "ABORTED":
        held.append(ctl.reason.split(":")[0].split(" (")[0])
    if held:
        out.append("ctl%s: %s" % (at, "; ".join(held)))
    return ", ".join(out) or "none"


def run_one(fault, after_s, link=None):
    """One fault over `link` (a WiFi profile's name, or None: no added latency): its row."""
    with contextlib.redirect_stdout(io.StringIO()):
        p = Platform(
            SineSea(),
            lambda pub, now: PlatformController(pub, now, OWN),
            seed=SEED,
            wifi=link,
            imu_mode="AMG",
        )
    try:
        errors = []
        p.fault_us = 0
        p.on_error = lambda t, m: errors.append(
            (t.split("/")[2], (p.ls.clock.now_us() - p.fault_us) / 1000)
        )
        p.ls.host.subscribe("stewart/node/+/error", p.on_error)
        with contextlib.redirect_stdout(io.StringIO()):
            p.start()
            p.ls.run(2000)
        actuators = [a for b in p.motor_boards for a in b.actuators]
        judged = [actuators[k] for k in fault.judge]
        own = [actuators[k] for k in fault.own]
        p.fault_us = t0 = p.ls.clock.now_us()
        acted = []  # ms after the fault at which the controller aborted or began to hold
        n_errors = len(errors)
        gaps0 = (p.controller.imu_gaps, p.controller.board_gaps)
        trace = []  # (t_us, judged legs still, out of range, controller holding)
        own_still = []  # (t_us, the hung board's legs still)

        def watch(now_us):
            still = all(abs(a.v) < STILL_MM_S for a in judged)
            own_still.append((now_us, all(abs(a.v) < STILL_MM_S for a in own)))
            out = [
                k
                for k, a in enumerate(actuators)
                if not SOFT[0] - 0.5 <= a.position_pulses <= SOFT[1] + 0.5
            ]
            holding = p.controller.holding
            if not acted and (holding or p.controller.state == "ABORTED"):
                acted.append((now_us - t0) / 1000)
            trace.append((now_us, still, out, holding))

        p.ls.hooks.append(watch)
        survived = True
        with contextlib.redirect_stdout(io.StringIO()):
            fault.inject(p)
            try:
                p.ls.run(after_s * 1000)
            except Exception as e:
                survived = "no: %r" % e
        out = sorted({k for _, _, o, _ in trace for k in o})
        resumed = p.controller.state == "DRIVE" and any(h for _, _, _, h in trace)
        if fault.ends and not resumed:
            observed = _still_from([(t, still) for t, still, _, _ in trace], t0)
            if fault.own:
                observed += " / own " + _still_from(own_still, t0)
        else:  # still while the controller holds, if it held (and resumed)
            held = [(t, s) for t, s, _, h in trace if h]
            observed = "-"
            if held:
                observed = "held %s-%.0f" % (_still_from(held, t0), (held[-1][0] - t0) / 1000)
        states = " ".join(
            "%s:%s%s" % (b.node.name, b.state, "/" + b.node.halted if b.node.halted else "")
            for b in p.motor_boards
        )
        return (
            fault.name,
            fault.how,
            fault.expected,
            observed,
            len(out),
            _reporters(errors[n_errors:], p.controller, gaps0, acted[0] if acted else None),
            states + " ctl:" + p.controller.state,
            "yes" if survived is True else survived,
        )
    finally:
        p.close()


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--after", type=float, default=3.0, help="seconds observed after a fault")
    ap.add_argument("--only", help="run only the faults whose name contains this")
    ap.add_argument(
        "--wifi",
        nargs="+",
        default=list(wifi.NAMES),
        choices=list(wifi.NAMES) + ["none"],
        help="the WiFi profiles, one table each (default: %s)" % " ".join(wifi.NAMES),
    )
    args = ap.parse_args()
    print(
        "# .venv/bin/python bench/faults.py%s"
        % (" " + " ".join(sys.argv[1:]) if sys.argv[1:] else "")
    )
    t0 = time.perf_counter()
    for link in args.wifi:
        print()
        print(
            "# lockstep, sine sea, seed %d, WiFi %s; fault injected after 2 s of compensation, "
            "observed %g s" % (SEED, link, args.after)
        )
        head = (
            "| fault | how | expected | still ms | legs out | reported by | states after "
            "| survived |"
        )
        print(head)
        print("|---|---|---|---|---|---|---|---|")
        for f in FAULTS:
            if args.only and args.only not in f.name:
                continue
            row = run_one(f, args.after, None if link == "none" else link)
            print("| %s | %s | %s | %s | %d | %s | %s | %s |" % row)
            sys.stdout.flush()
    print("# %.0f s" % (time.perf_counter() - t0))


if __name__ == "__main__":
    main()
