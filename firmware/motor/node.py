# The motor board: state machine START / IDLE / DRIVE / ERROR / TUNE (SPEC §3), driven by the
# explicit commands of SPEC §9.2, for both channels together, and the safety rules of §9.3.
#
# poll() is the whole node: the main loop calls it and sleeps for what it returns. A control
# tick folds the hall counts, runs the state's logic and the cascade of each channel. Message
# handling and publishing may allocate; the control tick does not.
import json
from time import ticks_add, ticks_diff, ticks_ms, ticks_us
from micropython import const

from common import wire
from common.clock import Every
from common.log import log
from common.node import Node
from motor import tune
from motor.drive import command_of_duty
from motor.learned_file import LearnedFile
from motor.units import FULL, MILLI, speed_from_mm_s, speed_from_pulses_s, speed_to_m_s

START = const(0)
IDLE = const(1)
DRIVE = const(2)
ERROR = const(3)
TUNE = const(4)
STATE_NAMES = ("START", "IDLE", "DRIVE", "ERROR", "TUNE")

_GAIN_KEYS = ("p", "i", "d", "i_clamp", "antiwindup")
_NOTICE_PER_MILLE = const(20)  # a learned speed that moved by 2 % is news (status, flash)
_NOTICE_MS = const(1000)  # ... published at most this often
_QUIET_AFTER_MIN_MS = const(20)  # two of the controller's 100 Hz set points


