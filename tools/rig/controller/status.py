"""The controller's status: event rates, the status dict (retained on
<prefix>/controller/status and handed to on_status) and its one-line text for the CLI."""

import collections

from tools.geometry import kinematics as K
from tools.geometry import limiter as L
from tools.rig.controller.law import DEG
from tools.rig.controller.residual import not_measured
from tools.rig.controller.states import State

RATE_WINDOW_S = 0.5  # rates are counts over at least this long


class Rates:
    """Events counted by name (imu, setpoints, hold, limited, bad_imu), as rates per second
    over the last window of at least RATE_WINDOW_S."""

    def __init__(self, now):
        self._counts = collections.Counter()
        self._since = now
        self._rates = {}

    def count(self, name, n=1):
        self._counts[name] += n

    def rates(self, now):
        span = now - self._since
        if span >= RATE_WINDOW_S:
            self._rates = {k: v / span for k, v in self._counts.items()}
            self._counts.clear()
            self._since = now
        return self._rates


def status_of(ctl, now):
    """The status dict of a PlatformController at host time `now`."""
    rates = ctl.rates.rates(now)
    rtt = ctl.rtt()
    d = {
        "state": str(ctl.state),
        "reason": ctl.reason,
        "t": round(now, 3),
        "in_state_s": round(now - ctl.since, 3),
        "boards": {
            b.node: (b.status or {}).get("state") if (b.status or {}).get("online") else "offline"
            for b in ctl.motors + [ctl.imu] + ([ctl.top] if ctl.top is not None else [])
        },
        "predict": ctl.cfg["predict"],
        "feed_forward": ctl.cfg["feed_forward"],
        "heave": ctl.cfg["heave"],
        "lift": ctl.cfg["lift"],
        "centre": ctl.cfg["centre"],
        "reference": ctl.cfg["reference"],
        "lead_ms": round(ctl.law.lead * 1000, 1) if ctl.cfg["predict"] else 0.0,
        "rtt_ms": None if rtt is None else round(rtt * 1000, 1),
        "imu_hz": round(rates.get("imu" if ctl.attitude.source == "chip" else "imu/raw", 0.0), 1),
        "attitude": ctl.attitude.status(),
        "setpoints_hz": round(rates.get("setpoints", 0.0), 1),
        "hold_hz": round(rates.get("hold", 0.0), 1),
        "bridged_hz": round(rates.get("bridged", 0.0), 1),
        "limited_hz": round(rates.get("limited", 0.0), 1),
        "imu_gaps": ctl.imu_gaps,
        "holding": ctl.holding,
        "board_gaps": ctl.board_gaps,
        "last_hold": ctl.last_hold,
        "worst_silence_ms": ctl.heartbeats.worst_ms(),
        "speed_budget_mm_s": [round(v * 1000, 1) for v in L.speed_budget(ctl.law.v_max)],
        "leg_speed_budget_mm_s": [
            [round(o * 1000, 1), round(i * 1000, 1)] for o, i in zip(*L.leg_budgets(ctl.law.v_max))
        ],
    }
    if ctl.gap is not None:
        d["hold"] = dict(
            ctl.gap.summary(now),
            phase="stopped" if ctl.gap.drive_at is None else "driving again",
            confirmed=sorted(ctl.gap.confirmed),
        )
    q = ctl.last_q
    if q is not None:
        r, p, y = K.quat_to_rpy(q)
        d["boat_deg"] = {
            "roll": round(r / DEG, 3),
            "pitch": round(p / DEG, 3),
            "yaw": round(y / DEG, 3),
        }
    d["calibration"] = ctl.calibration_note
    d["plate_correction"] = ctl.law.correction.degrees()
    d["residual"] = not_measured() if ctl.residual is None else ctl.residual.report(now)
    if ctl.trim is not None:
        d["trim"] = ctl.trim.report(ctl.residual, now)
    if ctl.mount_yaw is not None:
        d["mount_yaw"] = ctl.mount_yaw.report(ctl.residual.force_fresh(now))
    cmd = ctl.last_cmd
    if cmd is not None and ctl.state in (State.DRIVE, State.STOPPED, State.ABORTED):
        pose = cmd.pose
        hr = cmd.headroom
        i = min(range(6), key=lambda k: hr[k])
        d["pose"] = {
            "x_mm": round(pose[0] * 1000, 2),
            "y_mm": round(pose[1] * 1000, 2),
            "z_mm": round(pose[2] * 1000, 2),
            "phi_deg": round(pose[3] / DEG, 3),
            "theta_deg": round(pose[4] / DEG, 3),
            "psi_deg": round(pose[5] / DEG, 3),
        }
        d["headroom_pulses"] = [round(x, 1) for x in hr]
        d["headroom_min"] = round(hr[i], 1)
        d["headroom_leg"] = i + 1
        d["s"] = round(cmd.s, 4)
        d["u"] = round(cmd.u, 4)
        d["ramp"] = round(cmd.ramp, 3)
        d["heave_mm"] = round(cmd.heave * 1000, 2)
        d["lift_mm"] = round(cmd.lift * 1000, 2)
        d["heading_ref_deg"] = round(K.quat_to_rpy(ctl.law.reference())[2] / DEG, 2)
        d["turn_rate_deg_s"] = round(ctl.law.turn_rate / DEG, 2)
        d["set_point"] = [round(x, 2) for x in cmd.set_point]
    if ctl.errors:
        t, node, err = ctl.errors[-1]
        d["last_board_error"] = "%s: %s" % (node, err)
    return d


