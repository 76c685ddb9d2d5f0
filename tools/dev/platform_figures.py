"""The figures of a real-time platform run, from the files its board processes wrote.

The boards (`python -m host_emulator.run ... --epoch-ns E`) share one time base: emulator
time 0 is the time.monotonic_ns() reading E, and the sea is read at that same time. Files:

- motor board `--trace FILE`: JSON lines [t_us, [x_mm_A, x_mm_B]] every 10 ms, the actuators'
  extensions (leg length = the leg's length at its end stop as built + x/1000;
  host_emulator.build);
- IMU board `--probe FILE`: ["sample", stamp, t_us] (the read of the sample published with
  header.stamp = stamp); motor board `--probe FILE`: ["pwm", stamp, t_us] (the control tick
  that wrote the PWM after taking in the set point with that stamp).

Ground truth, as host_emulator.platform.Truth does it in lockstep: the six leg lengths
interpolated from the three traces onto a common grid, forward kinematics (warm-started from
the previous pose) for the platform's pose on the base, the boat's rotation from the same sea
(same kind, same seed) at t = t_us/1e6, the platform in the world = boat · rot_xyz(pose
angles); tilt = the angle of a body's z axis from the vertical.

    rows = truth_rows(make_sea("sine"), {(1, 2): trace1, (3, 4): trace2, (5, 6): trace3},
                      t0_s, t1_s)
    fig = figures(rows, latency_ms(probe_files))
    plot(rows, "demo-platform.png")
"""

import bisect
import json
import math


from host_emulator import probes
from host_emulator.build import Build
from host_emulator.platform import figures, ground_truth
from tools.geometry import kinematics as K
from tools.rig.recording.plot import plot_tilt as plot  # the rig's plot (a recording's too)

__all__ = ["read_jsonl", "truth_rows", "latency_ms", "figures", "plot", "format_figures"]
# figures() is host_emulator.platform's: the same figures in lockstep and in real time


def read_jsonl(path):
    """The JSON lines of `path` ([] if missing); a cut-off last line is skipped."""
    out = []
    try:
        f = open(path)
    except FileNotFoundError:
        return out
    with f:
        for line in f:
            try:
                out.append(json.loads(line))
            except ValueError:
                pass  # the writer was killed mid-line
    return out


def _interp(ts, xs, t):
    """Linear interpolation of samples (ts ascending) at t; None outside [ts[0], ts[-1]]."""
    if not ts or t < ts[0] or t > ts[-1]:
        return None
    i = bisect.bisect_left(ts, t)
    if ts[i] == t or i == 0:
        return xs[i]
    t0, t1 = ts[i - 1], ts[i]
    a = (t - t0) / (t1 - t0)
    return [x0 + a * (x1 - x0) for x0, x1 in zip(xs[i - 1], xs[i])]


def truth_rows(sea, traces, t0_s, t1_s, every_s=0.01, build=None):
    """Ground truth on a grid t0_s, t0_s + every_s, ... ≤ t1_s (emulator seconds) where all
    traces have data. traces: {(leg_a, leg_b): [[t_us, [x_a, x_b]], ...]} covering legs 1..6;
    build: the platform as built (host_emulator.build.Build; None: as designed).
    Rows: dicts t, boat_roll, boat_pitch, boat_tilt, plat_roll, plat_pitch, plat_tilt (°),
    leg_speed (mm/s: the largest |dx/dt| of the six legs over the grid step), fk_ok."""
    series = []  # (legs, ts_s, xs)
    for legs, rows in traces.items():
        rows = sorted((r for r in rows if isinstance(r, list) and len(r) == 2), key=lambda r: r[0])
        series.append((tuple(legs), [r[0] / 1e6 for r in rows], [r[1] for r in rows]))
    got = sorted(leg for legs, _, _ in series for leg in legs)
    if got != [1, 2, 3, 4, 5, 6]:
        raise ValueError("the traces must cover legs 1..6 once each, got %s" % got)
    build = build or Build.designed()
    pose = K.HOME
    out = []
    prev = None  # (t, x_mm[6])
    n = int(math.floor((t1_s - t0_s) / every_s + 1e-9)) + 1
    for k in range(max(n, 0)):
        t = t0_s + k * every_s
        x = [None] * 6
        for legs, ts, xs in series:
            v = _interp(ts, xs, t)
            if v is None:
                break
            for leg, xi in zip(legs, v):
                x[leg - 1] = xi
        if any(xi is None for xi in x):
            prev = None
            continue
        row, pose = ground_truth(sea, t, build.lengths(x), pose, build)
        speed = 0.0
        if prev is not None and t > prev[0]:
            speed = max(abs(a - b) for a, b in zip(x, prev[1])) / (t - prev[0])
        prev = (t, x)
        row["leg_speed"] = speed
        out.append(row)
    return out


