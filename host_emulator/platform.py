"""The whole platform in the emulator: three motor boards, the IMU board, the host's
controller and the physics that says how still the sensor head really stays.

    p = Platform(sea.SineSea(), v_max_mm_s=72.1, hop_ms=10)
    p.start()                  # boot, home, park, drive (the controller's sequence)
    p.measure(30)              # 30 s of compensation
    print(p.report())

Ground truth: the boat's attitude comes from the sea (the same source the BNO055 model reads);
the six leg lengths from the actuator models (0.88 m + the actuator's extension, SPEC §5);
forward kinematics (tools/geometry/kinematics.py, Newton from the last pose) gives the platform's pose
on the base, and the boat's rotation times that gives its attitude in the world. Tilt is the
angle between a body's z axis and the world's vertical.

Links: `wifi` a profile of host_emulator/wifi.py ("lab", "boat", "bad": each board a
station with its own air, a long-tailed latency, bursts of loss that TCP resends late, the
odd gap; host_emulator/wifi_bus.py, docs/WIFI_PROFILES.md); else the fixed hop: every
message that crosses a WiFi hop (published by a board, or sent by the host to the boards) is
held for `hop_ms` (+ uniform jitter up to `jitter_ms`); with probability `loss` a message is
lost on the air and TCP resends it after `rto_ms`, holding back the sender's later messages
(TCP keeps order). End-to-end IMU → host → motor board is two hops.

Latency, IMU sample to PWM update: the time from the IMU node's read of the sample (the
chip's burst) to the first control tick of a motor board after it took in a set point made
from that sample (matched by the set point's `stamp`, the IMU header stamp).

Runs in lockstep (virtual clock, in-process bus, deterministic, faster than real time).
"""

import json
import heapq
import math
import random

from host_emulator import probes
from host_emulator.actuator import DATASHEET_MM_S, REALISTIC, ideal, spread
from host_emulator.bno055 import LEVER_ARM_M
from host_emulator.build import Build
from host_emulator.lockstep import Lockstep
from host_emulator.mounted import Mounted, PlatformPose, TopPlate
from host_emulator.wifi_bus import WifiBus
from tools.geometry import kinematics as K

STAGGER = 1
STEP_US = 5000  # the world's step (host_emulator.runtime.World)
CONTROLLER_POLL_US = 5000  # how often the controller's poll() runs (sequencing, timeouts)
MOTOR_BOARDS = (("motor1", (1, 2)), ("motor2", (3, 4)), ("motor3", (5, 6)))
L_ZERO = 0.88  # m: leg length at 0 pulses (the retracted end stop, SPEC §5), as designed
TOP_IMU_NODE = "imu2"  # the top plate's IMU board, on topics of its own (board.json imu)
TOP_IMU_TOPICS = {"topic": TOP_IMU_NODE, "mag_topic": TOP_IMU_NODE + "/mag"}


def tilt_deg(r):
    """Angle between the z axis of rotation r (row-major 9-tuple or 3×3) and the vertical."""
    zz = r[8] if len(r) == 9 else r[2][2]
    return math.degrees(math.acos(max(-1.0, min(1.0, zz))))


def _mat9(m):
    if len(m) == 9:
        return m
    (a, b, c), (d, e, f), (g, h, i) = m
    return (a, b, c, d, e, f, g, h, i)


class _Hook:
    """A lockstep hook that says when it is due next (Lockstep.run jumps to it)."""

    def __init__(self, step, next_us):
        self._step = step
        self.next_us = next_us

    def __call__(self, now_us):
        self._step(now_us)


class LinkModel:
    """Latency, jitter and loss per WiFi hop on the lockstep bus (bus.on_publish)."""

    def __init__(self, bus, hop_ms=0.0, jitter_ms=0.0, loss=0.0, rto_ms=200.0, seed=0):
        self.bus = bus
        self.hop_us = hop_ms * 1000
        self.jitter_us = jitter_ms * 1000
        self.loss = loss
        self.rto_us = rto_ms * 1000
        self._rng = random.Random(seed)
        self._held = []  # heap of (due_us, n, msg)
        self._last_due = {}  # sender -> due of its last held message
        self._n = 0
        self.lost = 0
        self.now_us = 0
        if hop_ms or jitter_ms or loss:
            bus.on_publish = self._hold

    def _hold(self, msg):
        d = self.hop_us + (self._rng.uniform(0, self.jitter_us) if self.jitter_us else 0)
        if self.loss and self._rng.random() < self.loss:
            self.lost += 1
            d += self.rto_us
        due = max(self.now_us + d, self._last_due.get(msg.sender, 0))
        self._last_due[msg.sender] = due
        self._n += 1
        heapq.heappush(self._held, (due, self._n, msg))
        return True

    def pump(self, now_us):
        self.now_us = now_us
        held = self._held
        while held and held[0][0] <= now_us:
            self.bus.deliver(heapq.heappop(held)[2])

    def next_us(self):
        return self._held[0][0] if self._held else None