def format_status(d):
    """One line of a status dict."""
    out = ["%-11s %6.1fs" % (d["state"], d.get("in_state_s", 0.0))]
    if d.get("reason"):
        out.append(d["reason"])
    b = d.get("boat_deg")
    if b:
        out.append("boat r %+5.2f p %+5.2f y %+6.2f°" % (b["roll"], b["pitch"], b["yaw"]))
    p = d.get("pose")
    if p:
        out.append(
            "cmd φ %+5.2f θ %+5.2f ψ %+6.2f° z %6.1f mm"
            % (p["phi_deg"], p["theta_deg"], p["psi_deg"], p["z_mm"])
        )
        out.append("headroom %.1f p (leg %d)" % (d["headroom_min"], d["headroom_leg"]))
        out.append("s %.3f u %.3f" % (d["s"], d["u"]))
    res = d.get("residual") or {}
    if res.get("measured"):
        out.append("top tilt %.3f° (mean %.3f°)" % (res["tilt_deg"], res["mean_tilt_deg"]))
    trim = d.get("trim")
    if trim:
        out.append(
            "trim %s"
            % (
                "FROZEN: " + trim["frozen"]
                if trim["frozen"]
                else "%+.3f %+.3f°" % (trim["roll_deg"], trim["pitch_deg"])
            )
        )
    yaw = d.get("mount_yaw")
    if yaw:
        out.append(
            "imu yaw %s"
            % ("FROZEN: " + yaw["frozen"] if yaw["frozen"] else "%+.3f°" % yaw["yaw_deg"])
        )
    out.append("imu %.0f/s sp %.0f/s" % (d["imu_hz"], d["setpoints_hz"]))
    if d.get("hold_hz"):
        out.append("HOLD %.0f/s" % d["hold_hz"])
    if d.get("bridged_hz"):
        out.append("bridged %.0f/s" % d["bridged_hz"])
    if d.get("rtt_ms") is not None:
        out.append("rtt %.0f ms" % d["rtt_ms"])
    out.append("lead %.0f ms" % d["lead_ms"])
    if d["state"] not in (State.DRIVE,):
        out.append(" ".join("%s:%s" % kv for kv in d["boards"].items()))
    if d["state"] in (State.STOPPED, State.ABORTED) and d.get("worst_silence_ms"):
        out.append(
            "longest silence in DRIVE "
            + " ".join("%s %.0f ms" % kv for kv in d["worst_silence_ms"].items())
        )
    h = d.get("hold")
    if h:
        out.append("HELD %.2f s (%s, %s)" % (h["held_s"], h["why"], h["phase"]))
    if d.get("imu_gaps"):
        out.append("IMU gaps held %d" % d["imu_gaps"])
    if d.get("board_gaps"):
        out.append("board gaps ridden through %d" % d["board_gaps"])
    return " | ".join(out)
