"""The controller's holds in DRIVE (SPEC §9.3 rule 7): every leg stands still through a gap in
a stream, and the run resumes on its own once every stream is back.

Below the bounds nothing is held: a board's stream silent for up to `heartbeat_s` (0.25 s)
or the IMU's for up to `imu_hold_s` (0.2 s) is a WiFi spike (the boat profile's 50-200 ms,
docs/WIFI_PROFILES.md), and the set points keep going out. A board whose uplink is late but
whose downlink flows follows them; one whose downlink lapsed past its `link_timeout_ms`
(300) stops its own legs (SPEC §9.3 rule 2) and reports it when it is heard again. A hold
(a stop of every leg) costs up to twice the boat's tilt while it lasts, the rearm and the
ramp: it is kept for what a spike is not.

A gap begins when a motor board's P_Controller_State stream has been silent for more than
`heartbeat_s`, a board reports that its own link stopped its legs (`halted` "link_timeout"
or "link_lost": its downlink fell silent), or the IMU stream has been silent for more than
`imu_hold_s` (the controller has nothing to compensate with). Then:
    hold     {"cmd": "stop"} to every motor board: each one stands still at once (its drives
             ramp down over slew_ms, the ESCON's lag); the legs' reported positions go out as
             the set point (zero speed) every `hold_every_s` (0.02 s): a stopped board takes
             them as no motion, and its downlink keeps carrying data, so that TCP repairs a
             loss there by fast retransmit once the air is back (docs/WIFI_PROFILES.md)
    rearm    once every motor board's stream and the IMU's are fresh again and each board
             reported each of its legs since the hold began (a board's stream is quiet
             after a gap, one leg at a time, until a set point reaches it: its first
             message makes it fresh while its other leg's last report is from before the
             gap, and holding that drove the leg back to it), {"cmd": "drive"}
             to every motor board (a board leaves a halt only on a new drive), again every
             `rearm_every_s` to one that has not confirmed it, and the legs' reported
             positions as the set point (zero speed) every `hold_every_s`, so that no board
             times out while the others confirm
    resume   every board confirmed (a status in DRIVE, not halted, after it was seen halted
             in this gap: its statuses come in order, so that one was sent after our drive)
             and reported its legs since: the control law ramps from where the legs stand to
             the compensating pose over `resume_ramp_s` (0.3 s)
    abort    a motor board's part of the gap lasted more than `ride_through_s` (2 s) from its
             first silent board's last heartbeat, or the IMU silent for more than
             `imu_abort_s` (2 s); a board in ERROR, offline, rebooted (its uptime went back)
             or no longer homed aborts at once, in a gap as ever (sequencer.py's checks)
`ride_through_s` at or below `heartbeat_s` turns the boards' ride-through off: a silent
board aborts (an IMU gap is still held up to imu_abort_s).
Each hold is reported on <prefix>/controller/error (when it began: which stream and why;
when it ended: `hold` {boards, why, held_s, ended}: how long every leg was held) and in the
status (`hold` while it lasts, `imu_gaps`, `board_gaps`, `last_hold`).
"""

import math

from tools.geometry import kinematics as K

HALTED_BY_LINK = ("link_timeout", "link_lost")  # a board's own link rule stopped its legs


class BoardGap:
    """One gap: from the first stream's silence until every board drives again."""

    def __init__(self, since, began):
        self.since = since  # host time of the first silent stream's last message
        self.began = began  # host time the controller began to hold
        self.board_since = None  # ... of the first silent (or halted) motor board's
        self.causes = {}  # node -> why (its first cause in this gap)
        self.halted_seen = set()  # boards seen halted in this gap (our stop, their timeout)
        self.confirmed = {}  # node -> host time its status showed the drive taken
        self.drive_at = None  # host time the first drive went out (all fresh), or None
        self.last_drive = {}  # node -> host time of its last drive command
        self.held = None  # the set point held (where the legs stood; again once all fresh)
        self.last_hold = None

    def add(self, node, why, since, motor=True):
        """Stream `node` silent (or halted) since host time `since`: a cause of this gap."""
        self.causes.setdefault(node, why)
        if motor and self.board_since is None:
            self.board_since = since

    def text(self):
        return ", ".join("%s %s" % kv for kv in sorted(self.causes.items()))

    def on_status(self, node, st, now):
        """A motor board's status in this gap: a halt un-confirms it; DRIVE and not halted
        after a halt seen confirms our drive."""
        if st.get("halted"):
            self.halted_seen.add(node)
            self.confirmed.pop(node, None)
        elif st.get("state") == "DRIVE" and node in self.halted_seen and self.drive_at is not None:
            self.confirmed.setdefault(node, now)

    def summary(self, now):
        return {
            "boards": sorted(self.causes),
            "why": self.text(),
            "held_s": round(now - self.since, 3),
        }