class MotorNode(Node):
    kind = "motor"

    def __init__(self, config, channels, enable_pin, link, wdt=None):
        Node.__init__(self, config, link)
        self.motion = config["motion"]
        self.channels = channels
        self._enable_pin = enable_pin
        self.wdt = wdt
        self.state = START
        self.homed = False
        self.homing = False
        self.halted = None  # why motion stands still (stop, link_timeout, link_lost), or None
        now = ticks_ms()
        tick_ms = channels[0].tick_ms
        self._tick = Every(tick_ms, now)
        self._last_tick_ms = None
        self._tick_n = 0
        self._position_every = channels[0].position_every
        self._telemetry = Every(1000 // self.motion["state_hz"], now)
        # DRIVE with a stale downlink: quiet telemetry (publish_telemetry)
        self._quiet_after_ms = max(self._telemetry.period_ms, _QUIET_AFTER_MIN_MS)
        self._quiet_every = Every(1000 // self.motion["quiet_state_hz"], now)
        self._quiet_k = 0  # the channel whose P_Controller_State goes out next when quiet
        self._heard_ms = now  # the last set point or command from the host
        self._status_every = Every(self.motion["status_ms"], now)
        self._notice_every = Every(_NOTICE_MS, now)
        self.drift_mp = [None for _ in channels]  # count at the end stop at the last re-home
        self._learned = LearnedFile(self.motion["learned_file"])
        self._load_learned()
        self._published_speeds = self._speeds()  # as the last status said
        self._saved_speeds = self._published_speeds  # as on the flash
        self._since_ms = now  # start of homing / tune; time of the last valid set point
        self._seq = 0
        self._responses = [tune.StepResponse() for _ in channels]
        self._tune_command = 0
        self._tune_duty = 0
        self._rehoming = False  # homed before: the next homing measures the drift
        # newest_only: under a backlog only the newest set point counts (SPEC §9.3)
        self.handle(self.prefix + "/setpoints", self._on_setpoints, newest_only=True)
        self._topics = []  # per channel: P state, V state, tune
        for ch in channels:
            m = "%s/M%d/" % (self.prefix, ch.motor)
            self.handle(m + "P_Controller_Setting", self._setting(ch, "position"))
            self.handle(m + "V_Controller_Setting", self._setting(ch, "velocity"))
            self._topics.append((m + "P_Controller_State", m + "V_Controller_State", m + "tune"))
        self.command("home", self._cmd_home)
        self.command("idle", self._cmd_idle)
        self.command("drive", self._cmd_drive)
        self.command("stop", self._cmd_stop)
        self.command("tune", self._cmd_tune)
        self.command("reset", self._cmd_reset)
        link.on_down = self._on_link_down
        link.before_block = self._before_connect
        self._drives(False)
        log("motor", "%s boots in START, legs %s" % (self.name, [c.motor for c in channels]))

    # -- the loop --------------------------------------------------------------------------
    def poll(self):
        """Service the link, run a control tick when due; returns ms until the next one."""
        now = ticks_ms()
        self.link.poll(now)
        if self._tick.due(now):
            self.control_tick(ticks_us(), now)
            self._uptime.update(now)
            self.publish_telemetry(now)
            if self._status_every.due(now):
                self.publish_status()
            elif self._notice_every.due(now) and self._changed(self._published_speeds):
                self.publish_status()
        self._feed()
        return self._tick.wait_ms(ticks_ms())

    def shutdown(self):
        """Drives off (enable low, PWM off), whatever the state."""
        self._drives(False)

    def control_tick(self, now_us, now_ms):
        chs = self.channels
        # the time since the last tick: one that came late (the loop was held up) must move
        # the position model on by all of it, or it snaps the next edge to the wrong boundary
        last = self._last_tick_ms
        dt = chs[0].tick_ms if last is None else ticks_diff(now_ms, last)
        self._last_tick_ms = now_ms
        for ch in chs:
            ch.sense(now_us, dt)
        st = self.state
        if st == ERROR:
            return
        limit = self.motion["edge_fault_limit"]
        for ch in chs:
            if ch.est.faults_since_home > limit:
                self._fail(
                    "hall",
                    "M%d: %d hall edges contradicted the model since homing"
                    % (ch.motor, ch.est.faults_since_home),
                )
                return
        if st == START:
            if self.homing:
                self._homing_step(now_ms)
            return
        for ch in chs:
            if ch.stalled:
                self._fail(
                    "stall", "M%d driven with no hall edge for %d ms" % (ch.motor, ch.driven_ms)
                )
                return
        if self.halted is not None:
            return  # channels stand still (stop() when halted)
        if st == TUNE:
            self._tune_step(now_us, now_ms)
            return
        if st == DRIVE and ticks_diff(now_ms, self._since_ms) > self.motion["link_timeout_ms"]:
            self._halt("link_timeout")
            self.report(
                "setpoints",
                "no valid set point for %d ms: legs stopped, send drive"
                % self.motion["link_timeout_ms"],
            )
            return
        self._tick_n += 1
        if self._tick_n >= self._position_every:
            self._tick_n = 0
            for ch in chs:
                ch.position_step()
        for ch in chs:
            ch.speed_step()

    # -- states ----------------------------------------------------------------------------
    def _enter(self, state):
        if state != self.state:
            log("motor", "%s -> %s" % (STATE_NAMES[self.state], STATE_NAMES[state]))
        self.state = state
        self._tick_n = 0
        self.publish_status()

    def _drives(self, on):
        self._enable_pin.value(1 if on else 0)
        for ch in self.channels:
            ch.enable(on)

    def _homing_step(self, now_ms):
        done = True
        for ch in self.channels:
            if ch.homing:
                if ch.stalled:  # no edge while retracting: the mechanical end (SPEC §3)
                    ch.homing = False
                    k = self.channels.index(ch)
                    if self._rehoming:  # the count there is the drift since the last homing
                        self.drift_mp[k] = ch.position_mp
                    ch.zero()
                    ch.stop()
                else:
                    ch.apply(-self._home_command)
                    done = False
        if done:
            self.homing = False
            self.homed = True
            log("motor", "homed; %s" % self._speeds_text())
            self._park()
            self._save_learned()
        elif ticks_diff(now_ms, self._since_ms) > self.motion["home_timeout_ms"]:
            self._fail(
                "homing_timeout",
                "hall edges did not stop within %d ms of retracting"
                % self.motion["home_timeout_ms"],
            )

    def _park(self):
        for ch in self.channels:
            ch.hold(self.motion["park"])
        self.halted = None
        self._enter(IDLE)

    def _halt(self, reason):
        self.halted = reason
        for ch in self.channels:
            ch.stop()
        self.publish_status()

    def _fail(self, fault, detail):
        """ERROR: drives disabled at once; only reset leaves it (SPEC §3)."""
        self._drives(False)
        self.homing = False
        for ch in self.channels:
            ch.homing = False
        self.fault = fault
        log("motor", "ERROR %s: %s" % (fault, detail))
        self._enter(ERROR)
        self.report("fault", fault + ": " + detail, force=True)

    def _tune_step(self, now_us, now_ms):
        done = ticks_diff(now_ms, self._since_ms) >= self.motion["tune_ms"]
        for k, ch in enumerate(self.channels):
            rec = self._responses[k]
            # moving out: two edges per pitch; sampled at whole pitches only (the hall's
            # duty cancels), i.e. when the last edge was an even one
            e = ch.hall.edges
            if not e & 1:
                rec.record(ch.hall.last_us, e >> 1)
            if ch.count >= ch.soft_max - self.motion["tune_margin"] or rec.full():
                done = True
            ch.apply(self._tune_command)
        if done:
            for ch in self.channels:
                ch.stop()
            self._publish_tune()
            self._park()

    def _publish_tune(self):
        step = self._tune_command / FULL
        for k, ch in enumerate(self.channels):
            rec = self._responses[k]
            try:
                r = tune.analyse(rec.t_us, rec.count, rec.n, step)
                r["duty"] = self._tune_duty
                r["samples"] = rec.n
                # the step ran outwards: its final speed over the command is the speed at
                # full command extending
                ch.est.set_full_speed(speed_from_mm_s(r["Ks"] * 1000), None)
                ch.est.set_lag(int(r["Tg"] * 16000 + 0.5))  # and its lag
                log("tune", "M%d %s" % (ch.motor, r))
            except ValueError as e:
                r = {"error": str(e), "samples": rec.n}
                self.report("tune", "M%d: %s" % (ch.motor, e))
            self.link.publish(self._topics[k][2], json.dumps(r))
        self._save_learned(force=True)

    # -- commands (SPEC §9.2); each returns None when done, or why it was refused ---------
    def _cmd_home(self, d):
        if self.state == ERROR:
            return "in ERROR: send reset first"
        if self.state == TUNE:
            return "tuning: send stop first"
        self._drives(True)  # (every channel's stall watch starts afresh: Channel.enable)
        for ch in self.channels:
            ch.homing = True
            ch.est.faults_since_home = 0  # a new homing run: its own edge faults only
        self._rehoming = self.homed or self._rehoming
        self.homing = True
        self.homed = False
        self.halted = None
        self._home_command = int(self.motion["home_speed"] * FULL)
        self._since_ms = ticks_ms()
        self._enter(START)

    def _cmd_idle(self, d):
        if self.state == ERROR:
            return "in ERROR: send reset first"
        if not self.homed:
            return "not homed: send home first"
        self._park()

    def _cmd_drive(self, d):
        if self.state not in (IDLE, DRIVE):
            return "drive needs IDLE (homed and parked), state is " + STATE_NAMES[self.state]
        for ch in self.channels:  # hold still until the first set point
            ch.hold_mp(ch.position_mp)
        self._save_learned()
        self.halted = None
        self._since_ms = ticks_ms()
        self._enter(DRIVE)

    def _cmd_stop(self, d):
        if self.state == ERROR:
            return None  # already disabled
        if self.state == START:
            self.homing = False
            for ch in self.channels:
                ch.homing = False
                ch.stop()
            self.publish_status()
            return None
        if self.state == TUNE:
            self._park()
        self._halt("stop")

    def _cmd_tune(self, d):
        if self.state != IDLE or self.halted is not None:
            return "tune needs IDLE and parked, state is " + STATE_NAMES[self.state]
        duty = wire.number(d.get("duty", self.motion["tune_duty"]), "duty", 10, 90)
        self._tune_command = command_of_duty(duty)
        self._tune_duty = duty
        if self._tune_command <= 0:
            return "duty 10 % is standstill: no step"
        self._since_ms = ticks_ms()
        for k, ch in enumerate(self.channels):
            self._responses[k].start(ticks_us(), ch.hall.edges)
        self._enter(TUNE)

    def _cmd_reset(self, d):
        if self.state != ERROR:
            return "reset leaves ERROR only; state is " + STATE_NAMES[self.state]
        self.fault = None
        self._rehoming = self.homed or self._rehoming  # the next homing measures the drift
        self.homed = False
        self.halted = None
        for ch in self.channels:
            ch.est.faults_since_home = 0  # acknowledged: homing starts afresh
        self._enter(START)

    # -- messages --------------------------------------------------------------------------
    def _on_cmd(self, msg):
        self._heard_ms = ticks_ms()  # the downlink is alive (publish_telemetry)
        Node._on_cmd(self, msg)

    def _on_setpoints(self, msg):
        self._heard_ms = ticks_ms()
        # One pose (SPEC §9.3): all six legs' entries are checked, not only this board's, so
        # every board refuses the same messages and the platform never takes half a pose.
        # The soft range is the platform's (each board checks against its own copy of it).
        d = wire.decode(msg)
        wire.only(d, ("stamp", "set_point", "set_point_dot"), "setpoints")
        sp = wire.numbers(d.get("set_point"), "set_point", 6)
        spd = d.get("set_point_dot")
        if spd is not None:
            wire.numbers(spd, "set_point_dot", 6)
        stamp_ms = None
        if "stamp" in d:
            stamp_ms = int(wire.number(d["stamp"], "stamp", -1e10, 1e10) * 1000 + 0.5)
        ch0 = self.channels[0]
        for k in range(6):
            self._check_target(ch0, sp[k], "set_point[%d]" % k)
            if spd is not None:
                wire.number(spd[k], "set_point_dot[%d]" % k, -1000, 1000)
        targets = [
            self._check_target(ch, sp[ch.motor - 1], "set_point[%d]" % (ch.motor - 1))
            for ch in self.channels
        ]  # each leg's own range too, before any is applied
        for k, ch in enumerate(self.channels):
            self._set_target(ch, targets[k], spd[ch.motor - 1] if spd is not None else 0, stamp_ms)

    def _setting(self, ch, loop):
        def handle(msg):
            d = wire.decode(msg)
            keys = _GAIN_KEYS + ("set_point",) if loop == "position" else _GAIN_KEYS
            wire.only(d, keys, "M%d %s setting" % (ch.motor, loop))
            g = {}
            for k in _GAIN_KEYS:
                if k in d:
                    if k == "antiwindup":
                        g[k] = wire.flag(d[k], k)
                    else:
                        g[k] = float(wire.number(d[k], k, 0, 1e6))
            target = None
            if "set_point" in d:
                target = self._check_target(ch, d["set_point"], "set_point")
            ch.set_gains(loop, g)
            if target is not None:
                self._set_target(ch, target, 0, None)

        return handle

    def _check_target(self, ch, x, name):
        """A set point in pulses: finite and inside the soft range, or ValueError (§9.3)."""
        return wire.number(x, name, ch.soft_min, ch.soft_max)

    def _set_target(self, ch, pulses, pulses_s, stamp_ms):
        if self.state != DRIVE:
            return  # valid, but only DRIVE follows set points
        ch.follow(int(pulses * MILLI + 0.5), speed_from_pulses_s(pulses_s), stamp_ms)
        self._since_ms = ticks_ms()

    def _on_link_down(self):
        if self.state == DRIVE and self.halted is None:
            self._halt("link_lost")

    def standstill(self):
        # the loop guard (common/guard.py), from a soft timer while the loop is held
        self._before_block()

    def on_loop_held(self, held_ms):
        if self.state in (DRIVE, TUNE) and self.halted is None:
            self._halt("loop_held")  # motion resumes only on a new drive command
        Node.on_loop_held(self, held_ms)

    def _before_connect(self):
        # The connect attempt may block up to ~1 s (docs/WIFI.md): legs still, and the
        # watchdog's whole timeout for it.
        self._before_block()
        self._feed()

    def _feed(self):
        if self.wdt is not None:
            self.wdt.feed()

    def _before_block(self):
        # The link is about to make a call that may block (connect): no leg may keep moving.
        if self.state != ERROR:
            for ch in self.channels:
                if ch.enabled:
                    ch.apply(0)

    # -- publishing ------------------------------------------------------------------------
    def update_refused(self):
        if self.state in (DRIVE, TUNE):
            return "the board is in %s: stop it first" % STATE_NAMES[self.state]
        return None

    def state_name(self):
        return STATE_NAMES[self.state]

    def status(self):
        d = Node.status(self)
        d["halted"] = self.halted
        d["homed"] = self.homed
        legs = {}
        for k, ch in enumerate(self.channels):
            drift = self.drift_mp[k]
            legs[str(ch.motor)] = {
                "v_out_mm_s": ch.est.v_out / 10,
                "v_in_mm_s": ch.est.v_in / 10,
                "lag_ms": ch.est.lag16 / 16,
                "hall_duty": ch.est.grid.high_mp / 1000,
                "drift_pulses": None if drift is None else drift / MILLI,
                "edge_faults": ch.est.edge_faults,
            }
        d["legs"] = legs
        self._published_speeds = self._speeds()
        return d

    # -- what the board learned (motor/estimator.py), on its flash ---------------------------
    def _speeds(self):
        return [(ch.est.v_out, ch.est.v_in, ch.est.lag16) for ch in self.channels]

    def _speeds_text(self):
        return ", ".join(
            "M%d out %.1f in %.1f mm/s, lag %.1f ms"
            % (ch.motor, ch.est.v_out / 10, ch.est.v_in / 10, ch.est.lag16 / 16)
            for ch in self.channels
        )

    def _changed(self, before):
        """Whether a learned speed or lag moved by more than _NOTICE_PER_MILLE since
        `before`."""
        now = self._speeds()
        for k in range(len(now)):
            for j in (0, 1, 2):
                a = before[k][j]
                b = now[k][j]
                if abs(b - a) * 1000 > _NOTICE_PER_MILLE * a:
                    return True
        return False

    def _load_learned(self):
        stored = self._learned.load([ch.motor for ch in self.channels])
        for ch in self.channels:
            v = stored.get(ch.motor)
            if v is not None:
                ch.est.set_full_speed(speed_from_mm_s(v[0]), speed_from_mm_s(v[1]))
                if v[2] is not None:
                    ch.est.set_lag(int(v[2] * 16 + 0.5))
        if stored:
            log("motor", "learned speeds from %s: %s" % (self._learned.path, self._speeds_text()))

    def _save_learned(self, force=False):
        if not force and not self._changed(self._saved_speeds):
            return
        speeds = {}
        for ch in self.channels:
            speeds[ch.motor] = (ch.est.v_out / 10, ch.est.v_in / 10, ch.est.lag16 / 16)
        self._feed()  # a flash write may erase sectors: up to ~1 s (docs/WIFI.md)
        try:
            self._learned.save(speeds)
            self._saved_speeds = self._speeds()
        except OSError as e:
            self.report("learned", "cannot write %s: %s" % (self._learned.path, e))
        self._feed()

    def downlink_stale(self, now_ms):
        """DRIVE, and no set point or command from the host for more than one state period
        (at least _QUIET_AFTER_MIN_MS): a WiFi gap, or the controller holding."""
        return self.state == DRIVE and ticks_diff(now_ms, self._heard_ms) > self._quiet_after_ms

    def publish_telemetry(self, now_ms):
        """P/V_Controller_State at state_hz; while the downlink is stale (downlink_stale),
        quiet: one channel's P_Controller_State at a time, in turn, at quiet_state_hz.
        In a two-way WiFi gap lwIP keeps what the board sends in its 4380-byte window
        (docs/WIFI_PROFILES.md); once the window is full nothing goes out after the gap to
        earn the three duplicate ACKs of a fast retransmit, and the uplink stays silent
        until lwIP's timer, 1.0-1.5 s. At full rate (4 x ~345 bytes per state period) that
        takes 60-160 ms. Quiet at 6 Hz, a boat's longest gap (500 ms) costs one full period,
        three quiet messages and, past link_timeout_ms, the halt's status and error: about
        3100 bytes, room for three more after the gap; the heartbeat (SPEC §9.3 rule 7)
        still comes every 167 ms, and the full rate is back at the next set point."""
        if self.downlink_stale(now_ms):
            self._telemetry.at(now_ms)  # the full rate at once when the downlink is back
            if self._quiet_every.due(now_ms):
                k = self._quiet_k
                self._quiet_k = (k + 1) % len(self.channels)
                self.publish_state(k)
            return
        self._quiet_every.at(ticks_add(now_ms, self._quiet_every.period_ms))
        if self._telemetry.due(now_ms):
            self.publish_state()

    def publish_state(self, only=None):
        """Both loops' states of every channel; only=k: channel k's P_Controller_State."""
        if not self.link.connected:
            return
        self._seq += 1
        stamp = self._uptime.ms / 1000
        state = STATE_NAMES[self.state]
        for k, ch in enumerate(self.channels):
            if only is not None and k != only:
                continue
            p_topic, v_topic, _ = self._topics[k]
            pg = ch.gains["position"]
            vg = ch.gains["velocity"]
            head = '{"header": {"seq": %d, "stamp": %.3f, "frame_id": "M%d"}' % (
                self._seq,
                stamp,
                ch.motor,
            )
            self.link.publish(
                p_topic,
                head
                + _STATE
                % (
                    ch.set_point_mp / MILLI,
                    ch.position_mp / MILLI,
                    speed_to_m_s(ch.speed),
                    (ch.set_point_mp - ch.position_mp) / MILLI,
                    ch.position_pid.ta_ms / 1000,
                    speed_to_m_s(ch.speed_set),
                    pg["p"],
                    pg["i"],
                    pg["d"],
                    pg["i_clamp"],
                    "true" if pg["antiwindup"] else "false",
                    state,
                ),
            )
            if only is not None:
                continue
            self.link.publish(
                v_topic,
                head
                + _STATE
                % (
                    speed_to_m_s(ch.speed_set),
                    speed_to_m_s(ch.speed),
                    speed_to_m_s(ch.accel),
                    speed_to_m_s(ch.speed_set - ch.speed),
                    ch.speed_pid.ta_ms / 1000,
                    ch.command / 100,
                    vg["p"],
                    vg["i"],
                    vg["d"],
                    vg["i_clamp"],
                    "true" if vg["antiwindup"] else "false",
                    state,
                ),
            )


# control_msgs/JointControllerState after the header (SPEC §9.2). Position loop: set_point
# (as commanded; the loop's target moves on from it between set points), process_value,
# error = set_point - process_value in pulses, process_value_dot in m/s, command = speed set point (m/s).
# Velocity loop: m/s, command in % of full speed (negative = retract).
_STATE = (
    ', "set_point": %.3f, "process_value": %.3f, "process_value_dot": %.4f, '
    '"error": %.3f, "time_step": %.3f, "command": %.4f, "p": %g, "i": %g, "d": %g, '
    '"i_clamp": %g, "antiwindup": %s, "state": "%s"}'
)
