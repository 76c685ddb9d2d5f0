"""The platform controller's core: the sequence and the stream of set points (SPEC §7).

Sequencing (one state machine for the whole platform):
    WAIT_BOARDS  every motor board and the IMU board online (retained status), no motor
                 board in ERROR, and the IMU streaming
    GAINS        (only if gains are configured) P/V_Controller_Setting to every leg, until
                 the boards' P/V_Controller_State show them
    HOMING       {"cmd": "home"} to each motor board; until each went through START and is
                 IDLE and homed
    PARKING      until all six process_value are within park ± park_tol (100 ± 3)
    DRIVE        {"cmd": "drive"} to each motor board; then one stewart/setpoints per
                 stewart/imu message: {"stamp", "set_point": [6 pulses], "set_point_dot"}
    STOPPED      a clean stop (duration reached, stop()): {"cmd": "stop"} to every motor board
    ABORTED      any board ERROR, offline (its last will) or rebooted, a motor board leaving
                 DRIVE, halting, or silent past the ride-through, a step timeout, no IMU
                 data: {"cmd": "stop"} to every motor board; `reason` says why.
The watch in DRIVE (SPEC §9.3; watch.py; the holds: holds.py). Each motor board's
P_Controller_State stream is its heartbeat (50 Hz by default, ≥ 20 Hz), the IMU stream
(100 Hz) the IMU board's. Below the bounds nothing is held: the set points go on, and
through an IMU silence past `imu_late_s` (30 ms) they are predicted on from the last sample
(a WiFi spike). A motor board silent for more than `heartbeat_s` (0.25 s), a board halted by
its own link rule, or the IMU silent for more than `imu_hold_s` (0.2 s) is a gap: every
motor board is stopped at once and, once every stream is fresh again, driven again and
ramped in from where the legs stand over `resume_ramp_s` (0.25 s); a motor board's gap
longer than `ride_through_s` (2 s) or the IMU silent past `imu_abort_s` (2 s; a BNO055
reset takes 1.1-1.35 s until it streams again) aborts: a dead IMU is not driven blind.
The controller's own poll loop is watched as well: after it was held itself for more than
heartbeat_s / 4 (a busy host), it lets the messages that arrived meanwhile in before it
judges a silence. The status reports the longest silence of each stream in DRIVE
(worst_silence_ms, "controller": its own loop), the IMU gaps held (imu_gaps) and the board
gaps ridden through (board_gaps, last_hold, and `hold` while one lasts); every hold is
reported on <prefix>/controller/error as well. A motor board whose set points stopped (a
gap, a hold) sends its heartbeat at its quiet_state_hz (6 Hz), one leg at a time.

Core use (no threads, no I/O; the CLI and the tests wrap it):
    ctl = PlatformController(publish, now, config)   # publish(topic, payload_str, retain)
    ... ctl.on_message(topic, payload_bytes) for everything under <prefix>/#
    ... ctl.poll() periodically (every few ms): timeouts, the holds, the bridge, status
    ctl.state, ctl.reason, ctl.done, ctl.exit_code, ctl.status(), ctl.stop(), ctl.abort(why)
Status: a dict every `status_s` (and on every state change) to on_status(d) and, retained,
on <prefix>/controller/status; format_status(d) is the one-line text the CLI prints.
"""

import collections
import copy
import json
import logging

from tools.geometry import kinematics as K
from tools.rig.controller.config import DEFAULTS, boards_from
from tools.rig.controller import holds, plate
from tools.rig.controller.law import ControlLaw
from tools.rig.controller.sources import TOPICS as ATTITUDE_TOPICS
from tools.rig.controller.sources import AttitudeSources
from tools.rig.controller.speeds import learned_speeds, leg_speed_budgets
from tools.rig.controller.states import State
from tools.rig.controller.status import Rates, status_of
from tools.rig.controller.watch import Heartbeats, RoundTrips


SELF = "controller"  # the controller's own poll loop, among the watched streams


def _parse(payload):
    """A JSON object, or None."""
    try:
        body = json.loads(payload)
    except (ValueError, TypeError, UnicodeDecodeError):
        return None
    return body if isinstance(body, dict) else None