def latency_ms(events, t0_s=None, t1_s=None):
    """IMU sample -> PWM update latencies (ms) from probe events (["sample"|"pwm", stamp,
    t_us], any order, any number of files concatenated), paired by probes.Latency: one per
    PWM event whose stamp was sampled, for samples read within [t0_s, t1_s] (emulator s;
    None: no bound)."""
    pairs = probes.Latency()
    for e in events:
        if len(e) == 3 and e[0] == "sample":
            t = e[2]
            if (t0_s is None or t >= t0_s * 1e6) and (t1_s is None or t <= t1_s * 1e6):
                pairs(*e)
    for e in events:
        if len(e) == 3 and e[0] == "pwm":
            pairs(*e)
    return pairs.ms


def residual_figures(measured, rows):
    """The residual measured (the top IMU's tilt of the top plate: (t s, °) pairs, the
    controller's residual.py) against the true one (ground-truth rows, nearest in time):
    their means and the rms of their difference (°)."""
    ts = [r["t"] for r in rows]
    pairs = []
    for t, tilt in measured:
        i = bisect.bisect_left(ts, t)
        if 0 < i < len(ts) or (i == 0 and ts and ts[0] == t):
            j = i if i < len(ts) and abs(ts[i] - t) < abs(ts[i - 1] - t) else i - 1
            pairs.append((tilt, rows[j]["plat_tilt"]))
    if not pairs:
        return {"measured_samples": 0}
    n = len(pairs)
    return {
        "measured_samples": n,
        "measured_tilt_mean_deg": sum(m for m, _ in pairs) / n,
        "true_tilt_mean_deg": sum(t for _, t in pairs) / n,
        "measured_error_rms_deg": math.sqrt(sum((m - t) ** 2 for m, t in pairs) / n),
    }


def format_figures(f):
    """The figures as summary lines (each starts with "summary:")."""
    lines = [
        "summary: %.1f s of compensation measured (ground truth every 10 ms: %s)"
        % (
            f["seconds"],
            "forward kinematics of the traced legs, boat from the sea"
            + ("" if not f.get("fk_failures") else "; %d FK failures" % f["fk_failures"]),
        ),
        "summary: boat tilt     rms %.3f°  peak %.3f°"
        % (f["boat_tilt_rms_deg"], f["boat_tilt_peak_deg"]),
        "summary: platform tilt rms %.3f°  peak %.3f°"
        % (f["platform_tilt_rms_deg"], f["platform_tilt_peak_deg"]),
        "summary: compensation ratio %.3f  (1 - rms platform / rms boat)" % f["ratio"],
        "summary: peak leg speed used %.1f mm/s" % f["peak_leg_speed_mm_s"],
        "summary: latency IMU sample -> PWM update p50 %.1f ms  p99 %.1f ms  (%d pairs)"
        % (f["latency_p50_ms"], f["latency_p99_ms"], f["latency_samples"]),
    ]
    if f.get("measured_samples"):
        lines.append(
            "summary: top plate tilt measured (top IMU) mean %.3f°, true mean %.3f°, "
            "their difference rms %.3f° (%d samples)"
            % (
                f["measured_tilt_mean_deg"],
                f["true_tilt_mean_deg"],
                f["measured_error_rms_deg"],
                f["measured_samples"],
            )
        )
    if "messages_per_s" in f:
        lines.append(
            "summary: messages %.0f/s through the broker at the controller "
            "(%.0f/s received, %.0f/s sent)"
            % (f["messages_per_s"], f["received_per_s"], f["sent_per_s"])
        )
    return lines