def _rpy_deg(r):
    """ZYX roll and pitch (degrees) of a row-major rotation matrix (9-tuple)."""
    return (
        math.degrees(math.atan2(r[7], r[8])),
        math.degrees(math.asin(max(-1.0, min(1.0, -r[6])))),
    )


def ground_truth(sea, t_s, lengths, guess, build=None):
    """The boat and the platform in the world at t_s (s) from the six leg lengths (m):
    (row, pose). The pose on the base by forward kinematics from `guess` (the last pose;
    kept when Newton does not converge: fk_ok False) on the joints as built (`build`, a
    host_emulator.build.Build; None: the design's); the platform in the world = the boat's
    rotation (from the sea) × the pose's. Row: t, boat_roll, boat_pitch, boat_tilt,
    plat_roll, plat_pitch, plat_tilt (°), fk_ok."""
    joints = None if build is None else build.joints
    new, (_, _, ok) = K.forward(lengths, guess, tol=1e-9, joints=joints)
    pose = new if ok else guess
    boat = _mat9(sea.state(t_s).matrix())
    plat = K.mat_mul(boat, K.rot_xyz(pose[3], pose[4], pose[5]))
    br, bp = _rpy_deg(boat)
    pr, pp = _rpy_deg(plat)
    return (
        {
            "t": t_s,
            "boat_roll": br,
            "boat_pitch": bp,
            "boat_tilt": tilt_deg(boat),
            "plat_roll": pr,
            "plat_pitch": pp,
            "plat_tilt": tilt_deg(plat),
            "fk_ok": bool(ok),
        },
        pose,
    )


class Truth:
    """The platform's real attitude (ground_truth rows), sampled every `every_ms`, with the
    largest actuator speed (leg_speed, mm/s)."""

    def __init__(self, sea, actuators, every_ms=20, build=None):
        self.sea = sea
        self.actuators = actuators  # legs 1..6 in order
        self.build = build or Build.designed()
        self.every_us = every_ms * 1000
        self._next_us = 0
        self._pose = K.HOME
        self.rows = []
        self.recording = False

    def sample(self, now_us):
        if not self.recording or now_us < self._next_us:
            return
        # on a fixed grid: the hook runs up to a lockstep event late, which must not add up
        late = now_us - self._next_us
        self._next_us = (self._next_us if late < self.every_us else now_us) + self.every_us
        lengths = self.build.lengths([a.x for a in self.actuators])
        row, self._pose = ground_truth(self.sea, now_us / 1e6, lengths, self._pose, self.build)
        row["leg_speed"] = max([abs(a.v) for a in self.actuators])
        self.rows.append(row)


def _rms(xs):
    return math.sqrt(sum(x * x for x in xs) / len(xs)) if xs else float("nan")


def percentile(xs, q):
    if not xs:
        return float("nan")
    s = sorted(xs)
    return s[min(len(s) - 1, int(q * (len(s) - 1) + 0.5))]


def figures(rows, latencies=()):
    """A run's figures from ground_truth rows (with leg_speed) and IMU-sample-to-PWM
    latencies (ms): boat and platform tilt rms/peak (°), ratio = 1 - rms(platform)/rms(boat),
    peak leg speed (mm/s), latency p50/p99 (ms) and their number, FK failures."""
    boat = [r["boat_tilt"] for r in rows]
    plat = [r["plat_tilt"] for r in rows]
    rb, rp = _rms(boat), _rms(plat)
    lat = list(latencies)
    return {
        "seconds": rows[-1]["t"] - rows[0]["t"] if rows else 0.0,
        "boat_tilt_rms_deg": rb,
        "boat_tilt_peak_deg": max(boat, default=float("nan")),
        "platform_tilt_rms_deg": rp,
        "platform_tilt_peak_deg": max(plat, default=float("nan")),
        "ratio": 1 - rp / rb if rb else float("nan"),
        "peak_leg_speed_mm_s": max((r["leg_speed"] for r in rows), default=float("nan")),
        "latency_p50_ms": percentile(lat, 0.5),
        "latency_p99_ms": percentile(lat, 0.99),
        "latency_samples": len(lat),
        "fk_failures": sum(1 for r in rows if not r["fk_ok"]),
    }


