"""The BNO055 model's own fusion (host_emulator/bno055/fusion.py) and what it is fed: the
accelerometer at its lever arm on the sea, a boat underway (host_emulator/underway.py).

The chip is driven directly (host_emulator/bno055/stream.py: the thesis' offsets, then the
mode, a sample every 10 ms); the fusion's parameters are fixed per test where a figure is
asserted (the seeded spread is FACTS A7's)."""

import math

import pytest

from host_emulator import sea
from host_emulator import bno055 as B
from host_emulator.bno055 import fusion as F
from host_emulator.bno055.stream import direct_clock, read_stream
from host_emulator.underway import SpeedChange, Underway, Zigzag, underway

DEG = math.pi / 180
CENTRE = (0.0, 0.0, 0.0)
# a filter whose corrections are slow and whose threshold never bites, unless a test says
QUIET = dict(
    still_dps=0.01,
    still_hold_s=0.0,
    tau_acc_s=100.0,
    tau_mag_s=100.0,
    tau_bias_track_s=1e6,
    delay_ms=0.0,
    wander_dps=0.0,
)


def stream(src, seconds, mode=B.NDOF, lever=CENTRE, noise=0, **params):
    with direct_clock():
        chip = B.BNO055(
            src, booted=True, noise=noise, lever_arm_m=lever, fusion_params=dict(QUIET, **params)
        )
        return read_stream(chip, seconds, mode=mode)


def rpy(sample):
    return sea.euler_from_quat(sample.q)


def yaw_rate(dps):
    """A boat that only turns, at dps, on a flat sea."""
    return sea.SineSea(
        roll_deg=0, pitch_deg=0, heave_acc=0, yaw_amp_deg=0, yaw_rate_deg_s=dps, yaw_deg=0
    )


# -- the fusion ----------------------------------------------------------------------------------
def test_fusion_freezes_below_its_threshold_and_so_does_its_rate():
    src = yaw_rate(2.0)  # under the 3 °/s threshold for longer than the 1 s hold
    ss = stream(src, 8, mode=B.IMU, still_dps=3.0, still_hold_s=1.0)
    late = [s for s in ss if s.t > ss[0].t + 2]
    yaws = [rpy(s)[2] for s in late]
    truth = src.state(late[-1].t).yaw - src.state(late[0].t).yaw
    assert truth > 10 * DEG  # the boat turned
    assert abs(yaws[-1] - yaws[0]) < 0.05 * DEG  # the fusion did not
    assert all(s.gyr == (0.0, 0.0, 0.0) for s in late)  # GYR reads frozen too
    # in its first second (the hold) it did follow
    early = [s for s in ss if s.t < ss[0].t + 0.9]
    assert rpy(early[-1])[2] - rpy(early[0])[2] == pytest.approx(
        src.state(early[-1].t).yaw - src.state(early[0].t).yaw, abs=0.02 * DEG
    )


def test_fusion_follows_above_its_threshold():
    src = yaw_rate(6.0)
    ss = stream(src, 8, mode=B.IMU, still_dps=3.0, still_hold_s=1.0)
    turned = rpy(ss[-1])[2] - rpy(ss[0])[2]
    assert turned == pytest.approx(src.state(ss[-1].t).yaw - src.state(ss[0].t).yaw, abs=0.05 * DEG)
    assert ss[-1].gyr[2] == pytest.approx(6.0 * DEG, abs=0.01)


def test_fusion_leans_in_a_sustained_turn():
    v, rate = 2.0, 6.0
    src = Underway(sea.Still(), speed_m_s=v, turns=sea.Turn(0.0, 360.0, rate, ramp_s=1.0))
    ss = stream(src, 20, tau_acc_s=1.0)
    lean = math.atan(v * rate * DEG / sea.G)  # the apparent vertical: 1.22°
    late = [s for s in ss if s.t > 10]
    rolls = [rpy(s)[0] - src.state(s.t).roll for s in late]
    assert lean == pytest.approx(1.22 * DEG, abs=0.01 * DEG)
    # turning left, the specific force leans to the left (+y): the estimate rolls to +y;
    # the lean is fixed in the boat, which turns under the filter: its error direction lags
    # by atan(ψ'·τ) = 6°, a little of it in pitch
    assert min(rolls) == pytest.approx(lean, abs=0.05 * DEG)
    assert max(rolls) == pytest.approx(lean, abs=0.05 * DEG)
    assert max(abs(rpy(s)[1]) for s in late) < lean * math.sin(8 * DEG)


