"""The README's pictures, regenerated: a run of the whole emulated platform, its plot and a
render of its recording.

    .venv/bin/python -m tools.dev.figures [--seconds 20] [--out docs/images]
    .venv/bin/python -m tools.dev.figures --mcap RUN.mcap --out DIR     render a recording

The run is what `./demo` runs (the four boards' firmware, the platform controller, the recorder
inside it, the thesis' sine sea, the actuators' seeded spread) on the lockstep emulator's virtual
clock instead of in real time: the pictures come out the same on any machine, however loaded
(seed 1, 10 ms WiFi hops). Writes into --out:
    demo-plot.png         the demo's plot of the run (boat and platform tilt against time, from
                          the emulator's ground truth: tools/rig/recording/plot.py plot_tilt)
    recording.png         a render of the run's MCAP recording with matplotlib, in the manner
                          of the Foxglove layout (tools/rig/recording/stewart-layout.json): the
                          3D model at the moment of the boat's largest tilt after the ramp-in
                          (the base on the boat, the six legs, the platform, from
                          /platform/pose and the IMU's orientation), boat against platform tilt
                          (/attitude), and each leg's set point against its position.
                          Foxglove itself is a desktop or web application, not a library: this
                          is not a screenshot of it.
"""

import argparse
import contextlib
import io
import json
import math
import pathlib
import sys
import tempfile

from matplotlib.figure import Figure

from host_emulator import sea
from host_emulator.platform import Platform
from tools.geometry import kinematics as K
from tools.rig.controller import PlatformController
from tools.rig.recording import channels as C
from tools.rig.recording import record as R
from tools.rig.recording.plot import plot_tilt, read_series
from tools.rig.recording.replay import messages
from tools.rig.recording.sinks import McapSink
from tools.rig.recording.tap import ControllerTap

ROOT = pathlib.Path(__file__).resolve().parents[2]
SEED = 1
HOP_MS = 10  # each way: 20 ms end to end, IMU -> host -> motor board
SETTLE_S = 2.0  # the controller's ramp-in: the 3D model's moment is chosen after it
WINDOW_S = 8.0  # the plots' time window before the 3D model's moment, as a Foxglove plot scrolls
BASE_COLOUR, PLATFORM_COLOUR, LEG_COLOUR, BOAT_COLOUR = "0.35", "tab:red", "tab:orange", "tab:blue"


def lockstep_run(seconds, mcap, seed=SEED):
    """The whole platform in lockstep, recorded into `mcap` from inside the controller (as
    ./demo records); the ground-truth rows of `seconds` of compensation."""
    rec = R.Recorder([McapSink(str(mcap))])
    tap = ControllerTap(rec, base_ns=0)
    with contextlib.redirect_stdout(io.StringIO()):
        p = Platform(
            sea.SineSea(),
            tap.wrap(lambda pub, now: PlatformController(pub, now, {})),
            hop_ms=HOP_MS,
            seed=seed,
        )
        try:
            p.start()
            p.measure(seconds)
            return list(p.truth.rows)
        finally:
            p.close()
            rec.close()


def poses(path):
    """[(t s, pose (x, y, z, phi, theta, psi), boat rotation, set points, positions)] at
    each /platform/pose, with the IMU's last orientation before it."""
    out, boat = [], None
    for topic, _, t_ns, data in messages([str(path)]):
        if topic.endswith("/imu") and not topic.startswith("/"):
            o = json.loads(data).get("orientation")
            if o:
                boat = K.quat_to_matrix(K.quat_normalize(K.quat_from_msg(o)))
        elif topic == C.POSE.topic and boat is not None:
            d = json.loads(data)
            pose = tuple(d[k] for k in ("x", "y", "z", "phi", "theta", "psi"))
            out.append((t_ns / 1e9, pose, boat))
    return out


def _world(boat, v):
    return K.mat_vec(boat, v)


def draw_model(ax, pose, boat):
    """Base (on the boat), legs and platform in the world frame."""
    r = K.rot_xyz(pose[3], pose[4], pose[5])
    base = [_world(boat, b) for b in K.B]
    top = [_world(boat, tuple(pose[i] + q for i, q in enumerate(K.mat_vec(r, p)))) for p in K.P]

    def ring(points, colour, label):
        xs, ys, zs = zip(*(points + points[:1]))
        ax.plot(xs, ys, zs, color=colour, lw=2.5, label=label)

    deck = [_world(boat, (0.6 * math.cos(a), 0.6 * math.sin(a), 0.0)) for a in _circle(36)]
    xs, ys, zs = zip(*(deck + deck[:1]))
    ax.plot(xs, ys, zs, color=BOAT_COLOUR, lw=1, ls="--", label="boat deck")
    ring(_polygon(base), BASE_COLOUR, "base")
    ring(_polygon(top), PLATFORM_COLOUR, "platform")
    for k, (b, p) in enumerate(zip(base, top)):
        ax.plot(*zip(b, p), color=LEG_COLOUR, lw=2, label="legs" if k == 0 else None)
    level = [(0.3 * math.cos(a), 0.3 * math.sin(a), _mean_z(top)) for a in _circle(36)]
    xs, ys, zs = zip(*(level + level[:1]))
    ax.plot(xs, ys, zs, color="0.6", lw=0.8, ls=":", label="level")
    ax.set_xlim(-0.6, 0.6)
    ax.set_ylim(-0.6, 0.6)
    ax.set_zlim(0.0, 1.3)
    ax.set_box_aspect((1.2, 1.2, 1.3))
    ax.view_init(elev=12, azim=-60)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.legend(loc="upper left", fontsize="small")


