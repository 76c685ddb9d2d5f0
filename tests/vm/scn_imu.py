# Scenario (e): an ImuNode on a fake BNO055 bus (fakehw.BNO055Bus), on the virtual clock that
# starts 5 s before the ticks wrap (vclock.WRAP_AFTER_MS).
#   boot (the chip NACKs while it boots) -> configure -> 1.2 s of samples at 100 Hz
#   -> NACKs beyond the retries (FAULT, back-off, re-initialised) -> a single NACK (retried)
#   -> the chip resets itself (FAULT, re-initialised) -> calibrate refused (not calibrated)
#   -> calibrated -> calibrate (offsets read in CONFIG, stored) -> broadcast motor command
#   (ignored) -> own motor command (refused) -> a bad payload (refused)
# Runs unchanged in the MicroPython VM and under CPython; prints one JSON line.
import vclock

import json

import fakehw
from imu import defaults
from imu.bno055 import BNO055
from imu.node import STATE_NAMES, ImuNode

bus = fakehw.BNO055Bus(nack=4)
chip = BNO055(bus)
link = fakehw.Link()
store = fakehw.OffsetsStore()
cfg = {"node": "imu", "mqtt": {"prefix": "stewart"}, "imu": defaults.IMU}
node = ImuNode(cfg, chip, link, store)
states = [STATE_NAMES[node.state]]
waits = []


def run(ms):
    """Poll as main.py does for `ms` of virtual time; note each state change."""
    t = 0
    while t < ms:
        w = node.poll()
        if STATE_NAMES[node.state] != states[-1]:
            states.append(STATE_NAMES[node.state])
        w = w if w > 0 else 1
        waits.append(w)
        vclock.advance_us(w * 1000)
        t += w


def topics(name):
    return [p for t, p, r in link.published if t == name]


run(1500)
configured = [reg for reg, data in bus.writes]
offsets_written = [list(data) for reg, data in bus.writes if reg == 0x55]
imu_msgs = topics("stewart/imu")
first = json.loads(imu_msgs[0])
first_raw = json.loads(topics("stewart/imu/raw")[0])
n_before = len(imu_msgs)
stamps = [json.loads(p)["header"]["stamp"] for p in imu_msgs]
gaps = [int((stamps[i + 1] - stamps[i]) * 1000 + 0.5) for i in range(len(stamps) - 1)]

bus.nack = 3  # one read and its two retries fail
run(100)
faulted = STATE_NAMES[node.state]
run(1500)
bus.nack = 1  # a retry covers it
run(50)
bus.reset()  # a brown-out: NACKs while it boots, then CONFIG, offsets lost
run(1500)
bus.boot_nacks = 0
bus.reset()  # a reset between two samples: the next burst shows OPR_MODE CONFIG
run(1500)

refused = len([p for t, p, r in link.published if t == "stewart/node/imu/error"])
node.on_message(b"stewart/cmd", b'{"cmd": "calibrate"}')
bus.calib = 0xFF
run(30)
node.on_message(b"stewart/node/imu/cmd", b'{"cmd": "calibrate"}')
run(100)
for topic, msg in (
    (b"stewart/cmd", b'{"cmd": "home"}'),
    (b"stewart/node/imu/cmd", b'{"cmd": "home"}'),
    (b"stewart/node/imu/cmd", b'{"cmd": "calibrate", "force": 1}'),
    (b"stewart/node/imu/cmd", b"not json"),
):
    node.on_message(topic, msg)
    run(300)  # error reports closer than 200 ms are counted, not sent

errors = [json.loads(p)["error"] for t, p, r in link.published if t == "stewart/node/imu/error"]
seqs = [json.loads(p)["header"]["seq"] for p in topics("stewart/imu")]
status = json.loads(topics("stewart/node/imu/status")[-1])
offsets = json.loads(topics("stewart/imu/offsets")[-1])


def r5(v):
    return int(v * 100000 + (0.5 if v >= 0 else -0.5))


vclock.emit(
    {
        "impl": vclock.IMPL,
        "states": states,
        "write_sequence": configured,
        "offsets_written": offsets_written,
        "faulted": faulted,
        "published_before_fault": n_before,
        "imu_messages": len(seqs),
        "raw_messages": len(topics("stewart/imu/raw")),
        "first_raw": {
            "orientation_covariance": first_raw["orientation_covariance"][0],
            "angular_velocity": [r5(first_raw["angular_velocity"][k]) for k in "xyz"],
            "linear_acceleration": [r5(first_raw["linear_acceleration"][k]) for k in "xyz"],
        },
        "mag_messages": len(topics("stewart/mag")),
        "calibration_messages": len(topics("stewart/imu/calibration")),
        "seq_increasing": all(seqs[i] < seqs[i + 1] for i in range(len(seqs) - 1)),
        "stamp_gaps_ms": [min(gaps), max(gaps)],
        "first": {
            "orientation": [r5(first["orientation"][k]) for k in "xyzw"],
            "angular_velocity": [r5(first["angular_velocity"][k]) for k in "xyz"],
            "linear_acceleration": [r5(first["linear_acceleration"][k]) for k in "xyz"],
            "frame_id": first["header"]["frame_id"],
        },
        "refused_before_calibration": refused,
        "errors": errors,
        "resets": bus.resets,
        "retried": chip.retried,
        "status": {k: status[k] for k in ("state", "fault", "offsets", "i2c_faults", "kind")},
        "stored": store.stored,
        "saves": store.saves,
        "offsets_msg": {"source": offsets["source"], "stored": offsets["stored"]},
        "max_wait_ms": max(waits),
    }
)
