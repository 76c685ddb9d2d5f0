# Scenario (a): common.pid.PID through a fixed error sequence, for several gain sets.
# Runs unchanged in the MicroPython VM and under CPython; prints one JSON line (ints only).
import vclock

from common.pid import PID

ERRORS = [
    0,
    1,
    -1,
    5,
    -5,
    10,
    11,
    -11,
    100,
    250,
    500,
    1000,
    3000,
    12000,
    40000,
    40000,
    40000,
    -40000,
    -40000,
    -12000,
    -500,
    -5,
    3,
    0,
    0,
    7,
    -7,
    2**20,
    -(2**20),
    0,
]

# (name, constructor arguments, error sequence); errors None: ERRORS
GAIN_SETS = [
    ("p_only", dict(y_max=10000, ta_ms=10, p=2.5), None),
    (
        "i_only_clamped",
        dict(y_max=10000, ta_ms=10, i=100.0, i_clamp=2000.0, antiwindup=True),
        [300] * 10 + [-300] * 20,
    ),
    (
        "i_only_no_antiwindup",
        dict(y_max=10000, ta_ms=10, i=100.0, i_clamp=2000.0, antiwindup=False),
        [3000] * 6 + [-3000] * 10,
    ),
    (
        "pi_antiwindup",
        dict(y_max=10000, ta_ms=10, p=0.5, i=50.0, i_clamp=2000.0, antiwindup=True),
        None,
    ),
    (
        "pi_windup",
        dict(y_max=10000, ta_ms=10, p=0.5, i=50.0, i_clamp=2000.0, antiwindup=False),
        None,
    ),
    ("pid", dict(y_max=10000, ta_ms=10, p=1.0, i=10.0, d=0.02, i_clamp=5000.0), None),
    ("dead_band", dict(y_max=10000, ta_ms=10, p=1.0, i=20.0, i_clamp=1000.0, dead_band=10), None),
    ("output_clamp", dict(y_max=1120, ta_ms=10, p=3.0, d=0.01), None),
    # the firmware's own loops: position (v_max 1120, p=12/s scaled) and speed (FULL)
    ("position_loop", dict(y_max=1120, ta_ms=10, p=12.0 * 0.0127, dead_band=499), None),
    (
        "speed_loop",
        dict(
            y_max=10000,
            ta_ms=10,
            p=225.0 * 0.01,
            i=100.0 * 0.01,
            i_clamp=15.0 * 100.0,
            dead_band=20,
        ),
        None,
    ),
    # gains whose fixed-point value exceeds 2**28 (accepted over MQTT: 0 … 1e6): position
    # p = 400000/s, speed d = 40000 %·s/m
    ("huge_p", dict(y_max=1120, ta_ms=10, p=400000 * 0.0127), None),
    ("huge_d", dict(y_max=10000, ta_ms=10, d=40000 * 0.01), None),
]


def fixed_point(pid):
    # the gains as the integer path uses them (private names: None if renamed)
    return [
        getattr(pid, n, None)
        for n in ("_q", "_kp", "_ki", "_kd", "_i_lim", "_ep_max", "_ei_max", "_ed_max")
    ]


result = {"impl": vclock.IMPL, "sets": {}}
for name, kw, errors in GAIN_SETS:
    pid = PID(**kw)
    ys = [pid.update(e) for e in (errors if errors is not None else ERRORS)]
    result["sets"][name] = {"y": ys, "fixed": fixed_point(pid), "e_last": pid.e}

# set() mid-run keeps the integral; reset() forgets it
pid = PID(10000, 10, p=1.0, i=50.0, i_clamp=3000.0)
ys = [pid.update(e) for e in (1000, 1000, 1000)]
pid.set(p=2.0, ta_ms=20)
ys += [pid.update(e) for e in (1000, 1000)]
pid.reset()
ys += [pid.update(e) for e in (1000, 0)]
result["sets"]["set_and_reset"] = {"y": ys, "fixed": fixed_point(pid), "e_last": pid.e}
result["errors"] = ERRORS
vclock.emit(result)