def _circle(n):
    return [2 * math.pi * k / n for k in range(n)]


def _mean_z(points):
    return sum(p[2] for p in points) / len(points)


def _polygon(points):
    """The joints in the order of their angle about the centre (a ring, not a star)."""
    return sorted(points, key=lambda p: math.atan2(p[1], p[0]))


def render(mcap, png, title):
    series = read_series(str(mcap))
    frames = [f for f in poses(mcap) if f[0] >= series.t0 + SETTLE_S]
    if not frames:
        raise SystemExit("figures: %s has no /platform/pose in DRIVE" % mcap)
    t, pose, boat = max(frames, key=lambda f: C.tilt_deg(f[2]))
    fig = Figure(figsize=(13, 7))
    grid = fig.add_gridspec(2, 2, width_ratios=(1.1, 1.4))
    ax = fig.add_subplot(grid[:, 0], projection="3d")
    draw_model(ax, pose, boat)
    ax.set_title(
        "3D model at t = %.1f s: boat tilt %.2f°, platform %.2f°"
        % (
            t - series.t0,
            C.tilt_deg(boat),
            C.tilt_deg(K.mat_mul(boat, K.rot_xyz(pose[3], pose[4], pose[5]))),
        ),
        fontsize="medium",
    )
    a = fig.add_subplot(grid[0, 1])
    att = [(x - series.t0, b, p) for x, b, p in series.attitude if x >= series.t0 and p is not None]
    a.plot([x for x, _, _ in att], [b for _, b, _ in att], color=BOAT_COLOUR, label="boat tilt")
    a.plot(
        [x for x, _, _ in att], [p for _, _, p in att], color=PLATFORM_COLOUR, label="platform tilt"
    )
    a.axvline(t - series.t0, color="0.5", lw=0.8, ls=":")
    a.set_xlim(max(0.0, t - series.t0 - WINDOW_S), t - series.t0 + 1.0)
    a.set_ylabel("tilt from vertical (°), /attitude")
    a.legend(loc="upper right", fontsize="small")
    a.grid(True, alpha=0.3)
    b = fig.add_subplot(grid[1, 1], sharex=a)
    for leg in range(1, 7):
        pts = [(x - series.t0, v) for x, v in series.position[leg] if x >= series.t0]
        b.plot([x for x, _ in pts], [v for _, v in pts], lw=1, label="M%d position" % leg)
    sp = [(x - series.t0, v) for x, v in series.setpoints]
    for leg in range(6):
        b.plot(
            [x for x, _ in sp],
            [v[leg] for _, v in sp],
            lw=0.6,
            ls="--",
            color="0.4",
            label="set points" if leg == 0 else None,
        )
    b.set_xlabel("time in compensation (s)")
    b.set_ylabel("leg (hall pulses)")
    b.legend(loc="upper right", ncol=4, fontsize="x-small")
    b.grid(True, alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(png, dpi=90)
    return png


def main(argv=None):
    ap = argparse.ArgumentParser(
        prog="python -m tools.dev.figures", description=__doc__.split("\n\n")[0]
    )
    ap.add_argument("--seconds", type=float, default=20.0, help="compensation recorded, s")
    ap.add_argument("--out", help="where the files go (default: docs/images)")
    ap.add_argument("--mcap", help="only render this recording (no run, no plot)")
    args = ap.parse_args(argv)
    out = pathlib.Path(args.out) if args.out else ROOT / "docs" / "images"
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="figures-") as tmp:
        mcap = pathlib.Path(args.mcap) if args.mcap else pathlib.Path(tmp) / "run.mcap"
        if not args.mcap:
            rows = lockstep_run(args.seconds, mcap)
            plot_tilt(
                rows,
                str(out / "demo-plot.png"),
                "Emulated platform, sine sea, lockstep (seed %d, %d ms end to end): ground truth"
                % (SEED, 2 * HOP_MS),
            )
        render(
            mcap,
            out / "recording.png",
            "A render of the run's MCAP recording (matplotlib; not Foxglove)",
        )
    print("figures written to %s" % out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