def where_the_legs_stand(ctl):
    """The set point to hold: each leg's last reported position (its P_Controller_State
    process_value), within the soft range; the last set point where none came. Not the
    last set point itself: without new set points each board's target ran on with the
    set point's speed (_FOLLOW_MS, channel.py) and the leg stood past it, so holding the
    last set point drove every leg back by up to 2 pulses (40 mm/s, 300 ms to still)."""
    held = []
    for leg in range(1, 7):
        sp = ctl.last_sent[0][leg - 1]
        st = ctl.p_state.get(leg)
        pv = st[1].get("process_value") if st is not None else None
        if isinstance(pv, (int, float)) and math.isfinite(pv):
            sp = min(max(float(pv), K.SOFT_MIN), K.SOFT_MAX)
        held.append(sp)
    return held


def _send_held(ctl, held, now, last):
    """The held set point (zero speed), if `hold_every_s` has passed since `last`; returns
    when it was last sent."""
    if last is None or now - last >= ctl.cfg["hold_every_s"]:
        ctl._send_setpoints(held, [0.0] * 6, now, now)
        ctl.rates.count("hold")
        return now
    return last


# -- below the IMU's bound: predicted on --------------------------------------------------------
class Lateness:
    """How much later than usual an IMU sample comes: its host arrival less its stamp,
    against the least of that seen (the clocks' offset and the quickest hop; let creep up
    by CREEP so that the clocks' drift does not accumulate); under `imu_late_s` none."""

    CREEP = 1e-4  # s per s: a crystal's 100 ppm

    def __init__(self):
        self.offset = None  # least (arrival - stamp) seen, s
        self.at = None  # host time of the last update

    def ahead(self, stamp, now, cfg):
        if stamp is None:
            return 0.0
        d = now - stamp
        if self.offset is None or d < self.offset:
            self.offset = d
        else:
            self.offset += self.CREEP * (now - self.at)
        self.at = now
        late = d - self.offset
        return min(late, cfg["imu_hold_s"]) if late > cfg["imu_late_s"] else 0.0


def bridge_imu_silence(ctl, now, silent):
    """The IMU silent past `imu_late_s` but not past `imu_hold_s` (a WiFi spike on its
    station): a set point every `nominal_dt` from the last sample predicted on by the
    silence (law.bridge), so that the legs move on instead of standing at the last one."""
    c = ctl.cfg
    if not c["imu_bridge"] or silent <= c["imu_late_s"] or ctl.last_sent is None:
        return
    dt = now - ctl.last_sent[1]
    if dt < c["nominal_dt"]:
        return
    cmd = ctl.law.bridge(silent, dt)
    if cmd is None:
        return
    ctl.last_cmd = cmd
    dot = cmd.set_point_dot if c["feed_forward"] else None
    ctl._send_setpoints(cmd.set_point, dot, now, now)
    ctl.rates.count("bridged")


# -- the gap ----------------------------------------------------------------------------------
def rides_through(cfg):
    return cfg["ride_through_s"] > cfg["heartbeat_s"]


