"""A whole motor board in real time: `python -m host_emulator.run` (main.py unmodified, the
emulated machine/network/umqtt) against a real Mosquitto broker on 127.0.0.1, driven by a
paho-mqtt host exactly as the host software would drive a real board (SPEC §3, §9.2, §9.3).

Every wait is bounded and names what it waited for; a failure shows the board's console.
Durations are never asserted; the one rate check counts messages in a 1 s window.
"""

import threading
import time

import pytest

from tools.dev import brokers
from tools.dev.realtime import BoardProcess, Host, StepTimeout, board_config, legs_vector

NODE = "motor1"
LEGS = (1, 2)
PARK = 100.0
TOL = 3.0
STATUS = "stewart/node/%s/status" % NODE
ERROR = "stewart/node/%s/error" % NODE


@pytest.fixture(scope="module")
def broker():
    if brokers.find_mosquitto() is None:
        pytest.skip("mosquitto is not installed")
    b = brokers.start_mosquitto()  # its own: no retained status from other tests
    yield b
    b.stop()


class Streamer:
    """Set points on stewart/setpoints at 50 Hz in a thread: each leg ramps from `start` to
    its target at `rate` pulses/s (set_point_dot = the ramp's slope), then holds it."""

    def __init__(self, host, start, targets, rate=40.0, hz=50.0):
        self.host, self.start, self.targets, self.rate = host, start, targets, rate
        self.period = 1.0 / hz
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="setpoints", daemon=True)
        self._thread.start()

    def _run(self):
        t0 = time.monotonic()
        tick = t0
        while not self._stop.is_set():
            t = time.monotonic() - t0
            sp, dot = {}, {}
            for leg, x1 in self.targets.items():
                x0 = self.start[leg]
                span = abs(x1 - x0)
                sign = 1.0 if x1 >= x0 else -1.0
                if t * self.rate < span:
                    sp[leg], dot[leg] = x0 + sign * self.rate * t, sign * self.rate
                else:
                    sp[leg], dot[leg] = x1, 0.0
            self.host.setpoints(legs_vector(sp, PARK), legs_vector(dot, 0.0), stamp=t)
            self.sent += 1
            tick += self.period
            self._stop.wait(max(0.0, tick - time.monotonic()))

    def stop(self):
        self._stop.set()
        self._thread.join(timeout=2)


