"""The firmware's control logic is MicroPython, and it behaves the same there and under CPython.

Each scenario in tests/vm runs unchanged twice: in the genuine MicroPython VM (tools.dev.mpvm, the
npm WebAssembly port) and under CPython with the host emulator (a subprocess of the venv's
python, so the emulator's sys.modules patching stays out of this process). Both print one JSON
line; the control path is integer-only, so the two must be exactly equal. Hand-checked
expectations on top make the tests fail if both were wrong the same way.

tests/vm/vclock.py hides the one difference (the clock); tests/vm/fakehw.py is the hardware.
"""

import json
import re
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from tools.dev import mpvm

REPO = Path(__file__).resolve().parent.parent
VM_DIR = REPO / "tests" / "vm"
PATHS = {"/lib": "firmware", "/vm": "tests/vm"}
SCENARIOS = ("scn_pid.py", "scn_duty.py", "scn_hall.py", "scn_node.py", "scn_imu.py")
_VENV_PY = REPO / ".venv" / "bin" / "python"
PYTHON = str(_VENV_PY) if _VENV_PY.exists() else sys.executable
TIMEOUT = 60


def _result(out, where):
    """(the JSON result, the other lines: the firmware's log, "<ticks_ms> <tag> <text>")."""
    lines = [ln for ln in out.splitlines() if ln.startswith("{")]
    assert len(lines) == 1, "%s: expected one JSON line, got:\n%s" % (where, out)
    return json.loads(lines[0]), [ln for ln in out.splitlines() if not ln.startswith("{")]


def _in_vm(name):
    out = mpvm.run((VM_DIR / name).read_text(), paths=PATHS, timeout=TIMEOUT)
    return _result(out, "VM " + name)


def _in_cpython(name):
    p = subprocess.run(
        [PYTHON, str(VM_DIR / name)], cwd=REPO, capture_output=True, text=True, timeout=TIMEOUT
    )
    assert p.returncode == 0, "CPython %s failed:\n%s%s" % (name, p.stdout, p.stderr)
    return _result(p.stdout, "CPython " + name)


@pytest.fixture(scope="module")
def runs():
    """All scenarios in both interpreters, started at once (each a process of its own)."""
    with ThreadPoolExecutor(max_workers=2 * len(SCENARIOS)) as pool:
        futures = {
            (name, where): pool.submit(fn, name)
            for name in SCENARIOS
            for where, fn in (("vm", _in_vm), ("cpython", _in_cpython))
        }
        for f in futures.values():
            f.exception()  # wait; a failure is raised by the test that needs it
    return futures


def _both(runs, name):
    vm = dict(runs[(name, "vm")].result()[0])
    cpy = dict(runs[(name, "cpython")].result()[0])
    assert vm.pop("impl") == "micropython"
    assert cpy.pop("impl") == "cpython"
    return vm, cpy


@pytest.mark.parametrize("name", SCENARIOS)
def test_same_in_vm_and_cpython(runs, name):
    vm, cpy = _both(runs, name)
    diff = sorted(k for k in set(vm) | set(cpy) if vm.get(k) != cpy.get(k))
    assert vm == cpy, "%s differs between the VM and CPython in %s" % (name, diff)
    # the firmware's console log too, time stamps included
    assert runs[(name, "vm")].result()[1] == runs[(name, "cpython")].result()[1]


# -- (a) PID ------------------------------------------------------------------------------------
def _clamp(x, lim):
    return max(-lim, min(lim, x))