class _Received(tuple):
    """(arrival time, body): a controller state message, parsed on first access of [1]."""

    def __new__(cls, t, payload):
        self = tuple.__new__(cls, (t, payload))
        self._body = None
        return self

    def __getitem__(self, k):
        if k == 1:
            if self._body is None:
                self._body = _parse(tuple.__getitem__(self, 1)) or {}
            return self._body
        return tuple.__getitem__(self, k)


class _Board:
    def __init__(self, node, legs=(), kind="motor"):
        self.node = node
        self.legs = legs
        self.kind = kind
        self.status = None  # latest status dict
        self.seen_start = False  # went through START after our home command
        self.homed_at = None
        self.in_drive = False  # reported DRIVE since our drive command
        self.uptime_ms = None  # the last uptime it reported
        self.rebooted = False  # its uptime went back


class PlatformController:
    """The sequencing and the stream; transport-agnostic (see the module docstring)."""

    def __init__(self, publish, now, config=None, on_status=None, log=None):
        c = copy.deepcopy(DEFAULTS)
        c.update(config or {})
        self.cfg = c
        self._publish = publish
        self.now = now
        self.on_status = on_status
        self.log = log or logging.getLogger("controller").info
        self.prefix = c["prefix"]
        self.law = ControlLaw(c)
        self.attitude = AttitudeSources(c)  # stewart/imu or stewart/imu/raw drives the law
        self._raw_samples = 0  # stewart/imu/raw samples seen (the estimate's seq)
        self.motors = [_Board(n, legs) for n, legs in boards_from(c["boards"])]
        self.imu = _Board(c["imu"], kind="imu")
        self.boards = {b.node: b for b in self.motors + [self.imu]}
        self.top = None  # the top plate's IMU board: optional, not watched
        if c["top_imu"]:
            self.top = self.boards[c["top_imu"]] = _Board(c["top_imu"], kind="top_imu")
        plate.attach_top_imu(self, c)  # self.residual, self.trim (None without a top IMU)
        self.leg_board = {leg: b for b in self.motors for leg in b.legs}
        self.p_state = {}  # leg -> (t, body)
        self.v_state = {}
        self.errors = collections.deque(maxlen=10)  # boards' error reports
        self.state = State.WAIT_BOARDS
        self.reason = None
        self.since = now()
        self.drive_t0 = None
        self.last_imu_t = None  # host time of the last IMU sample
        self.last_cmd = None
        self.last_sent = None  # (set_point, host time) of the last set point message
        self.imu_gaps = 0  # IMU gaps held (DRIVE)
        self.imu_late = holds.Lateness()  # how late each IMU sample comes (holds.py)
        self.gap = None  # DRIVE: the gap in the streams being ridden through (holds.py)
        self.board_gaps = 0  # board gaps ridden through (DRIVE)
        self.last_hold = None  # the last hold's summary: boards, why, held_s, how it ended
        self.heartbeats = Heartbeats()
        self._let_in = False  # the last poll skipped its verdict after a stall of its own
        self.rates = Rates(now())
        self.last_q = None  # the last IMU attitude (the base's: its mounting taken out)
        self.last_raw_q = None  # ... as the IMU sent it
        # the build as calibrated (docs/CALIBRATION.md; None: the design), and a procedure
        # run in DRIVE instead of the compensation (calibrate.py; None: compensate)
        self.calibration = None
        self.calibration_note = "design (no calibration)"
        self.base_mounting = plate.BaseMounting()
        self.procedure = None
        self.procedure_result = None
        self._procedure_t = None
        self._status_at = None
        self.round_trips = RoundTrips([b.legs[0] for b in self.motors])  # the lead's
        self._update_speed_budget()
        self.log(
            "controller: waiting for %s and %s"
            % (
                ", ".join(
                    "%s (legs %s)" % (b.node, ",".join(map(str, b.legs))) for b in self.motors
                ),
                self.imu.node,
            )
        )

    def use_calibration(self, cal, note=None):
        """Use a calibration_file.Calibration from now on (None: the design; `note`: why)."""
        plate.use_calibration(self, cal, note)

    # -- outputs ---------------------------------------------------------------------------
    def publish(self, topic, body, retain=False):
        self._publish(topic, body if isinstance(body, str) else json.dumps(body), retain)

    def command(self, board, cmd):
        self.publish("%s/node/%s/cmd" % (self.prefix, board.node), {"cmd": cmd})

    def event(self, about, text, **fields):
        """What the controller did about a fault, on <prefix>/controller/error and the log."""
        body = {"node": SELF, "about": about, "error": text, "state": str(self.state)}
        body.update(fields)
        self.publish(self.prefix + "/controller/error", body)
        self.log("controller: " + text)

    @property
    def holding(self):
        """The legs are held still: a gap in the IMU's or the boards' streams."""
        return self.gap is not None

    @property
    def done(self):
        return self.state in (State.STOPPED, State.ABORTED)

    @property
    def exit_code(self):
        return None if not self.done else (0 if self.state == State.STOPPED else 1)

    def _enter(self, state, reason=None):
        self.state = state
        self.since = self.now()
        if reason is not None:
            self.reason = reason
        self.log("controller: -> %s%s" % (state, (": " + reason) if reason else ""))
        self.report()

    def stop(self, reason="stopped"):
        """A clean stop: every motor board stands still."""
        if self.done:
            return
        for b in self.motors:
            self.command(b, "stop")
        self._enter(State.STOPPED, reason)

    def abort(self, reason):
        """Stop every motor board and end with `reason`."""
        if self.done:
            return
        for b in self.motors:
            self.command(b, "stop")
        if self.gap is not None:
            self.last_hold = dict(self.gap.summary(self.now()), ended="aborted")
        self._enter(State.ABORTED, reason)
        self.event("abort", reason, **({"hold": self.last_hold} if self.gap else {}))

    # -- inputs ----------------------------------------------------------------------------
    def on_message(self, topic, payload):
        p = self.prefix + "/"
        if not topic.startswith(p):
            return
        sub = topic[len(p) :]
        if sub in ("setpoints", "cmd") or sub.startswith("controller/"):
            return  # our own
        now = self.now()
        if sub.startswith("M") and "/" in sub:
            # Six legs × two loops at 50 Hz: kept as they came, parsed when read (_Received)
            m, _, kind = sub.partition("/")
            try:
                leg = int(m[1:])
            except ValueError:
                return
            if kind == "P_Controller_State":
                st = self.p_state[leg] = _Received(now, payload)
                b = self.leg_board.get(leg)
                if b is not None:
                    self.heartbeats.heard(b.node, now)
                if self.state == State.DRIVE and self.round_trips.echoed(
                    leg, st[1].get("set_point"), now
                ):
                    rtt = self.rtt()
                    if self.cfg["lead_s"] == "auto" and rtt is not None:
                        self.law.lead = min(0.3, rtt + self.cfg["lead_extra_s"])
            elif kind == "V_Controller_State":
                self.v_state[leg] = _Received(now, payload)
            return
        top = self.residual is not None and sub == self.residual.topic
        top_raw = self.residual is not None and sub == self.residual.topic + "/raw"
        if sub not in ATTITUDE_TOPICS and not (top or top_raw) and not sub.startswith("node/"):
            return  # stewart/mag, stewart/imu/calibration, the controller's own: not needed
        body = _parse(payload)
        if body is None:
            return
        if top:
            self.rates.count("top_imu")
            plate.on_top_imu(self, body, now)
        elif top_raw:
            plate.on_top_raw(self, body, now)
        elif sub in ATTITUDE_TOPICS:
            self._on_attitude(sub, body, now)
        elif sub.startswith("node/"):
            parts = sub.split("/")
            b = self.boards.get(parts[1]) if len(parts) == 3 else None
            if b is None:
                return
            if parts[2] == "status":
                self._on_status(b, body)
            elif parts[2] == "error":
                self.errors.append((now, b.node, body.get("error")))
                self.log("controller: %s reports: %s" % (b.node, body.get("error")))

    def _on_status(self, b, st):
        b.status = st
        up = st.get("uptime_ms")
        if isinstance(up, (int, float)) and not isinstance(up, bool):
            if b.uptime_ms is not None and up < b.uptime_ms and self.state != State.WAIT_BOARDS:
                b.rebooted = True
            b.uptime_ms = up
        if self.gap is not None and b.kind == "motor":
            self.gap.on_status(b.node, st, self.now())
        if b.kind == "imu":
            warning = self.attitude.on_imu_mode(st.get("mode"))
            if warning:
                self.log("controller: " + warning)
        if b.kind == "motor":
            self._update_speed_budget()
        if b.kind == "motor" and self.state == State.HOMING and st.get("state") == "START":
            b.seen_start = True
        self._check_boards()

    def _update_speed_budget(self):
        learned = learned_speeds((b.status, b.legs) for b in self.motors)
        budget = leg_speed_budgets(learned, self.cfg["v_max"], self.cfg["v_cap"])
        if budget != self.law.v_max:
            self.law.set_speed_budget(budget)
            self.log(
                "controller: leg speed budget (out/in mm/s) %s (%d of 6 legs learned)"
                % (" ".join("%.1f/%.1f" % (o * 1000, i * 1000) for o, i in budget), len(learned))
            )

    def rtt(self):
        """The mean over the motor boards of each one's shortest recent round trip (s), or
        None before every board has one."""
        return self.round_trips.mean_of_shortest()

    # -- checks ----------------------------------------------------------------------------
    def _check_boards(self):
        """Abort on a board that is offline or in ERROR (or, in DRIVE, left it)."""
        if self.done or self.state == State.WAIT_BOARDS:
            return
        for b in self.motors + [self.imu]:
            st = b.status or {}
            if st.get("online") is False:
                return self.abort("%s went offline (its last will)" % b.node)
            if b.rebooted and self.state in (State.PARKING, State.DRIVE):
                return self.abort("%s rebooted (its uptime went back)" % b.node)
            if b.kind != "motor":
                continue
            if st.get("state") == "ERROR":
                return self.abort("%s in ERROR: %s" % (b.node, st.get("fault")))
            if self.state in (State.PARKING, State.DRIVE) and st.get("homed") is False:
                return self.abort("%s is not homed any more (rebooted?)" % b.node)
            if self.state == State.DRIVE:
                if st.get("state") == "DRIVE":
                    b.in_drive = True
                    halted = st.get("halted")
                    if halted and self.gap is None:
                        if halted not in holds.HALTED_BY_LINK or not holds.rides_through(self.cfg):
                            return self.abort("%s stopped its legs in DRIVE: %s" % (b.node, halted))
                        holds.begin_gap(self, b, "halted: " + halted, self.now())
                elif b.in_drive:
                    return self.abort("%s left DRIVE: state %s" % (b.node, st.get("state")))

    def _all_online(self):
        for b in self.motors + [self.imu]:
            if not (b.status or {}).get("online"):
                return False
        return True

    def _imu_fresh(self, now):
        return self.last_imu_t is not None and now - self.last_imu_t <= self.cfg["imu_hold_s"]

    def _parked(self, since):
        c = self.cfg
        for leg in range(1, 7):
            e = self.p_state.get(leg)
            if (
                e is None
                or e[0] < since
                or abs(e[1].get("process_value", 1e9) - c["park"]) > c["park_tol"]
            ):
                return False
        return True

    def _gains_applied(self):
        g = self.cfg["gains"] or {}
        for loop, states in (("position", self.p_state), ("velocity", self.v_state)):
            want = g.get(loop) or {}
            if not want:
                continue
            for leg in range(1, 7):
                e = states.get(leg)
                if e is None or e[0] < self.since:
                    return False
                for k, v in want.items():
                    if k == "set_point":
                        continue
                    have = e[1].get(k)
                    if isinstance(v, bool) or isinstance(have, bool):
                        if bool(have) != bool(v):
                            return False
                    elif not isinstance(have, (int, float)) or abs(have - v) > 1e-6 * max(
                        1.0, abs(v)
                    ):
                        return False
        return True

    # -- the sequence ----------------------------------------------------------------------
    def poll(self):
        """Advance the sequence: timeouts, the holds in DRIVE, the periodic status."""
        now = self.now()
        c = self.cfg
        st = self.state
        age = now - self.since
        if st == State.WAIT_BOARDS:
            bad = [b for b in self.motors if (b.status or {}).get("state") == "ERROR"]
            if bad:
                self.abort(
                    "%s in ERROR (fault %s) before start: send it reset"
                    % (bad[0].node, (bad[0].status or {}).get("fault"))
                )
            elif self._all_online() and self._imu_fresh(now):
                if c["gains"]:
                    self._send_gains()
                    self._enter(State.GAINS)
                else:
                    self._home()
            elif age > c["wait_s"]:
                missing = [
                    b.node for b in self.motors + [self.imu] if not (b.status or {}).get("online")
                ]
                self.abort(
                    "timeout waiting for the boards: %s"
                    % (
                        ("%s not online" % ", ".join(missing))
                        if missing
                        else "no IMU data on %s/%s" % (self.prefix, self.attitude.topic)
                    )
                )
        elif st == State.GAINS:
            if self._gains_applied():
                self._home()
            elif age > c["gains_s"]:
                self.abort(
                    "gains not confirmed by the boards' controller states within %g s"
                    % c["gains_s"]
                )
        elif st == State.HOMING:
            done = True
            for b in self.motors:
                s = b.status or {}
                if b.seen_start and s.get("state") == "IDLE" and s.get("homed"):
                    if b.homed_at is None:
                        b.homed_at = now
                else:
                    done = False
            if done:
                self._enter(State.PARKING)
            elif age > c["home_s"]:
                late = [b.node for b in self.motors if b.homed_at is None]
                self.abort(
                    "homing timeout: %s not homed within %g s" % (", ".join(late), c["home_s"])
                )
        elif st == State.PARKING:
            if self._parked(self.since):
                self._drive(now)
            elif age > c["park_s"]:
                far = [
                    "M%d %s"
                    % (
                        leg,
                        "-"
                        if self.p_state.get(leg) is None
                        else "%.1f" % (self.p_state[leg][1].get("process_value", float("nan"))),
                    )
                    for leg in range(1, 7)
                ]
                self.abort(
                    "parking timeout: not all legs at %g ± %g pulses within %g s (%s)"
                    % (c["park"], c["park_tol"], c["park_s"], ", ".join(far))
                )
        elif st == State.DRIVE:
            self._drive_poll(now, age)
        if not self.done:
            self._check_boards()
        if self._status_at is None or now - self._status_at >= c["status_s"]:
            self.report()

    def _send_gains(self):
        g = self.cfg["gains"]
        for leg in range(1, 7):
            if g.get("position"):
                self.publish("%s/M%d/P_Controller_Setting" % (self.prefix, leg), g["position"])
            if g.get("velocity"):
                self.publish("%s/M%d/V_Controller_Setting" % (self.prefix, leg), g["velocity"])

    def _home(self):
        for b in self.motors:
            b.seen_start = False
            b.homed_at = None
        self._enter(State.HOMING)
        for b in self.motors:
            self.command(b, "home")

    def _drive(self, now):
        pv = [self.p_state[leg][1]["process_value"] for leg in range(1, 7)]
        if self.cfg["reference"] == "drive":
            self.law.rereference()
        self.law.start(K.lengths_from_pulses(pv))
        self.last_cmd = None
        self.last_sent = (pv, now)
        self.drive_t0 = now
        self.heartbeats.arm(now)
        for b in self.motors:
            b.in_drive = False
        self._enter(State.DRIVE)
        for b in self.motors:
            self.command(b, "drive")

    def _drive_poll(self, now, age):
        c = self.cfg
        if c["duration_s"] is not None and age >= c["duration_s"]:
            return self.stop("done: %g s in DRIVE" % c["duration_s"])
        if age > c["drive_s"]:
            late = [b.node for b in self.motors if (b.status or {}).get("state") != "DRIVE"]
            if late:
                return self.abort(
                    "%s not in DRIVE %g s after the drive command" % (", ".join(late), c["drive_s"])
                )
        # the controller's own poll loop is watched too: held itself (a busy host), it has
        # not been listening, so it lets what arrived meanwhile in before judging silences
        # (one poll only: a loop that is always slow is still judged every other poll)
        held = self.heartbeats.silent(SELF, now) > c["heartbeat_s"] / 4
        self.heartbeats.heard(SELF, now)
        if held and not self._let_in:
            self._let_in = True
            return
        self._let_in = False
        for b in self.motors:
            silent = self.heartbeats.silent(b.node, now)
            if silent > c["heartbeat_s"]:
                if not holds.rides_through(c):
                    return self.abort(
                        "%s silent for %.2f s in DRIVE: no P_Controller_State "
                        "(power lost, WiFi, hung?)" % (b.node, silent)
                    )
                holds.begin_gap(self, b, "silent", now - silent)
        silent = self.heartbeats.silent(self.imu.node, now)
        if silent > c["imu_hold_s"]:
            holds.begin_gap(self, self.imu, "silent", now - silent)
        if self.gap is not None:
            return holds.gap_poll(self, now)
        if self.procedure is None:
            holds.bridge_imu_silence(self, now, silent)

    def _on_attitude(self, sub, body, now):
        """stewart/imu, stewart/imu/raw or stewart/speed (sources.py): the one that drives
        the law (`attitude`) makes the set points; the estimate is published with every
        `attitude_every`-th raw sample, whichever drives."""
        self.rates.count(sub)
        try:
            sample = self.attitude.on_message(sub, body)
        except ValueError:
            self.rates.count("bad_imu")
            return
        if sub == "imu/raw":
            self._raw_samples += 1
            if self._raw_samples % self.cfg["attitude_every"] == 0:
                msg = self.attitude.estimate_message(self._raw_samples)
                self.publish(self.prefix + "/controller/attitude", msg)
        if sample is not None:
            self._on_imu(sample, now)

    def _on_imu(self, sample, now):
        q, omega, acc, stamp = sample.q, sample.omega, sample.acc, sample.stamp
        self.last_imu_t = now
        self.last_raw_q = q
        plate.on_base_imu(self, omega, now)
        q, omega, acc = self.base_mounting.sample(q, omega, acc)
        self.last_q = q
        self.heartbeats.heard(self.imu.node, now)
        if self.state != State.DRIVE:
            if self.law.q_ref is None and self.cfg["reference"] != "drive":
                self.law.q_ref = self.law.reference_from(q)
            return
        if self.gap is not None:
            return  # the boards are held; the law starts again from where the legs stand
        if self.procedure is not None:
            return plate.procedure_step(self, stamp, now)
        ahead = self.imu_late.ahead(stamp, now, self.cfg)
        cmd = self.law.step(q, omega, acc, stamp if stamp is not None else now, ahead)
        self.last_cmd = cmd
        dot = cmd.set_point_dot if self.cfg["feed_forward"] else None
        self._send_setpoints(cmd.set_point, dot, stamp if stamp is not None else now, now)
        self.rates.count("limited", 1 if cmd.limited.limited else 0)

    def _send_setpoints(self, sp, dot, stamp, now):
        body = {"stamp": round(stamp, 4), "set_point": [round(x, 4) for x in sp]}
        if dot is not None:
            body["set_point_dot"] = [round(x, 3) for x in dot]
        self.publish(self.prefix + "/setpoints", body)
        self.last_sent = (list(sp), now)
        self.round_trips.sent(body["set_point"], now)
        self.rates.count("setpoints")

    # -- status ----------------------------------------------------------------------------
    def status(self):
        return status_of(self, self.now())

    def report(self):
        self._status_at = self.now()
        d = self.status()
        self.publish(self.prefix + "/controller/status", d, retain=True)
        if self.on_status is not None:
            self.on_status(d)
        return d
