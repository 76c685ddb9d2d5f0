"""The README's demo (tools/dev/demo.py, run by ./demo) end to end: embedded broker, the whole
emulated platform in real time (three motor boards, the IMU board, the controller), start-up
-> homing -> parking -> 5 s of compensation -> stop -> figures and the PNG.

No timed assertions: on a loaded machine the figures vary; they are only checked to be there
and to make sense."""

import os
import re
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NUM = r"(-?[\d.]+|nan)"
# the run kept up with real time: IMU -> PWM latency p50 within this (about 20 ms by design).
# A host starved by other jobs delivers the set points late (p50 0.2-1.6 s measured), and
# then the ratio says nothing about the code: the lockstep tests judge the compensation.
KEPT_UP_MS = 150.0


def test_demo_runs_the_platform_and_prints_the_figures(tmp_path):
    env = dict(os.environ)
    env["PYTHONPATH"] = ROOT + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    png = tmp_path / "run.png"
    try:
        r = subprocess.run(
            [sys.executable, "-m", "tools.dev.demo", "--seconds", "5", "--plot", str(png)],
            cwd=str(tmp_path),
            env=env,
            stdin=subprocess.DEVNULL,
            capture_output=True,
            text=True,
            timeout=150,
        )
    except subprocess.TimeoutExpired as e:
        raise AssertionError(
            "demo did not end within 150 s; output so far:\n%s\n%s" % (e.stdout, e.stderr)
        ) from None
    out = r.stdout + r.stderr
    assert r.returncode == 0, "demo exited %d:\n%s" % (r.returncode, out)
    # the sequence, as the controller and the boards report it
    for state in ("HOMING", "PARKING", "DRIVE", "STOPPED"):
        assert "-> %s" % state in r.stdout, (state, out)
    for node in ("motor1", "motor2", "motor3"):
        assert re.search(r"^%s\s+\| .*IDLE -> DRIVE" % node, r.stdout, re.M), (node, out)
    assert re.search(r"^imu\s+\| .*BNO055 configured", r.stdout, re.M), out
    assert re.search(r"^controller \| DRIVE .*boat r .*headroom", r.stdout, re.M), out
    # the figures
    summary = "\n".join(line for line in r.stdout.splitlines() if "summary:" in line)
    m = re.search(r"boat tilt\s+rms %s° +peak %s°" % (NUM, NUM), summary)
    assert m and 0.5 < float(m.group(1)) <= float(m.group(2)) < 10, summary
    m = re.search(r"platform tilt rms %s° +peak %s°" % (NUM, NUM), summary)
    assert m and 0 <= float(m.group(1)) <= float(m.group(2)), summary
    m = re.search(r"compensation ratio %s" % NUM, summary)
    assert m, summary
    ratio = float(m.group(1))
    m = re.search(r"peak leg speed used %s mm/s" % NUM, summary)
    assert m and 0 < float(m.group(1)) < 200, summary
    m = re.search(
        r"latency IMU sample -> PWM update p50 %s ms +p99 %s ms +\((\d+) pairs\)" % (NUM, NUM),
        summary,
    )
    assert m and 0 < float(m.group(1)) <= float(m.group(2)) and int(m.group(3)) > 100, summary
    assert ratio <= 1, summary
    if float(m.group(1)) < KEPT_UP_MS:  # a loose guard: the platform moved against the boat
        assert ratio > 0, summary
    m = re.search(r"messages (\d+)/s", summary)
    assert m and int(m.group(1)) > 100, summary
    assert "board errors 0" in summary, summary
    assert "Traceback" not in out, out
    # the plot
    assert png.exists() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", out
    assert png.stat().st_size > 10000
    assert "plot written to %s" % png in r.stdout, out
    # the recording, by default beside the plot's default name, in the working directory
    mcap = tmp_path / "demo-platform.mcap"
    assert "recording written to %s" % mcap in r.stdout, out
    from mcap.reader import make_reader

    with open(mcap, "rb") as f:
        summary = make_reader(f).get_summary()
    counts = summary.statistics.channel_message_counts
    topics = {c.topic: counts.get(c.id, 0) for c in summary.channels.values()}
    # the demo's IMU board runs AMG (the controller's own estimate): its raw stream, and the
    # estimate the controller publishes
    for topic in (
        "stewart/imu/raw",
        "stewart/controller/attitude",
        "stewart/setpoints",
        "/platform/pose",
        "/tf",
        "/scene",
        "/truth",
    ):
        assert topics.get(topic, 0) > 0, (topic, topics)