def test_fusion_lags_by_its_delay():
    src = sea.SineSea()
    ss = stream(src, 6, delay_ms=30.0)

    def error(lag_s):
        e = [rpy(s)[0] - src.state(s.t - lag_s).roll for s in ss[100:]]
        return math.sqrt(sum(x * x for x in e) / len(e))

    errors = {lag: error(lag / 1000) for lag in range(0, 70, 10)}
    assert min(errors, key=errors.get) == 30
    assert errors[30] < 0.02 * DEG < 0.2 * DEG < errors[0]


def test_ideal_fusion_is_the_truth():
    src = sea.SineSea()
    with direct_clock():
        chip = B.BNO055(src, booted=True, noise=0, fusion="ideal", lever_arm_m=(0, 0, 0.5))
        ss = read_stream(chip, 2)
    for s in ss:
        assert rpy(s)[0] == pytest.approx(src.state(s.t).roll, abs=2e-4)


def test_fusion_parameters_are_a_seeded_spread():
    a, b = F.draw(1), F.draw(2)
    assert a == F.draw(1) and a != b
    for p in (a, b):
        for name, (lo, hi, _) in F.SPREAD.items():
            assert lo <= p[name] <= hi
    with pytest.raises(ValueError):
        F.draw(1, tau_acc=1.0)


def test_gyro_bias_wanders_in_the_raw_registers():
    src = sea.Still()
    ss = stream(src, 30, mode=B.AMG, wander_dps=0.3, wander_period_s=60.0)
    z = [s.gyr[2] for s in ss]
    assert max(z) - min(z) > 0.05 * DEG  # the raw rate of a still chip moves


# -- the modes the firmware allows (imu.mode) ----------------------------------------------------
@pytest.mark.parametrize(
    "mode, heading",
    [(B.NDOF, 330.0), (B.NDOF_FMC_OFF, 330.0), (B.COMPASS, 330.0), (B.IMU, 0.0), (B.M4G, 0.0)],
)
def test_modes_absolute_and_relative_heading(mode, heading):
    src = sea.Still(roll_deg=3.0, pitch_deg=-2.0, yaw_deg=30.0)
    ss = stream(src, 3, mode=mode, noise=1)
    roll, pitch, yaw = rpy(ss[-1])
    assert (-yaw / DEG) % 360 == pytest.approx(heading, abs=1.0)  # compass heading
    assert (roll / DEG, pitch / DEG) == pytest.approx((3.0, -2.0), abs=0.3)
    if mode in (B.IMU,):
        assert ss[-1].mag == (0.0, 0.0, 0.0)  # no magnetometer


def test_compass_mode_has_no_gyro_and_lags_a_rotation():
    src = yaw_rate(20.0)
    ss = stream(src, 4, mode=B.COMPASS, tau_mag_s=1.0)
    lag = src.state(ss[-1].t).yaw - rpy(ss[-1])[2]
    assert lag == pytest.approx(20.0 * DEG * 1.0, rel=0.2)  # rate × the time constant
    assert ss[-1].gyr == (0.0, 0.0, 0.0)


# -- what the accelerometer feels -------------------------------------------------------------
def test_lever_arm_specific_force_matches_the_analytic_value_on_the_sine_sea():
    h, a, w = 0.5, 2.0 * DEG, 6.0
    src = sea.SineSea(roll_deg=2.0, pitch_deg=0, omega=w, heave_acc=0, yaw_amp_deg=0)
    ss = stream(src, 2, lever=(0.0, 0.0, h))
    peak = 0.0
    for s in ss:
        t = s.t
        phi, dphi, ddphi = (
            a * math.sin(w * t),
            a * w * math.cos(w * t),
            -a * w * w * math.sin(w * t),
        )
        # the point (0, -h sinφ, h cosφ) in the world, differentiated twice
        ay = h * math.sin(phi) * dphi**2 - h * math.cos(phi) * ddphi
        az = -h * math.cos(phi) * dphi**2 - h * math.sin(phi) * ddphi + sea.G
        f = (0.0, math.cos(phi) * ay + math.sin(phi) * az, -math.sin(phi) * ay + math.cos(phi) * az)
        assert s.acc == pytest.approx(f, abs=0.011)  # 1 LSB = 0.01 m/s²
        centre = src.state(t).specific_force_body()
        peak = max(peak, abs(f[1] - centre[1]))
    assert peak > 0.6  # the lever arm's share: h·φ'' = 0.5 m · 1.26 rad/s² at the peaks