def test_pid_expectations(runs):
    r, _ = _both(runs, "scn_pid.py")
    sets = r["sets"]
    errors = r["errors"]
    # P only, 2.5: exactly round-half-up of 2.5·e, inputs clamped before saturating
    assert sets["p_only"]["y"] == [_clamp((5 * e + 1) // 2, 10000) for e in errors]
    assert sets["p_only"]["y"][:4] == [0, 3, -2, 13]
    # I only, i·Ta = 1: the output is the running sum of e, clamped to i_clamp (antiwindup) ...
    acc, want = 0, []
    for e in [300] * 10 + [-300] * 20:
        acc = _clamp(acc + e, 2000)
        want.append(acc)
    assert sets["i_only_clamped"]["y"] == want
    assert sets["i_only_clamped"]["y"][10] == 1700  # unwinds at once from the clamp
    # ... or to y_max without antiwindup (i_clamp ignored)
    acc, want = 0, []
    for e in [3000] * 6 + [-3000] * 10:
        acc = _clamp(acc + e, 10000)
        want.append(acc)
    assert sets["i_only_no_antiwindup"]["y"] == want
    # dead band 10: |e| <= 10 counts as 0 (no P, no integral)
    assert sets["dead_band"]["y"][:6] == [0, 0, 0, 0, 0, 0]
    assert sets["dead_band"]["y"][6] == 13  # e = 11: P 11 + integral 11·20/s·10 ms = 2.2
    # output clamp
    ys = sets["output_clamp"]["y"]
    assert max(ys) == 1120 and min(ys) == -1120
    # the firmware's position loop: dead band 499 mp, p = 12/s · 0.0127
    pos = dict(zip(errors, sets["position_loop"]["y"]))
    assert pos[250] == 0 and pos[500] == 76 and pos[1000] == 152
    # set() keeps the integral, reset() forgets it
    assert sets["set_and_reset"]["y"] == [1500, 2000, 2500, 4500, 5000, 3000, 1000]
    assert all(isinstance(y, int) for s in sets.values() for y in s["y"])


# A fixed-point gain above 2**28 (position p > 322520/s or d > 3225 s, speed d > 32768; all
# accepted over MQTT, <= 1e6) once got an input clamp of 0, which turned its term off.
def test_pid_huge_gain_saturates(runs):
    r, _ = _both(runs, "scn_pid.py")
    pos = dict(zip(r["errors"], r["sets"]["huge_p"]["y"]))
    assert pos[1000] == 1120 and pos[-500] == -1120
    d = r["sets"]["huge_d"]["y"]
    assert d[1] == 10000 and d[2] == -10000  # e: 0 -> 1 -> -1


# -- (b) duty mapping ---------------------------------------------------------------------------
def test_duty_expectations(runs):
    r, _ = _both(runs, "scn_duty.py")
    duty = dict(zip(r["commands"], r["duty_u16"]))
    assert r["constants"] == [6554, 52427, 0, 1]
    assert duty[0] == 6554 and duty[1] == duty[-1] == 6559
    assert duty[10000] == duty[-10000] == 58981
    assert duty[10001] == duty[12000] == duty[-12000] == 58981
    assert duty[5000] == duty[-5000] == 32767
    assert duty[9999] == 58975
    assert all(duty[c] == duty[-c] for c in duty)
    mags = sorted(c for c in duty if c >= 0)
    assert all(duty[a] <= duty[b] for a, b in zip(mags, mags[1:]))
    for c, (d, level) in zip(r["commands"], r["driven"]):
        assert d == duty[c] and level == (1 if c < 0 else 0)  # DIR high = retract
    assert r["after_init"] == [0, 1]  # Drive() turns the PWM off, leaves DIR alone
    assert r["after_off"] == [0, 1]  # off(): duty 0; DIR as the last command (-12000) left it


# -- (c) hall counter ---------------------------------------------------------------------------
def test_hall_expectations(runs):
    r, _ = _both(runs, "scn_hall.py")
    rows = r["rows"]  # ticks, edges, rejected, interval_us, last_us
    assert rows[0][1:4] == [1, 0, 10000]
    assert rows[1][1:3] == [1, 1]  # bounce 1 ms after an edge: rejected
    assert rows[2][1:3] == [1, 2]  # 4.999 ms: rejected
    assert rows[3][1:4] == [2, 2, 5000]  # exactly 5 ms: accepted
    assert rows[5][0] == 5000 and rows[5][1:5] == [3, 3, 20000, 5000]  # across the 2**30 wrap
    assert rows[6][1:3] == [3, 4]  # bounce just after the wrap
    assert rows[9][1:3] == [4, 6]  # the same tick twice: rejected
    assert rows[10][1] == 5  # more than half a ticks period later: counted
    assert rows[11][1:4] == [6, 6, 5000]
    assert r["registered"] == [True, 3, 1]  # irq(handler=bound once, both edges)
    assert r["masked"] == [0, 0]  # edges and rejected wrap at EDGE_MASK
    assert r["locked_alloc"] is False  # the handler (and the fake time) under heap_lock
    assert r["locked"][:2] == [3, 3]


_LOCK_CODE = """\
import sys, micropython, time
assert "time" in sys.modules  # the VM's own, imported by the harness before the script
sys.path.insert(0, "/vm/mp")  # for machine (motor/hall.py imports Pin); time stays the VM's
from motor import hall
from motor.hall import HallCounter
assert not getattr(time, "__file__", "").startswith("/vm"), time
assert hall.ticks_diff is time.ticks_diff
now = [1000]
def fake_ticks():
    return now[0]
h = HallCounter(None, debounce_us=5000, ticks_us=fake_ticks)
hr = HallCounter(None, debounce_us=5000)  # the VM's own time.ticks_us
T = (7000, 7500, 12000, 1073741000, 1073741823, 200, 9000)
def edges():
    # a fixed number of calls, no loop; a MemoryError is caught and the heap unlocked first
    micropython.heap_lock()
    try:
        now[0] = T[0]
        h._handler(None)
        now[0] = T[1]
        h._handler(None)
        now[0] = T[2]
        h._handler(None)
        now[0] = T[3]
        h._handler(None)
        now[0] = T[4]
        h._handler(None)
        now[0] = T[5]
        h._handler(None)
        now[0] = T[6]
        h._handler(None)
        hr._handler(None)
        hr._handler(None)
    except MemoryError:
        micropython.heap_unlock()
        return "MemoryError"
    micropython.heap_unlock()
    return "ok"
print("LOCK", edges(), h.edges, h.rejected, h.interval_us, hr.edges + hr.rejected)
"""


def test_hall_handler_allocates_nothing_under_heap_lock():
    """HallCounter.on_edge, as bound for Pin.irq, with the VM's own time module."""
    out = mpvm.run(_LOCK_CODE, paths=PATHS, timeout=TIMEOUT)
    line = [ln for ln in out.splitlines() if ln.startswith("LOCK ")][-1].split()
    # 7000 ok, 7500 bounce, 12000 ok, 1073741000 ok (d < 0), 1073741823 bounce (823 µs),
    # 200 bounce (1024 µs after 1073741000, across the wrap), 9000 ok (9824 µs after 1073741000,
    # the wrap between)
    assert line[1:] == ["ok", "4", "3", "9824", "2"]


# -- (d) MotorNode ------------------------------------------------------------------------------
def test_node_expectations(runs):
    r, _ = _both(runs, "scn_node.py")
    snaps = {s["label"]: s for s in r["snaps"]}
    assert [s for _, s in r["states"]] == ["START", "IDLE", "DRIVE", "ERROR", "START"]
    assert r["homed_in_time"] and r["stalled_in_time"]

    homed = snaps["homed"]
    assert homed["state"] == "IDLE" and homed["homed"] and homed["counts"] == [0, 0]
    assert homed["plant_mp"] == [0, 0]  # against the retracted end stop
    parked = snaps["parked"]
    assert parked["counts"] == [100, 100] and parked["targets_mp"] == [100000, 100000]
    for label, want in (
        ("parked", [100, 100]),
        ("sp 150 120", [150, 120]),
        ("sp 200 90", [200, 90]),
    ):
        s = snaps[label]
        assert s["counts"] == want, label
        # within the half pitch, plus where the end stop is in its half (a quarter pitch)
        assert all(abs(a - b) < 750 for a, b in zip(s["position_mp"], s["plant_mp"])), label
        assert all(abs(p - 1000 * w) < 500 for p, w in zip(s["plant_mp"], want)), label
    for s in r["snaps"]:  # every edge bounced once: all bounces rejected, none lost
        assert s["edges"] == s["true_edges"] == s["rejected"], s["label"]

    errors = [e[:3] for e in r["errors"]]
    # the out-of-range set point is refused and changes nothing
    assert ["stewart/setpoints", "set_point[0]=400 outside 0..354", "DRIVE"] in errors
    assert snaps["sp 400 refused"]["targets_mp"] == snaps["sp 200 90"]["targets_mp"]
    # reset outside ERROR is refused
    assert ["cmd", "reset refused: reset leaves ERROR only; state is DRIVE", "DRIVE"] in errors
    assert snaps["stopped"]["halted"] == "stop"
    assert snaps["reset refused"]["state"] == "DRIVE"
    # the jam: stall -> ERROR, drives off
    stalled = snaps["stalled"]
    assert stalled["state"] == "ERROR" and stalled["fault"] == "stall"
    assert stalled["enable"] == 0 and stalled["duty"] == [0, 0]
    # jammed at speed: three pitches of the learned speed's travel without an edge
    # (how long that takes follows the lag the board measured at homing: 40-50 ms here)
    stall = [e for e in errors if e[0] == "fault"]
    assert len(stall) == 1 and stall[0][2] == "ERROR"
    m = re.fullmatch(r"stall: M1 driven with no hall edge for (\d+) ms", stall[0][1])
    assert m and 20 <= int(m.group(1)) <= 60, stall
    # ERROR is left only by reset: home, drive, idle refused; set points ignored
    assert ["cmd", "home refused: in ERROR: send reset first", "ERROR"] in errors
    assert [
        "cmd",
        "drive refused: drive needs IDLE (homed and parked), state is ERROR",
        "ERROR",
    ] in errors
    assert ["cmd", "idle refused: in ERROR: send reset first", "ERROR"] in errors
    in_error = snaps["in ERROR"]
    assert in_error["state"] == "ERROR" and in_error["targets_mp"] == stalled["targets_mp"]
    assert r["states"][-2][1] == "ERROR" and r["states"][-1] == [in_error["t_ms"] + 1, "START"]
    reset = snaps["reset"]
    assert reset["state"] == "START" and reset["fault"] is None and not reset["homed"]
    assert reset["enable"] == 0

    # what went out
    topics = r["topics"]
    assert r["published"] == sum(topics.values()) > 0
    assert topics["stewart/node/motor1/status"] == len(r["status"])
    assert topics["stewart/node/motor1/error"] == len(r["errors"]) == 6
    p1, p2, v1, v2 = (
        topics["stewart/M%d/%s_Controller_State" % (m, pv)] for pv in "PV" for m in (1, 2)
    )
    # 50 Hz each, ~9.9 s; in DRIVE with no set point for a state period, one leg's P state
    # at a time at quiet_state_hz and no V state
    assert abs(p1 - p2) <= 1 and v1 == v2 and min(p1, p2) >= v1 > 300
    assert [s[0] for s in r["status"]][-2:] == ["ERROR", "START"]
    assert "stewart/setpoints" in r["subscriptions"] and "stewart/cmd" in r["subscriptions"]
    assert r["will"] == ["stewart/node/motor1/status", {"online": False, "node": "motor1"}]
    first = json.loads(r["first_state_msgs"]["stewart/M1/P_Controller_State"])
    assert first["state"] == "START" and first["header"]["frame_id"] == "M1"


# -- (e) ImuNode --------------------------------------------------------------------------------
def test_imu_expectations(runs):
    r, _ = _both(runs, "scn_imu.py")
    assert r["states"] == [
        "START",
        "RUN",
        "FAULT",
        "START",
        "RUN",
        "FAULT",
        "START",
        "RUN",
        "FAULT",
        "START",
        "RUN",
        "CALIBRATE",
        "RUN",
    ]
    # CONFIG, reset, page 0, normal power, units, axis map and sign, the offsets, NDOF
    assert r["write_sequence"] == [0x3D, 0x3F, 0x07, 0x3E, 0x3B, 0x41, 0x42, 0x55, 0x3D]
    (offsets,) = r["offsets_written"]
    le = [
        v & 0xFF if k % 2 == 0 else (v >> 8) & 0xFF
        for v in (-22, -13, -29, -1820, 230, 70, -2, -2, 1, 1000, 816)
        for k in (0, 1)
    ]
    assert offsets == le  # the thesis' averages, little-endian, accel mag gyro radii
    assert r["published_before_fault"] in (75, 76)  # 100 Hz from the end of configuration
    assert r["stamp_gaps_ms"][1] <= 10 and r["stamp_gaps_ms"][0] >= 9
    assert r["seq_increasing"] and r["imu_messages"] == r["mag_messages"]
    first = r["first"]
    assert first["frame_id"] == "imu_bno055"
    # fake sample 1: QUA w 16383, x 1420 (/2**14); GYR x -159 (/16 dps -> rad/s); LIA x 40 (/100)
    assert first["orientation"] == [round(1420 / 16384 * 1e5), 0, 0, round(16383 / 16384 * 1e5)]
    assert first["angular_velocity"] == [round(-159 / 16 * 3.141592653589793 / 180 * 1e5), 0, 0]
    assert first["linear_acceleration"] == [40000, 0, 0]
    # stewart/imu/raw with every sample (NDOF: the chip's compensated data, nothing taken
    # off): no orientation, the same gyro, the accelerometer with gravity (ACC z 980 / 100)
    assert r["raw_messages"] == r["imu_messages"]
    raw = r["first_raw"]
    assert raw["orientation_covariance"] == -1
    assert raw["angular_velocity"] == first["angular_velocity"]
    assert raw["linear_acceleration"] == [0, 0, 980000]
    errors = r["errors"]
    assert errors[0] == "read failed: OSError 19 (ENODEV: no ACK); re-initialising in 100 ms"
    assert errors[1].endswith("re-initialising in 200 ms")  # the back-off doubles
    assert errors[2].startswith("the chip left its mode") and "0x00" in errors[2]
    assert errors[3].startswith("calibrate refused: not calibrated yet (sys 0, gyro 0")
    assert errors[4:] == [
        "unknown cmd 'home' (one of calibrate, reset)",  # own topic only
        "force must be true or false",
        "payload is not JSON",
    ]
    assert r["retried"] == 1  # one NACK is covered by a retry, no fault
    assert r["status"] == {
        "state": "RUN",
        "fault": None,
        "offsets": "stored",
        "i2c_faults": 3,
        "kind": "imu",
    }
    assert r["saves"] == 1 and r["offsets_msg"] == {"source": "stored", "stored": True}
    assert r["stored"] == {
        "accel": [-22, -13, -29],
        "mag": [-1820, 230, 70],
        "gyro": [-2, -2, 1],
        "accel_radius": 1000,
        "mag_radius": 816,
    }
    assert r["max_wait_ms"] <= 10  # the loop never sleeps past a sample or the link
