"""The README's demo (tools/demo.py, run by ./demo) end to end: embedded broker, an emulated
motor board and the IMU board in real time, home -> IDLE -> drive -> 3 s of set points -> stop
-> summary."""

import os
import re
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_demo_runs_and_prints_summary():
    env = dict(os.environ)
    env["PYTHONPATH"] = ROOT + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    try:
        r = subprocess.run([sys.executable, "-m", "tools.demo", "--seconds", "3"], cwd=ROOT,
                           env=env, stdin=subprocess.DEVNULL, capture_output=True, text=True,
                           timeout=90)
    except subprocess.TimeoutExpired as e:
        raise AssertionError("demo did not end within 90 s; output so far:\n%s\n%s"
                             % (e.stdout, e.stderr)) from None
    out = r.stdout + r.stderr
    assert r.returncode == 0, "demo exited %d:\n%s" % (r.returncode, out)
    summary = [line for line in r.stdout.splitlines() if "summary:" in line]
    assert summary, "no summary line:\n" + out
    assert re.search(r"M1 rms [\d.]+ pulses \([\d.]+ mm\), max [\d.]+ pulses", summary[0]), summary
    assert re.search(r"M2 rms [\d.]+ pulses", summary[0]), summary
    assert "errors seen 0" in summary[0], summary
    assert "board | " in r.stdout, "the board's console is not shown:\n" + out
    imu = [line for line in summary if "IMU board" in line]
    assert imu and re.search(r"IMU board \d+ stewart/imu messages", imu[0]), summary
    assert int(re.search(r"IMU board (\d+) stewart/imu", imu[0]).group(1)) > 100  # 3 s at 100 Hz
    assert "imu   | " in r.stdout and "BNO055 configured" in r.stdout, out
