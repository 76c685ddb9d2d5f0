"""Plot a run from its recording: the PNG of a run on any rig, real or emulated.

    python -m tools.rig.recording.plot RUN.mcap [--out RUN.png] [--title TEXT]

Four panels against time (from the first set point, the start of DRIVE): the boat's tilt (from
the IMU) and the platform's (the boat's rotation × the forward kinematics of the legs' counts:
what real hardware can know); the residual tilt (and, with a top IMU, the residual measured:
/residual/measured, the top plate's tilt as that IMU reads it); each leg's set point against
its position (stewart/setpoints vs P_Controller_State process_value); the controller's
measured round trip and lead (stewart/controller/status) and, from a `record` beside the
controller, the time from an IMU sample's arrival to its set points' (host and broker). An
emulated run's recording also carries the ground truth (/truth: the actuator models through
forward kinematics, the boat from the sea): the plot shows it beside the FK of the counts.
The spans the controller held the legs still (a gap in a stream, ridden through or not: its
holds on stewart/controller/error) are shaded in every panel.

`plot_tilt(rows, path, title)` is the figure of ground-truth rows that ./demo writes
(tools/dev/platform_figures.py uses it).
"""

import argparse
import json
import os
import sys

from matplotlib.figure import Figure

from tools.rig.recording import channels as C
from tools.rig.recording.replay import messages, metadata


def plot_tilt(rows, path, title=None):
    """A PNG from ground-truth rows (host_emulator.platform): boat tilt and platform tilt
    against time (top), roll and pitch (bottom)."""
    t = [r["t"] - rows[0]["t"] for r in rows] if rows else []
    fig = Figure(figsize=(10, 6.5))
    a, b = fig.subplots(2, 1, sharex=True)
    a.plot(t, [r["boat_tilt"] for r in rows], label="boat tilt", color="tab:blue")
    a.plot(t, [r["plat_tilt"] for r in rows], label="platform tilt", color="tab:red")
    a.set_ylabel("tilt from vertical (°)")
    a.legend(loc="upper right")
    a.grid(True, alpha=0.3)
    if title:
        a.set_title(title)
    b.plot(t, [r["boat_roll"] for r in rows], label="boat roll", color="tab:blue", lw=0.8)
    b.plot(t, [r["boat_pitch"] for r in rows], label="boat pitch", color="tab:cyan", lw=0.8)
    b.plot(t, [r["plat_roll"] for r in rows], label="platform roll", color="tab:red", lw=0.8)
    b.plot(t, [r["plat_pitch"] for r in rows], label="platform pitch", color="tab:orange", lw=0.8)
    b.set_xlabel("time in compensation (s)")
    b.set_ylabel("attitude in the world (°)")
    b.legend(loc="upper right", ncol=4, fontsize="small")
    b.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    return path


class Series:
    """What the plot needs from a recording, as lists of (t s, value...)."""

    def __init__(self):
        self.attitude = []  # (t, boat tilt, platform tilt or None)
        self.truth = []  # (t, boat tilt, platform tilt)
        self.measured = []  # (t, top plate tilt): the top IMU's (/residual/measured)
        self.setpoints = []  # (t, [6])
        self.position = {leg: [] for leg in range(1, 7)}  # (t, process_value)
        self.status = []  # (t, rtt_ms, lead_ms)
        self.host_latency = []  # (t, ms): IMU message in -> set points out
        self.holds = []  # (start, end) the controller held the legs still
        self.t0 = None


def read_series(paths, prefix="stewart"):
    if isinstance(paths, str):
        paths = [paths]
    meta = metadata(paths)
    cfg = json.loads(meta.get("controller", {}).get("config", "{}"))
    # inside the controller a set point goes out at the time its IMU sample came in (the tap
    # holds the clock per call): the host latency is only seen by a recorder beside it
    beside = meta.get("clock", {}).get("source") != "controller"
    prefix = cfg.get("prefix", prefix) + "/"
    s = Series()
    imu_in = {}  # header stamp (rounded as the set points carry it) -> log time
    first = None
    for topic, _, t_ns, data in messages(paths):
        t = t_ns / 1e9
        first = t if first is None else first
        if topic == C.ATTITUDE.topic:
            d = json.loads(data)
            s.attitude.append((t, d["boat"]["tilt"], (d.get("platform") or {}).get("tilt")))
        elif topic == C.TRUTH.topic:
            d = json.loads(data)
            s.truth.append((t, d["boat_tilt"], d["plat_tilt"]))
        elif topic == C.RESIDUAL.topic:
            d = json.loads(data)
            if d.get("measured") and isinstance(d.get("tilt_deg"), (int, float)):
                s.measured.append((t, d["tilt_deg"]))
        elif not topic.startswith(prefix):
            continue
        else:
            sub = topic[len(prefix) :]
            if sub == "imu":
                st = (json.loads(data).get("header") or {}).get("stamp")
                if isinstance(st, (int, float)):
                    imu_in[round(st, 4)] = t
            elif sub == "setpoints":
                d = json.loads(data)
                if s.t0 is None:
                    s.t0 = t
                s.setpoints.append((t, d["set_point"]))
                t_in = imu_in.pop(d.get("stamp"), None)
                if t_in is not None and beside:
                    s.host_latency.append((t, 1000 * (t - t_in)))
            elif sub.endswith("/P_Controller_State") and sub.startswith("M"):
                d = json.loads(data)
                try:
                    s.position[int(sub[1 : sub.index("/")])].append((t, d["process_value"]))
                except (KeyError, ValueError):
                    pass
            elif sub == "controller/status":
                d = json.loads(data)
                s.status.append((t, d.get("rtt_ms"), d.get("lead_ms")))
            elif sub == "controller/error":
                held = (json.loads(data).get("hold") or {}).get("held_s")
                if isinstance(held, (int, float)):  # a hold's end: it began held_s before
                    s.holds.append((t - held, t))
    if s.t0 is None:
        s.t0 = first or 0.0
    return s