def begin_gap(ctl, b, why, since):
    """Board `b`'s stream is silent (since host time `since`), or a motor board halted by
    its link: hold every leg still, every motor board stopped. In a gap already, `b` joins
    its causes."""
    now = ctl.now()
    motor = b.kind == "motor"
    g = ctl.gap
    if g is not None:
        g.add(b.node, why, min(since, now), motor)
        return
    g = ctl.gap = BoardGap(min(since, now), now)
    g.add(b.node, why, g.since, motor)
    g.held = where_the_legs_stand(ctl)
    if b.status and b.status.get("halted"):
        g.halted_seen.add(b.node)
    if not motor:
        ctl.imu_gaps += 1
    for m in ctl.motors:
        ctl.command(m, "stop")
    ctl.event(
        "hold",
        "%s %s: every leg held still (stopped), resuming when every board is back" % (b.node, why),
        boards=[b.node],
    )
    ctl.report()


def gap_poll(ctl, now):
    """In a gap: abort past the bound; drive again once every stream is fresh; resume once
    every board took it."""
    c = ctl.cfg
    g = ctl.gap
    beats = ctl.heartbeats
    if g.board_since is not None and now - g.board_since > c["ride_through_s"]:
        return ctl.abort(
            "%s for %.2f s in DRIVE, past the ride-through (%g s): "
            "no P_Controller_State (power lost, WiFi, hung?)"
            % (g.text(), now - g.board_since, c["ride_through_s"])
        )
    imu_silent = beats.silent(ctl.imu.node, now)
    if imu_silent > c["imu_abort_s"]:
        return ctl.abort("no IMU data for %.2f s in DRIVE" % imu_silent)
    fresh = imu_silent <= c["imu_hold_s"] and all(
        beats.silent(b.node, now) <= c["heartbeat_s"] and _reported_since(ctl, b, g.began)
        for b in ctl.motors
    )
    if g.drive_at is None:
        if not fresh:
            # the held set point goes on meanwhile (the boards stopped take it as no
            # motion): each board's downlink keeps carrying data, so the broker's TCP
            # repairs a loss in a gap by fast retransmit once the air is back, not by its
            # timer (200 ms, then 400 ms later ...; docs/WIFI_PROFILES.md)
            g.last_hold = _send_held(ctl, g.held, now, g.last_hold)
            return None
        g.drive_at = now
        g.held = where_the_legs_stand(ctl)
        # sent again before the drive: a board handles the newest set point a poll read
        # after that poll's commands (common/link.py, newest-only topics), so the one it
        # takes with the drive is this one, not the one held from reports from before the
        # legs stood (that drove them off where the drive holds them)
        g.last_hold = _send_held(ctl, g.held, now, None)
    for b in ctl.motors:
        if (
            b.node not in g.confirmed
            and now - g.last_drive.get(b.node, -math.inf) >= c["rearm_every_s"]
        ):
            g.last_drive[b.node] = now
            ctl.command(b, "drive")
    g.last_hold = _send_held(ctl, g.held, now, g.last_hold)  # no board times out meanwhile
    if fresh and _confirmed(ctl, g):
        _resume_from_gap(ctl, now)
    return None


def _reported_since(ctl, b, t):
    """Motor board `b` reported each of its legs (P_Controller_State) since host time t."""
    for leg in b.legs:
        e = ctl.p_state.get(leg)
        if e is None or e[0] < t:
            return False
    return True


def _confirmed(ctl, g):
    """Every motor board took the drive and reported each of its legs since."""
    for b in ctl.motors:
        t = g.confirmed.get(b.node)
        if t is None or not _reported_since(ctl, b, t):
            return False
    return True


def _resume_from_gap(ctl, now):
    g = ctl.gap
    stood = where_the_legs_stand(ctl)
    ctl.gap = None
    if g.board_since is not None:
        ctl.board_gaps += 1
    ctl.last_hold = dict(g.summary(now), ended="resumed")
    ctl.law.start(K.lengths_from_pulses(stood), ramp_s=ctl.cfg["resume_ramp_s"])
    ctl.last_sent = (stood, now)
    ctl.event(
        "hold",
        "%s: every board back after %.2f s held still: resuming with a %g s ramp"
        % (g.text(), now - g.since, ctl.cfg["resume_ramp_s"]),
        hold=ctl.last_hold,
    )
    ctl.report()
