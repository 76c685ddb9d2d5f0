# Scenario (d): a MotorNode built by hand on fake hardware, with an integer plant that turns
# PWM duty, DIR and ENABLE into hall edges (with contact bounce), on the virtual clock, which
# starts 5 s before ticks_ms/ticks_us wrap (vclock.WRAP_AFTER_MS).
#   boot -> home -> IDLE (parked) -> drive -> set points -> out-of-range set point (refused)
#   -> stop -> reset (refused: not in ERROR) -> drive -> a leg jams -> stall -> ERROR
#   -> home, drive, idle, set points (all refused or ignored in ERROR) -> reset -> START
# Runs unchanged in the MicroPython VM and under CPython; prints one JSON line (ints, strings,
# bools, None). Float-formatted telemetry is kept as the exact strings the firmware made.
import vclock

import json
import os

import fakehw
from motor import defaults
from motor.channel import Channel
from motor.drive import DUTY_SPAN, DUTY_STANDSTILL, Drive
from motor.hall import HallCounter
from motor.node import STATE_NAMES, MotorNode

# -- plant: one actuator per channel, in integer units -----------------------------------------
P = 12700000  # plant position unit: 1e-7 mm; one hall pitch (1.27 mm)
H = P // 2  # the hall level is high on the first half of each pitch, low on the second
V_FULL = 1120  # speed at 90 % duty, 0.1 mm/s (the firmware's v_max_mm_s = 112)
LAG_MS = 30  # first-order speed lag, ms
BOUNCE_US = 300  # every edge bounces once this long after it


class Plant:
    """Hall edges at every half pitch, both kinds (the level is high on the first half of
    each pitch: falling at k·p + p/2 going out and at k·p coming back, FACTS F), end stops
    at 0 and 360 pitches, speed (0.1 mm/s = plant units per µs) from duty, DIR and ENABLE
    through an integer first-order lag."""

    def __init__(self, pwm, dir_pin, enable, pulses):
        self.pwm = pwm
        self.dir = dir_pin
        self.enable = enable
        self.pos = pulses * P + P // 4
        self.hi = 360 * P
        self.v = 0
        self.jammed = False
        self.falling = 0
        self.edges = 0

    def target(self):
        duty = self.pwm.duty
        if not self.enable.level or duty < DUTY_STANDSTILL:
            return 0
        s = (duty - DUTY_STANDSTILL) * V_FULL // DUTY_SPAN
        return -s if self.dir.level else s

    def step_ms(self):
        """Move 1 ms; returns the µs offset (1 … 1000) of a falling edge in it, or None."""
        d = (0 if self.jammed else self.target()) - self.v
        self.v = self.v + d if -LAG_MS < d < LAG_MS else self.v + d // LAG_MS
        v = self.v
        old = self.pos
        new = old + v * 1000
        if new <= 0 or new >= self.hi:
            new = 0 if new <= 0 else self.hi
            self.v = 0
        self.pos = new
        i0 = old // H
        i1 = new // H
        if i0 == i1:
            return None  # at most one half-pitch boundary per ms: |v| · 1 ms < H
        if i1 > i0:  # out, across the boundary i1 · H
            t = (i1 * H - old + v - 1) // v
        else:  # in, across i0 · H
            t = (old - i0 * H) // -v + 1
        if (i1 > i0 and i1 % 2 == 1) or (i1 < i0 and i0 % 2 == 0):
            self.falling += 1  # into a low half (odd index)
        self.edges += 1
        return 1 if t < 1 else (1000 if t > 1000 else t)

    def position_mp(self):
        return self.pos * 1000 // P


# -- the board -----------------------------------------------------------------------------------
LEARNED = "scn_node_learned.json"  # the board's flash: starts empty, written after homing
try:
    os.remove(LEARNED)
except OSError:
    pass
MOTION = dict(defaults.MOTION)
MOTION["learned_file"] = LEARNED
CONFIG = {"node": "motor1", "motion": MOTION, "mqtt": {"prefix": "stewart"}}
LEGS = (1, 2)
START_PULSES = (40, 25)

enable = fakehw.Pin(19, fakehw.Pin.OUT, value=0)
link = fakehw.Link()
channels = []
plants = []
for k in range(2):
    pwm = fakehw.PWM(fakehw.Pin(15 + k), freq=5000, duty_u16=0)
    dir_pin = fakehw.Pin(2 + k, fakehw.Pin.OUT, value=0)
    hall = HallCounter(None, debounce_us=defaults.MOTION["debounce_ms"] * 1000)
    channels.append(Channel(LEGS[k], hall, Drive(pwm, dir_pin), MOTION, defaults.GAINS))
    plants.append(Plant(pwm, dir_pin, enable, START_PULSES[k]))
node = MotorNode(CONFIG, channels, enable, link)

t_ms = 0
states = [[0, STATE_NAMES[node.state]]]
bounce = [0, 0]  # pending bounce, µs into the next ms (0: none)


