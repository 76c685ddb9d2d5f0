"""The project's own attitude estimate (tools/rig/controller/attitude.py, docs/ATTITUDE.md),
fed with what an IMU 0.5 m above the boat's centre of rotation measures on the thesis sea:
the exact body rate and specific force at the mounting point (host_emulator.sea), plus the
BNO055's noise (outputs.NOISE_SIGMA) and a gyro bias the calibration did not take off."""

import math
import random

import pytest

from host_emulator import sea
from tools.rig.controller.attitude import AttitudeEstimator, heading_of

DEG = math.pi / 180
DT = 0.01  # the IMU board's 100 Hz
LEVER = (0.0, 0.0, 0.5)  # m: the default mounting, above the centre of rotation
BIAS = (0.1 * DEG, -0.15 * DEG, 0.05 * DEG)  # rad/s
GYRO_SIGMA = 0.1 * DEG  # rad/s per sample (BNO055 model)
ACC_SIGMA = 0.012  # m/s² per sample


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


class RawImu:
    """(gyro rad/s, specific force m/s²) in the body frame at the IMU's mounting point r of
    a boat moving as `source`, going at `speed` m/s along its heading (its turns then
    accelerate it sideways by ψ'·speed)."""

    def __init__(self, source, r=LEVER, speed=0.0, bias=BIAS, seed=1):
        self.source = source
        self.r = r
        self.speed = speed
        self.bias = bias
        self.rng = random.Random(seed)

    def sample(self, t):
        src, h = self.source, 1e-4
        s = src.state(t)
        before, after = src.state(t - h), src.state(t + h)
        w = s.omega_body
        alpha = tuple((after.omega_body[i] - before.omega_body[i]) / (2 * h) for i in range(3))
        ax, ay, az = s.acc_world
        yaw_rate = (after.yaw - before.yaw) / (2 * h)
        ax -= yaw_rate * self.speed * math.sin(s.yaw)
        ay += yaw_rate * self.speed * math.cos(s.yaw)
        f = sea.mat_vec(sea.transpose(s.matrix()), (ax, ay, az + sea.G))
        lt, lc = _cross(alpha, self.r), _cross(w, _cross(w, self.r))
        g = self.rng.gauss
        gyro = tuple(w[i] + self.bias[i] + g(0.0, GYRO_SIGMA) for i in range(3))
        acc = tuple(f[i] + lt[i] + lc[i] + g(0.0, ACC_SIGMA) for i in range(3))
        return s, gyro, acc


def run(est, imu, t0, t1, speed_topic=False):
    """Feed est the samples of [t0, t1); returns [(t, tilt error °, truth)]."""
    out = []
    for k in range(int(round(t0 / DT)), int(round(t1 / DT))):
        t = k * DT
        s, gyro, acc = imu.sample(t)
        if speed_topic:
            est.set_speed(t, imu.speed)
        est.update(gyro, acc, t)
        out.append((t, est.tilt_deg(s.q), s, est.q))
    return out


def rms(errors):
    return math.sqrt(sum(e * e for e in errors) / len(errors))


def test_converges_from_a_wrong_start_within_its_startup():
    """Started 20° off in roll and pitch on the sine sea with the gyro biased by 0.15 °/s:
    within 0.35° after 1.5 s (Fusion's start-up ramp), within 0.12° after 15 s (the bias
    loop, which waits for the ramp's end, has learned the bias by then)."""
    est = AttitudeEstimator({"lever_arm": LEVER})
    est.restart(sea.quat_from_euler(20 * DEG, -20 * DEG, 0.0))
    out = run(est, RawImu(sea.SineSea()), 0.0, 25.0)
    assert out[0][1] > 20.0
    assert max(e for t, e, *_ in out if t >= 1.5) < 0.35
    assert max(e for t, e, *_ in out if t >= 15.0) < 0.12