class Platform:
    def __init__(
        self,
        sea,
        controller_factory,
        v_max_mm_s=72.1,
        lag_ms=30.0,
        hop_ms=0.0,
        jitter_ms=0.0,
        loss=0.0,
        seed=0,
        wifi=None,
        motor_gains=None,
        start_mm=None,
        state_hz=20,
        mag_every=10,
        actuators="realistic",
        nominal_mm_s=DATASHEET_MM_S,
        imu="chip",
        lever_arm_m=LEVER_ARM_M,
        imu_mode="NDOF",
        speed_hz=10.0,
        build="drawn",
        top_imu=False,
        top_imu_mode="NDOF",
    ):
        """controller_factory(publish(topic, payload, retain=False), now() -> s) -> an object
        with on_message(topic, payload) and poll(), and a `state` attribute.

        v_max_mm_s: the boards' board.json speed (motion.v_max_mm_s; None: the firmware's
        default). actuators: the six emulated actuators' own parameters
        (host_emulator.actuator.spread), independent of it: "realistic" (a seeded spread
        around nominal_mm_s, the datasheet's 72.1 by default, `seed`), "ideal" (all at
        nominal_mm_s with lag_ms: today's equality), or a
        list of six keyword dicts. wifi: a WiFi profile (its name or dict, host_emulator/wifi.py;
        seeded by `seed`) instead of the fixed hop_ms / jitter_ms / loss.

        imu: the BNO055 model's fusion, "chip" (its own fusion of its sensors, a seeded
        spread from `seed`: host_emulator/bno055/fusion.py) or "ideal" (the truth plus
        noise: the comparison case); lever_arm_m: where it sits from the boat's centre of
        rotation (boat frame, m); imu_mode: the IMU board's imu.mode (AMG for the
        controller's own estimate). A sea with a speed (host_emulator/underway.py) has it
        published on stewart/speed at speed_hz (geometry_msgs/TwistStamped, SPEC §9.2), as
        a GNSS bridge would (0: not published).
        build: the platform as built (host_emulator.build): "drawn" (seeded build errors,
        `seed`), "designed" (exactly the controller's geometry) or a Build. top_imu: a second
        IMU board (node TOP_IMU_NODE, topic <prefix>/TOP_IMU_NODE) on the top plate, its
        BNO055 model moved by the boat times the as-built pose, with its own mounting;
        top_imu_mode its imu.mode (AMG: raw rates, which a fusion mode holds at zero under
        the slow motion of a compensated plate, FACTS A8: what the mounting yaw's estimate
        needs)."""
        self.sea = sea
        self.build = Build.choose(build, seed)
        # the actuators move in 5 ms steps (the lag's exact solution; edges at their exact
        # times, turns inside a step included); boards sleep as main.py
        self.ls = ls = Lockstep(step_us=STEP_US, sleep=True)
        if wifi is None:
            self.link = LinkModel(ls.bus, hop_ms, jitter_ms, loss, seed=seed)
        else:
            self.link = WifiBus(ls.bus, wifi, seed=seed)
        rng = random.Random(seed)
        if actuators == "realistic":
            k = nominal_mm_s / DATASHEET_MM_S
            params = spread(
                seed, 6, dict(REALISTIC, v_max_mm_s=tuple(k * v for v in REALISTIC["v_max_mm_s"]))
            )
        elif actuators == "ideal":
            params = [dict(p, lag_ms=lag_ms) for p in ideal(6, nominal_mm_s)]
        else:
            params = list(actuators)
        self.actuator_params = params
        self.motor_boards = []
        actuators = []
        for node, legs in MOTOR_BOARDS:
            # state_hz: P/V_Controller_State at SPEC §9.2's 20 Hz (the boards' default is
            # 50): the controller needs them to park and for the round trip only
            sections = {"motion": {"state_hz": state_hz}}
            if v_max_mm_s is not None:
                sections["motion"]["v_max_mm_s"] = v_max_mm_s
            if motor_gains:
                sections["gains"] = motor_gains
            cfg = ls.board_config(node=node, legs=legs, **sections)
            pos = start_mm or (rng.uniform(10, 60), rng.uniform(10, 60))
            b = ls.add_motor_board(cfg, positions_mm=pos, params=params[legs[0] - 1 : legs[1]])
            self.motor_boards.append(b)
            actuators.extend(b.actuators)
            ls.run(rng.randint(0, 9) * STAGGER)  # boards power up at different moments: their 10 ms
            # control ticks do not line up with each other or with the IMU's samples
        # stewart/mag with every 10th sample: nothing here uses it (the boards' default: all)
        self.imu_board = ls.add_imu_board(
            ls.imu_config(imu={"mag_every": mag_every, "mode": imu_mode}),
            motion=Mounted(sea, self.build.base_imu),
            seed=seed,
            fusion=imu,
            lever_arm_m=lever_arm_m,
        )
        self.top_imu_board = None
        if top_imu:
            self.pose_now = PlatformPose(self.build, actuators)
            self.top_imu_board = ls.add_imu_board(
                ls.imu_config(
                    node=TOP_IMU_NODE,
                    imu=dict(TOP_IMU_TOPICS, mag_every=mag_every, mode=top_imu_mode),
                ),
                motion=TopPlate(sea, self.pose_now, self.build.top_imu),
                seed=seed + 1000,  # its own noise (and fusion: a chip of its own)
                fusion=imu,
            )
        self.truth = Truth(sea, actuators, build=self.build)
        self.controller = controller_factory(
            lambda topic, payload, retain=False: ls.host.publish(topic, payload, retain),
            lambda: ls.clock.now_us() / 1e6,
        )
        ls.host.subscribe("stewart/#", self.controller.on_message)
        self._poll_us = 0
        has_speed = speed_hz and hasattr(sea, "speed_at")
        self._speed_every_us = int(1e6 / speed_hz) if has_speed else None
        self._speed_us = 0
        ls.hooks.append(_Hook(self._step, self._next_us))
        self._instrument()

    def close(self):
        self.ls.close()

    def _step(self, now_us):
        self.link.pump(now_us)
        if now_us >= self._poll_us:  # its messages come as they arrive; poll() is timeouts
            self._poll_us = now_us + CONTROLLER_POLL_US
            self.controller.poll()
        if self._speed_every_us is not None and now_us >= self._speed_us:
            self._speed_us = now_us + self._speed_every_us
            self._publish_speed(now_us)
        self.truth.sample(now_us)

    def _publish_speed(self, now_us):
        """stewart/speed: the boat's speed along its heading (no current: through the water
        = over ground), stamped with the host's time."""
        t = now_us / 1e6
        v, _ = self.sea.speed_at(t)
        body = {
            "header": {"stamp": round(t, 3), "frame_id": "base_link"},
            "twist": {
                "linear": {"x": round(v, 3), "y": 0.0, "z": 0.0},
                "angular": {"x": 0.0, "y": 0.0, "z": 0.0},
            },
        }
        self.ls.host.publish("stewart/speed", json.dumps(body))

    def _next_us(self):
        """When _step must run next: the controller's poll, a held message, a truth sample."""
        t = self._poll_us
        held = self.link.next_us()
        if held is not None and held < t:
            t = held
        if self.truth.recording and self.truth._next_us < t:
            t = self.truth._next_us
        if self._speed_every_us is not None and self._speed_us < t:
            t = self._speed_us
        return t

    # -- latency: IMU sample -> PWM update --------------------------------------------------------
    def _instrument(self):
        self.latency = probes.Latency()
        self.latency.recording = False
        probes.probe_imu(self.imu_board.node, self.ls.clock, self.latency)
        for b in self.motor_boards:
            probes.probe_motor(b.node, self.ls.clock, self.latency)

    # -- running ----------------------------------------------------------------------------
    def start(self, timeout_s=120):
        """Run until the controller drives (it boots, homes and parks the boards first)."""
        ok = self.ls.run(timeout_s * 1000, lambda: self.controller.state == "DRIVE")
        if not ok:
            raise RuntimeError(
                "the controller did not reach DRIVE within %d s (state %s)"
                % (timeout_s, self.controller.state)
            )

    def measure(self, seconds, settle_s=2.0):
        """Let the compensation settle, then record `seconds` of ground truth."""
        self.ls.run(settle_s * 1000)
        self.truth.recording = self.latency.recording = True
        self.ls.run(seconds * 1000)
        self.truth.recording = self.latency.recording = False

    def learned(self):
        """Per leg: (emulated out, emulated in, learned out, learned in) mm/s, and the count
        error (count - truth, pulses)."""
        out = []
        for b in self.motor_boards:
            for a, ch in zip(b.actuators, b.node.channels):
                out.append(
                    (
                        a.v_max_mm_s,
                        a.v_max_mm_s * a.retract_ratio,
                        ch.est.v_out / 10,
                        ch.est.v_in / 10,
                        ch.count - a.position_pulses,
                    )
                )
        return out

    def report(self):
        r = figures(self.truth.rows, self.latency.ms)
        r.update(
            lost=self.link.lost,
            controller_state=self.controller.state,
            motor_states=[b.state for b in self.motor_boards],
        )
        return r