def plot_recording(paths, out, title=None):
    """The four panels (module text) of a recording into the PNG `out`; returns out."""
    s = read_series(paths)
    t0 = s.t0
    fig = Figure(figsize=(10, 11))
    a, b, c, d = fig.subplots(4, 1, sharex=True)

    def tt(rows):
        return [r[0] - t0 for r in rows]

    def drive(rows):  # from the first set point on: before it the legs home (counts relative)
        return [r for r in rows if r[0] >= t0]

    s.attitude, s.truth, s.host_latency, s.status, s.measured = (
        drive(x) for x in (s.attitude, s.truth, s.host_latency, s.status, s.measured)
    )
    s.position = {leg: drive(x) for leg, x in s.position.items()}

    att = [r for r in s.attitude if r[2] is not None]

    def truth(ax, label):  # the platform's tilt as emulated, where the recording has it
        if s.truth:
            ax.plot(
                tt(s.truth), [r[2] for r in s.truth], label=label, color="black", lw=0.8, ls="--"
            )

    a.plot(tt(s.attitude), [r[1] for r in s.attitude], label="boat tilt (IMU)", color="tab:blue")
    a.plot(
        tt(att),
        [r[2] for r in att],
        label="platform tilt (IMU × FK of the counts)",
        color="tab:red",
    )
    truth(a, "platform tilt (ground truth)")
    a.set_ylabel("tilt from vertical (°)")
    a.legend(loc="upper right", fontsize="small")
    if title:
        a.set_title(title)
    b.plot(tt(att), [r[2] for r in att], label="residual (FK of the counts)", color="tab:red")
    truth(b, "residual (ground truth)")
    if s.measured:
        b.plot(
            tt(s.measured),
            [r[1] for r in s.measured],
            label="residual (measured: the top IMU)",
            color="tab:green",
            lw=0.8,
        )
    b.set_ylabel("residual tilt (°)")
    b.legend(loc="upper right", fontsize="small")
    colours = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown"]
    for leg in range(1, 7):
        col = colours[leg - 1]
        c.plot(
            tt(s.setpoints),
            [r[1][leg - 1] for r in s.setpoints],
            color=col,
            lw=0.8,
            label="M%d set point" % leg,
        )
        pos = s.position[leg]
        c.plot(tt(pos), [r[1] for r in pos], color=col, lw=0.8, ls=":", label="M%d position" % leg)
    c.set_ylabel("leg (pulses)")
    c.legend(loc="upper right", ncol=6, fontsize="x-small")
    if s.host_latency:
        d.plot(
            tt(s.host_latency),
            [r[1] for r in s.host_latency],
            ".",
            ms=1.5,
            color="tab:gray",
            label="IMU in → set points back, at the recorder",
        )
    rtt = [r for r in s.status if r[1] is not None]
    d.plot(tt(rtt), [r[1] for r in rtt], color="tab:blue", label="round trip (controller)")
    d.plot(tt(s.status), [r[2] for r in s.status], color="tab:green", label="lead")
    d.set_ylabel("ms")
    d.set_xlabel("time since the first set point (s)")
    d.legend(loc="upper right", fontsize="small")
    for ax in (a, b, c, d):
        ax.grid(True, alpha=0.3)
        for k, (start, end) in enumerate(s.holds):
            ax.axvspan(
                start - t0,
                end - t0,
                color="tab:red",
                alpha=0.12,
                label="held still (a gap)" if k == 0 and ax is a else None,
            )
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(
        prog="stewart plot", description="Plot a run from its MCAP recording."
    )
    ap.add_argument("run", nargs="+", help="the run's MCAP file(s), rotated parts in order")
    ap.add_argument("--out", help="the PNG (default: the first file's name with .png)")
    ap.add_argument("--title")
    args = ap.parse_args(argv)
    out = args.out or os.path.splitext(args.run[0])[0] + ".png"
    plot_recording(args.run, out, args.title or os.path.basename(args.run[0]))
    print("plot: written to %s" % os.path.abspath(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