def test_specific_force_at_a_point_is_the_points_acceleration():
    src = sea.SineSea(yaw_amp_deg=20.0, yaw_omega=0.7)
    r = (0.3, -0.2, 0.8)
    dt = 1e-3

    def position(t):
        s = src.state(t)
        p = sea.mat_vec(s.matrix(), r)
        return (p[0], p[1], p[2] + s.heave)

    for t in (0.3, 1.7, 2.9):
        pm, p0, pp = position(t - dt), position(t), position(t + dt)
        acc = [(a - 2 * b + c) / dt**2 for a, b, c in zip(pm, p0, pp)]
        s = src.state(t)
        want = sea.mat_vec(sea.transpose(s.matrix()), (acc[0], acc[1], acc[2] + sea.G))
        assert s.specific_force_at(r) == pytest.approx(want, abs=2e-4)


# -- a boat underway -------------------------------------------------------------------------
def test_underway_centripetal_acceleration_is_v_omega():
    v, rate = 2.0, 6.0
    src = Underway(sea.Still(), speed_m_s=v, turns=sea.Turn(0.0, 90.0, rate, ramp_s=3.0))
    s = src.state(8.0)  # in the turn, at its full rate
    assert s.dyaw == pytest.approx(rate * DEG)
    ax, ay, az = s.acc_world
    assert math.hypot(ax, ay) == pytest.approx(v * rate * DEG)  # 0.209 m/s²
    left = (-math.sin(s.yaw), math.cos(s.yaw))  # towards the turn's centre
    assert ax * left[0] + ay * left[1] == pytest.approx(v * rate * DEG)
    assert src.state(30.0).acc_world == pytest.approx((0, 0, 0), abs=1e-12)  # turn over
    assert src.state(30.0).yaw == pytest.approx(90 * DEG)


def test_underway_surge_acceleration():
    src = Underway(sea.Still(yaw_deg=90), speed_m_s=1.0, speed_changes=[SpeedChange(0, 1.0, 4.0)])
    assert src.speed_at(2.0) == pytest.approx((1.5, 0.375))  # smoothstep: 1.5·Δv/T
    assert src.state(2.0).acc_world == pytest.approx((0.0, 0.375, 0.0), abs=1e-12)
    assert src.speed_at(10.0) == (2.0, 0.0)


def test_underway_preset_turns_90_and_back():
    src = underway()
    assert src.state(4.0).yaw == pytest.approx(sea.SineSea().state(4.0).yaw)
    assert src.state(30.0).yaw - sea.SineSea().state(30.0).yaw == pytest.approx(90 * DEG)
    assert src.state(60.0).yaw - sea.SineSea().state(60.0).yaw == pytest.approx(0, abs=1e-9)
    mid = src.state(14.0)
    assert mid.dyaw == pytest.approx(6.0 * DEG, abs=0.2 * DEG)  # + the sea's slow yaw
    with pytest.raises(ValueError):
        Zigzag(0.0, 10.0, 90.0)  # shorter than the turn


def test_swell_is_within_the_thesis_requirement():
    s = sea.swell(3)
    assert s.peaks["roll_deg"] == pytest.approx(5.0) and s.peaks["pitch_deg"] == pytest.approx(5.0)
    periods = [2 * math.pi / w for _, w, _ in s.roll.terms]
    assert 3.0 <= min(periods) and max(periods) <= 8.0


@pytest.mark.parametrize("heave, learns", [(0.0, True), (0.5, False)])
def test_a_frozen_slow_rotation_is_taken_for_bias_only_when_the_accelerometer_is_still(
    heave, learns
):
    params = dict(F.draw(1), **QUIET)
    params.update(still_dps=3.0, still_hold_s=0.5, tau_bias_s=1.0, still_acc_ms2=0.1)
    f = F.Fusion(params, B.IMU, 0)
    rate = 2.0 * DEG  # about z, under the threshold

    def raw_at(t_us):
        t = t_us / 1e6
        return ((0.0, 0.0, sea.G + heave * math.sin(3 * t)), None, (0.0, 0.0, rate))

    f.advance(10_000_000, raw_at)
    assert f.frozen
    assert f.bias[2] == pytest.approx(rate if learns else 0.0, abs=0.01 * DEG)