def test_holds_through_an_imu_gap():
    """A second without samples: heading and bias are kept, the tilt re-converges within
    4 s of the samples' return and is then as good as before the gap."""
    imu = RawImu(sea.IrregularSea(seed=1))
    est = AttitudeEstimator({"lever_arm": LEVER})
    before = run(est, imu, 0.0, 40.0)
    bias = est.bias
    heading = heading_of(est.q)
    after = run(est, imu, 41.0, 60.0)
    assert est.restarts == 1
    # no jump to "level, north": the heading moved by what the boat's did over the gap
    boat = math.degrees(after[0][2].yaw - before[-1][2].yaw)
    assert abs(math.degrees(heading_of(after[0][3]) - heading) - boat) < 1.0
    assert max(abs(a - b) for a, b in zip(est.bias, bias)) < 0.05 * DEG
    late = [e for t, e, *_ in after if t >= 45.0]
    assert rms(late) < 0.05
    assert rms(late) < 2 * rms([e for t, e, *_ in before if t >= 20.0])


@pytest.mark.parametrize("direction", (180, -180))
def test_follows_a_180_degree_turn_with_the_speed_published(direction):
    """The boat turns through 180° at 6 °/s at 2 m/s (0.21 m/s² sideways: a 1.2° lean for
    an uncorrected filter) on the sine sea, its speed on stewart/speed: the tilt stays
    within 0.15° throughout, and the heading follows the turn within 1° (the gyro biased
    about x and y only: a vertical bias, which no accelerometer sees, adds its drift)."""
    source = sea.SineSea(turn=sea.Turn(20.0, direction))
    imu = RawImu(source, speed=2.0, bias=(BIAS[0], BIAS[1], 0.0))
    est = AttitudeEstimator({"lever_arm": LEVER})
    out = run(est, imu, 0.0, 70.0, speed_topic=True)
    turning = [e for t, e, *_ in out if 20.0 <= t <= 70.0]
    assert max(turning) < 0.15
    start, end = out[int(15 / DT)], out[-1]
    turned = math.degrees(heading_of(end[3]) - heading_of(start[3]))
    truth = math.degrees(end[2].yaw - start[2].yaw)
    assert abs((turned - truth + 180) % 360 - 180) < 1.0


def test_without_a_speed_it_leans_less_than_a_plain_complementary_filter():
    """Turning without a speed, the estimate lowers its gain: its lean at the end of a 180°
    turn is 0.6 of the plain filter's at most (the same Fusion without the turn logic)."""
    imu_own, imu_plain = (RawImu(sea.SineSea(turn=sea.Turn(20.0, 180)), speed=2.0) for _ in "ab")
    own = AttitudeEstimator({"lever_arm": LEVER})
    plain = AttitudeEstimator({"lever_arm": LEVER, "turn_gain": AttitudeEstimator().cfg["gain"]})
    lean_own = max(e for t, e, *_ in run(own, imu_own, 0.0, 53.0) if t > 20.0)
    lean_plain = max(e for t, e, *_ in run(plain, imu_plain, 0.0, 53.0) if t > 20.0)
    assert lean_plain > 0.8
    assert lean_own < 0.6 * lean_plain


@pytest.mark.parametrize("source", ("sine", "irregular"))
def test_rejects_the_lever_arm_acceleration_better_than_a_plain_complementary_filter(source):
    """The IMU 0.5 m above the centre of rotation: the sea's angular acceleration swings
    its apparent vertical by 3.7° at the wave frequency. With the site's lever arm the
    estimate stays within 0.05° rms (the issue's target on the pontoon seas); the same
    filter taking the accelerometer as the vertical (a plain complementary filter, lever
    arm 0) is off by 5 times that at least."""
    make = {"sine": sea.SineSea, "irregular": lambda: sea.IrregularSea(seed=1)}[source]
    own = run(AttitudeEstimator({"lever_arm": LEVER}), RawImu(make()), 0.0, 50.0)
    plain = run(AttitudeEstimator({"lever_arm": (0.0, 0.0, 0.0)}), RawImu(make()), 0.0, 50.0)
    own_rms = rms([e for t, e, *_ in own if t >= 20.0])
    plain_rms = rms([e for t, e, *_ in plain if t >= 20.0])
    assert own_rms < 0.05
    assert plain_rms > 5 * own_rms


def test_a_bias_is_learned_on_the_move():
    """Fusion's own offset correction learns only while still; on the sea the bias integral
    finds the gyro's x/y bias within 0.02 °/s in 40 s."""
    est = AttitudeEstimator({"lever_arm": LEVER})
    run(est, RawImu(sea.SineSea()), 0.0, 40.0)
    assert abs(est.bias[0] - BIAS[0]) < 0.02 * DEG
    assert abs(est.bias[1] - BIAS[1]) < 0.02 * DEG