def step():
    """One virtual millisecond: plant and hall edges at their µs, then node.poll()."""
    global t_ms
    events = []
    for k in range(2):
        if bounce[k]:
            events.append((bounce[k], k))
            bounce[k] = 0
        t = plants[k].step_ms()
        if t is not None:
            events.append((t, k))
            b = t + BOUNCE_US
            if b <= 1000:
                events.append((b, k))
            else:
                bounce[k] = b - 1000
    events.sort()
    at = 0
    for t, k in events:
        vclock.advance_us(t - at)
        at = t
        channels[k].hall.on_edge(None)  # as the pin IRQ would (the handler reads ticks_us)
    vclock.advance_us(1000 - at)
    t_ms += 1
    node.poll()
    name = STATE_NAMES[node.state]
    if name != states[-1][1]:
        states.append([t_ms, name])


def run(ms, until=None, every=None):
    """Step up to `ms` ms; stops when until() is true (returns True then)."""
    for n in range(ms):
        if every is not None:
            every(n)
        step()
        if until is not None and until():
            return True
    return False


def cmd(name, node_topic=True):
    topic = b"stewart/node/motor1/cmd" if node_topic else b"stewart/cmd"
    node.on_message(topic, json.dumps({"cmd": name}).encode())


def setpoints(a, b, stamp=0):
    sp = [100, 100, 100, 100, 100, 100]
    sp[LEGS[0] - 1] = a
    sp[LEGS[1] - 1] = b
    node.on_message(b"stewart/setpoints", json.dumps({"stamp": stamp, "set_point": sp}).encode())


def stream(a, b, ms, period_ms=100):
    """Send the set point every period_ms for ms (a controller at 10 Hz)."""
    return run(ms, every=lambda n: setpoints(a, b, t_ms) if n % period_ms == 0 else None)


def snap(label):
    return {
        "label": label,
        "t_ms": t_ms,
        "state": STATE_NAMES[node.state],
        "halted": node.halted,
        "fault": node.fault,
        "homed": node.homed,
        "counts": [ch.count for ch in channels],
        "position_mp": [ch.position_mp for ch in channels],
        "plant_mp": [p.position_mp() for p in plants],
        "targets_mp": [ch.target_mp for ch in channels],
        "commands": [ch.command for ch in channels],
        "enable": enable.level,
        "duty": [p.pwm.duty for p in plants],
        "edges": [ch.hall.edges for ch in channels],
        "falling": [p.falling for p in plants],
        "true_edges": [p.edges for p in plants],
        "rejected": [ch.hall.rejected for ch in channels],
    }


snaps = [snap("boot")]
cmd("home", node_topic=False)
homed = run(20000, until=lambda: node.state != 0)  # START until homing ends
snaps.append(snap("homed"))
run(3000)  # IDLE: parks
snaps.append(snap("parked"))
cmd("drive")
stream(150, 120, 1500)
snaps.append(snap("sp 150 120"))
stream(200, 90, 1500)
snaps.append(snap("sp 200 90"))
setpoints(400, 90)  # outside the soft range 0 … 354: refused, targets kept
snaps.append(snap("sp 400 refused"))
stream(200, 90, 300)
cmd("stop")
run(300)
snaps.append(snap("stopped"))
cmd("reset")  # refused: not in ERROR
snaps.append(snap("reset refused"))
cmd("drive")
stream(300, 120, 400)  # moving towards 300 ...
plants[0].jammed = True  # ... when leg 1 jams
stalled = run(
    2000,
    until=lambda: node.state == 3,
    every=lambda n: setpoints(300, 120, t_ms) if n % 100 == 0 else None,
)
snaps.append(snap("stalled"))
cmd("home")  # all refused or ignored in ERROR
cmd("drive")
cmd("idle")
setpoints(150, 150)
run(500)
snaps.append(snap("in ERROR"))
cmd("reset")
run(200)
snaps.append(snap("reset"))

topics = {}
errors = []
status = []
samples = {}
for topic, payload, retain in link.published:
    topics[topic] = topics.get(topic, 0) + 1
    if topic == node.topic_error:
        e = json.loads(payload)
        errors.append([e["about"], e["error"], e["state"], e["suppressed"]])
    elif topic == node.topic_status:
        s = json.loads(payload)
        status.append([s["state"], s["halted"], s["fault"], s["homed"], retain])
    elif topic.endswith("_State") and topic not in samples:
        samples[topic] = payload  # the first one of each, as formatted by the firmware
last_state = {}
for topic, payload, _retain in link.published:
    if topic.endswith("_State"):
        last_state[topic] = payload

try:
    os.remove(LEARNED)
except OSError:
    pass
vclock.emit(
    {
        "impl": vclock.IMPL,
        "homed_in_time": homed,
        "stalled_in_time": stalled,
        "states": states,
        "snaps": snaps,
        "errors": errors,
        "status": status,
        "topics": topics,
        "published": link.count,
        "subscriptions": sorted(link.subscriptions),  # sorted: MicroPython dicts are unordered
        "will": [link.will[0], json.loads(link.will[1])],
        "first_state_msgs": samples,
        "last_state_msgs": last_state,
        "suppressed": node.errors_suppressed,
    }
)