def test_motor_board_realtime_over_mosquitto(broker):
    board = BoardProcess(
        board_config(broker.host, broker.port, node=NODE, legs=LEGS), start_mm=(30.0, 50.0)
    )
    host = None
    streamer = None

    def expect(predicate, timeout, what, client=None):
        try:
            return (client or host).wait(predicate, timeout, what)
        except StepTimeout as timeout_error:
            e = timeout_error
        pytest.fail(
            "%s\nboard process: %s\nlast status: %s\nlast P states: %s\n"
            "--- board console ---\n%s\n--- mosquitto log ---\n%s"
            % (
                e,
                "running" if board.alive() else "exited %s" % board.proc.returncode,
                host.status(NODE),
                [host.p_state(leg) for leg in LEGS],
                board.console(),
                broker.log()[-3000:],
            ),
            pytrace=False,
        )

    try:
        host = Host(broker.host, broker.port, client_id="test-host")

        # 1. Boot: the retained status says online, START (not homed).
        expect(
            lambda: (
                host.status(NODE).get("online") is True
                and host.status(NODE).get("state") == "START"
            ),
            15,
            "retained status {online: true, state: START} on " + STATUS,
        )
        st = host.status(NODE)
        assert st["node"] == NODE and st["kind"] == "motor" and st["homed"] is False, st
        late = Host(broker.host, broker.port, client_id="test-late")  # joins after the boot
        try:
            expect(
                lambda: late.status(NODE).get("online") is True,
                3,
                "a retained status for a client that subscribes later",
                client=late,
            )
            assert late.retained[STATUS], "the status was not delivered as retained"
        finally:
            late.close()

        # 2. home -> homing to the end stops -> IDLE, parked at 100 pulses.
        host.cmd("home")
        expect(lambda: host.status(NODE).get("state") == "IDLE", 20, "state IDLE after home")
        assert host.status(NODE)["homed"] is True, host.status(NODE)
        expect(
            lambda: host.parked(LEGS, PARK, TOL),
            10,
            "both legs' process_value at park %g ± %g" % (PARK, TOL),
        )

        # 3. P/V_Controller_State of both legs, >= 20 Hz each (messages counted over 1 s).
        t0 = time.monotonic()
        time.sleep(1.1)
        window = [m for m in host.since(t0) if m[0] < t0 + 1.0]
        for leg in LEGS:
            for loop in ("P", "V"):
                topic = "stewart/M%d/%s_Controller_State" % (leg, loop)
                n = sum(1 for m in window if m[1] == topic)
                assert n >= 20, "%s: %d messages in 1 s (>= 20 wanted)" % (topic, n)
        s = host.p_state(1)
        for key in (
            "header",
            "set_point",
            "process_value",
            "process_value_dot",
            "error",
            "time_step",
            "command",
            "p",
            "i",
            "d",
            "i_clamp",
            "antiwindup",
            "state",
        ):
            assert key in s, "P_Controller_State lacks %r: %s" % (key, s)

        # 4. drive, and follow a 50 Hz set point stream to leg 1 = 130, leg 2 = 80.
        host.cmd("drive")
        expect(lambda: host.status(NODE).get("state") == "DRIVE", 5, "state DRIVE after drive")
        targets = {1: 130.0, 2: 80.0}
        streamer = Streamer(host, {1: PARK, 2: PARK}, targets)
        expect(
            lambda: host.at(targets, TOL),
            8,
            "process_value at leg 1 = 130 and leg 2 = 80 (± %g) while streaming" % TOL,
        )
        time.sleep(0.3)  # keep streaming a little at the target
        expect(lambda: host.at(targets, TOL), 2, "legs still at their targets")
        assert host.status(NODE).get("state") == "DRIVE", host.status(NODE)
        assert host.status(NODE).get("halted") is None, host.status(NODE)

        # 5. One invalid set point (outside the soft range): refused, reported, target kept.
        t_bad = time.monotonic()
        host.setpoints(legs_vector({1: 999.0, 2: 80.0}), legs_vector({}, 0.0), stamp=-1.0)
        err = expect(
            lambda: [b for _, _, b in host.since(t_bad, ERROR)],
            3,
            "an error on %s for set point 999" % ERROR,
        )[0]
        assert err.get("node") == NODE, err
        assert "setpoints" in err.get("about", ""), err
        assert "set_point" in err.get("error", ""), err
        assert host.status(NODE).get("state") == "DRIVE", host.status(NODE)
        time.sleep(0.2)
        expect(lambda: host.at(targets, TOL), 2, "legs kept their last valid targets")

        # 6. Stop streaming: link_timeout halts both legs, shown in the status.
        streamer.stop()
        t_stop = time.monotonic()
        expect(
            lambda: host.status(NODE).get("halted") == "link_timeout",
            3,
            "status halted 'link_timeout' after the set point stream stopped",
        )
        assert host.status(NODE).get("state") == "DRIVE", host.status(NODE)
        expect(
            lambda: [
                b
                for _, _, b in host.since(t_stop, ERROR)
                if "no valid set point" in str(b.get("error"))
            ],
            3,
            "the link_timeout report on " + ERROR,
        )
        assert board.alive(), board.console()

        # 7. SIGKILL the board: the broker publishes its last will.
        board.kill()
        expect(
            lambda: host.status(NODE).get("online") is False,
            5,
            "last will {online: false} on %s after SIGKILL" % STATUS,
        )
    finally:
        if streamer is not None:
            streamer.stop()
        if host is not None:
            host.close()
        board.close()
