"""tools/geometry/limiter.py: the controller's attitude handling (SPEC §7) and the pose limiter."""

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from tools.geometry import kinematics as K
from tools.geometry import limiter as L

D = math.pi / 180
TOL = 1e-9


def quat(r, p, y):
    return K.quat_from_rpy(r, p, y)


# -- attitude handling ---------------------------------------------------------------------
refs = st.tuples(st.floats(-0.2, 0.2), st.floats(-0.2, 0.2), st.floats(-math.pi, math.pi))
boat = st.tuples(st.floats(-8 * D, 8 * D), st.floats(-8 * D, 8 * D), st.floats(-15 * D, 15 * D))
heaves = st.floats(-0.15, 0.15)
centres = st.sampled_from([0.0, 0.6, K.HOME_Z])


def test_reference_attitude_is_home():
    q_ref = quat(0.03, -0.02, 2.1)  # a tilted start with some magnetic heading
    pose, ls = L.compensating_pose(q_ref, q_ref)
    assert pose == pytest.approx(K.HOME, abs=1e-12)
    assert ls == pytest.approx(K.leg_lengths(K.HOME), abs=1e-12)


@given(refs, boat)
def test_relative_attitude_is_independent_of_the_reference(ref, rpy):
    q_ref = quat(*ref)
    q_now = K.quat_mul(q_ref, quat(*rpy))  # the boat turned by rpy in its own (reference) frame
    assert L.relative_attitude(q_ref, q_now) == pytest.approx(rpy, abs=1e-9)


@given(refs, boat, heaves, centres)
def test_compensating_pose_equals_the_thesis_construction(ref, rpy, h, cz):
    """Base rotated (about (0, 0, cz)) and lifted, platform fixed in the world: the legs are
    the distances; the same as the inverse kinematics of the compensating pose."""
    q_ref = quat(*ref)
    q_now = K.quat_mul(q_ref, quat(*rpy))
    pose, ls = L.compensating_pose(q_ref, q_now, h, centre_z=cz)
    clamped = L.clamp_attitude(rpy)
    hc = max(-0.1, min(0.1, h))
    assert ls == pytest.approx(L.thesis_leg_lengths(clamped, hc, cz), abs=1e-12)
    # the platform is level in the world: Rb·R = I, and back at home height
    rb = np.array(K.rot_zyx(*clamped)).reshape(3, 3)
    r = np.array(K.rot_xyz(*pose[3:])).reshape(3, 3)
    assert np.allclose(rb @ r, np.eye(3), atol=1e-12)
    c = np.array([0.0, 0.0, cz])
    world = c + rb @ (np.array(pose[:3]) - c) + np.array([0.0, 0.0, hc])
    assert np.allclose(world, [0.0, 0.0, K.HOME_Z], atol=1e-12)


def test_clamps_and_signs():
    q_ref = quat(0, 0, 0)
    pose, _ = L.compensating_pose(q_ref, quat(8 * D, -7 * D, 15 * D), heave=0.3)
    assert pose[3:] == pytest.approx((-5 * D, 5 * D, -10 * D))
    # the base rolls +3° about x: the platform rolls -3° relative to it; rotating about the
    # base origin its origin moves to +y (R_x(-3°)·(0, 0, 1.2) = (0, 1.2 sin 3°, 1.2 cos 3°))
    pose, _ = L.compensating_pose(q_ref, quat(3 * D, 0, 0))
    assert pose == pytest.approx(
        (0, 1.2 * math.sin(3 * D), 1.2 * math.cos(3 * D), -3 * D, 0, 0), abs=1e-12
    )
    # boat heaves +5 cm: the platform sits 5 cm lower on the base
    pose, _ = L.compensating_pose(q_ref, q_ref, heave=0.05)
    assert pose == pytest.approx((0, 0, 1.15, 0, 0, 0), abs=1e-12)
    # about the platform origin: attitude only, no translation
    pose, _ = L.compensating_pose(q_ref, quat(3 * D, -2 * D, 0), centre_z=K.HOME_Z)
    assert pose[:3] == pytest.approx((0, 0, 1.2), abs=1e-12)


# -- the limiter ---------------------------------------------------------------------------
class Follower:
    """Legs that follow the set points at full speed (budget per leg and direction): what a
    PoseLimiter promises is that no set point gets more than its slack ahead of them."""

    def __init__(self, lengths, v_max=L.V_MAX, slack=L.STEP_SLACK_M):
        self.at = list(lengths)
        self.v_out, self.v_in = L.leg_budgets(v_max)
        self.slack = slack
        self.most_out = self.most_in = 0.0  # the largest move in a tick each way (m)

    def check(self, r, dt):
        for i in range(6):
            d = r.lengths[i] - self.at[i]
            out, back = self.v_out[i] * dt, self.v_in[i] * dt
            assert -back - self.slack - TOL <= d <= out + self.slack + TOL, (i, d)
            m = max(-back, min(out, d))
            self.at[i] += m
            self.most_out, self.most_in = max(self.most_out, m), max(self.most_in, -m)
            assert -self.v_in[i] - TOL <= r.leg_speed[i] <= self.v_out[i] + TOL


def _check(r, prev_offset, dt, v_max=L.V_MAX, follower=None):
    """In range, feed-forward within the budget; follower None (limit_pose, no slack): no leg
    moves faster than v_max within the tick, else within the follower's slack."""
    lo = K.SOFT_MIN + L.MARGIN_PULSES
    hi = K.SOFT_MAX - L.MARGIN_PULSES
    assert all(lo - 1e-6 <= v <= hi + 1e-6 for v in r.set_point), r.set_point
    assert all(h >= -TOL for h in r.headroom)
    if follower is None:
        prev = K.leg_lengths(L.from_offset(prev_offset))
        for a, b in zip(r.lengths, prev):
            assert abs(a - b) <= v_max * dt + TOL  # never faster than the leg within a tick
    else:
        follower.check(r, dt)
    assert all(abs(v) <= v_max + TOL for v in r.leg_speed)
    assert all(abs(v) * K.PULSE_M <= v_max + TOL for v in r.set_point_dot)
    assert 0.0 <= r.s <= 1.0 and 0.0 <= r.u <= 1.0
    assert r.lengths == pytest.approx(K.leg_lengths(r.pose), abs=1e-12)


rates = st.tuples(
    st.floats(-0.3, 0.3),
    st.floats(-0.3, 0.3),
    st.floats(-0.6, 0.6),
    st.floats(-0.5, 0.5),
    st.floats(-0.5, 0.5),
    st.floats(-0.5, 0.5),
)
dts = st.sampled_from([0.01, 0.02, 0.1])


@given(refs, boat, heaves, centres, st.one_of(st.none(), rates), boat, heaves, dts)
@settings(max_examples=150, deadline=None)
def test_never_out_of_range_never_too_fast(ref, rpy, h, cz, rate, prev_rpy, prev_h, dt):
    q_ref = quat(*ref)
    pose, _ = L.compensating_pose(q_ref, K.quat_mul(q_ref, quat(*rpy)), h, centre_z=cz)
    # a previous command: whatever the limiter made of another attitude
    prev_pose, _ = L.compensating_pose(
        q_ref, K.quat_mul(q_ref, quat(*prev_rpy)), prev_h, centre_z=cz
    )
    prev = L.limit_pose(L.to_offset(prev_pose), None, (0.0,) * 6, 10.0).offset
    r = L.limit_pose(L.to_offset(pose), rate, prev, dt)
    _check(r, prev, dt)


@given(
    st.tuples(
        st.floats(-0.6, 0.6),
        st.floats(-0.6, 0.6),
        st.floats(-0.5, 0.6),
        st.floats(-0.5, 0.5),
        st.floats(-0.5, 0.5),
        st.floats(-1.0, 1.0),
    ),
    st.one_of(st.none(), rates),
    dts,
)
@settings(max_examples=100, deadline=None)
def test_wild_desired_poses_stay_safe(offset, rate, dt):
    r = L.limit_pose(offset, rate, (0.0,) * 6, dt)
    _check(r, (0.0,) * 6, dt)


box = st.tuples(
    st.just(0.0),
    st.just(0.0),
    st.floats(-0.1, 0.1),
    st.floats(-5 * D, 5 * D),
    st.floats(-5 * D, 5 * D),
    st.floats(-10 * D, 10 * D),
)


@given(box)
def test_scale_is_one_inside_the_requirement_box(offset):
    # from the same pose (no step) and at rest: nothing to limit
    r = L.limit_pose(offset, (0.0,) * 6, offset, 0.02)
    assert r.s == 1.0 and r.u == 1.0 and not r.limited
    assert r.offset == pytest.approx(offset, abs=1e-15)


@given(box, st.floats(0.0, 1.0))
def test_slow_motion_in_the_box_is_not_limited(offset, f):
    # a sea-like rate (12°/s about a horizontal axis, 1 cm/s heave, 2°/s yaw) and a step
    # within the tick's budget
    rate = (0.0, 0.0, 0.01 * f, 8.5 * D * f, -8.5 * D * f, 2 * D * f)
    prev = tuple(offset[k] - 0.01 * rate[k] for k in range(6))
    assume(K.in_soft_range(K.leg_lengths(L.from_offset(prev)), L.MARGIN_PULSES))
    r = L.limit_pose(offset, rate, prev, 0.02)
    assert r.s == 1.0 and r.u == 1.0


@given(st.tuples(*[st.floats(-1, 1)] * 6), st.floats(0.05, 1.5), st.tuples(*[st.floats(-1, 1)] * 6))
@settings(max_examples=100, deadline=None)
def test_scale_is_continuous(direction, size, nudge):
    """A tiny change of the desired pose changes s by little (no jumps)."""
    n = math.sqrt(sum(v * v for v in direction))
    assume(n > 0.1)
    d = [size * v / n * w for v, w in zip(direction, (0.3, 0.3, 0.4, 0.3, 0.3, 0.6))]
    eps = 1e-5
    d2 = [d[k] + eps * nudge[k] for k in range(6)]
    a = L.limit_pose(d, None, (0.0,) * 6, 100.0)
    b = L.limit_pose(d2, None, (0.0,) * 6, 100.0)
    assert abs(a.s - b.s) <= 1e-3
    # s is the largest feasible: a bit more is outside (unless s = 1)
    if a.s < 1.0:
        over = K.leg_lengths(L.from_offset(d, min(1.0, a.s + 1e-4)))
        assert min(L.headroom(over)) < 0
        assert min(a.headroom) < 1e-4  # on the boundary, within the bisection's resolution


def test_scaled_toward_home_not_clipped_leg_by_leg():
    d = (0.02, -0.01, 0.45, 3 * D, -2 * D, 6 * D)  # z far above the top of the range
    r = L.limit_pose(d, None, (0.0,) * 6, 100.0)
    assert 0.3 < r.s < 1.0 and r.u == 1.0
    assert r.offset == pytest.approx([r.s * v for v in d])  # the same direction, shorter
    assert min(r.headroom) == pytest.approx(0.0, abs=1e-5)


def test_step_limit_moves_along_a_line_and_arrives():
    lim = L.PoseLimiter()
    target = (0.0, 0.0, 0.08, 4 * D, -3 * D, 8 * D)
    first = lim.step(target, None, 0.02)
    assert first.s == 1.0 and first.u < 1.0
    assert first.offset == pytest.approx([first.u * v for v in target])
    assert max(abs(v) for v in first.leg_speed) == pytest.approx(L.V_MAX, rel=1e-5)
    n = 1
    while lim.prev != tuple(target) and n < 500:
        r = lim.step(target, None, 0.02)
        n += 1
    assert r.offset == pytest.approx(target) and r.u == 1.0
    # ~ the largest leg change over v_max per tick
    dl = max(
        abs(a - b) for a, b in zip(K.leg_lengths(L.from_offset(target)), K.leg_lengths(K.HOME))
    )
    assert n == pytest.approx(dl / (L.V_MAX * 0.02), abs=3)


def test_rate_budget_scales_the_motion():
    # 0.3 m/s of heave needs ~0.29 m/s of leg speed: s scales offset and rate together
    r = L.limit_pose((0.0, 0.0, 0.05, 0, 0, 0), (0.0, 0.0, 0.3, 0, 0, 0), (0.0,) * 6, 10.0)
    assert r.s == pytest.approx(
        L.V_MAX
        / (
            0.3
            * K.pose_rate_leg_speeds(
                L.from_offset((0, 0, 0.05 * r.s, 0, 0, 0)), (0, 0, 1, 0, 0, 0)
            )[0]
        ),
        rel=1e-4,
    )
    assert max(abs(v) for v in r.leg_speed) == pytest.approx(L.V_MAX, rel=1e-4)


def test_reset_from_lengths():
    lim = L.PoseLimiter()
    q = (0.01, 0.0, 1.25, 0.02, 0.0, -0.03)
    assert lim.reset_from_lengths(K.leg_lengths(q)) == pytest.approx(L.to_offset(q), abs=1e-9)


def test_sea_tracking_in_a_loop():
    """Roll/pitch 2° at 12°/s about the platform origin, 50 Hz: tracked unlimited;
    about the base origin (105 mm/s of leg speed) the limiter holds the legs to 72.1 mm/s."""
    q_ref = quat(0, 0, 0.7)
    for cz, expect_limited in ((K.HOME_Z, False), (0.0, True)):
        start, _ = L.compensating_pose(
            q_ref, K.quat_mul(q_ref, quat(0, 2 * D * math.sin(1.1), 0)), centre_z=cz
        )
        lim = L.PoseLimiter(start=L.to_offset(start))
        follower = Follower(K.leg_lengths(start))
        dt = 0.02
        any_limited = False
        for k in range(150):
            t = k * dt
            r_, p_ = 2 * D * math.sin(6 * t), 2 * D * math.sin(6 * t + 1.1)
            pose, _ = L.compensating_pose(q_ref, K.quat_mul(q_ref, quat(r_, p_, 0)), centre_z=cz)
            prev = lim.prev
            r = lim.step(L.to_offset(pose), None, dt)
            _check(r, prev, dt, follower=follower)
            any_limited = any_limited or r.limited
        assert any_limited == expect_limited


def test_a_speed_budget_per_direction():
    """v_max = (extending, retracting): each leg's step and feed-forward speed stay within
    its direction's budget, and extending may use more than the slower retraction."""
    v_out, v_in = 0.06, 0.03
    lim = L.PoseLimiter(v_max=(v_out, v_in), lift=False)
    follower = Follower(K.leg_lengths(K.HOME), (v_out, v_in))
    dt = 0.01
    for k in range(400):
        t = k * dt
        off = (
            0.0,
            0.0,
            0.02 * math.sin(3 * t),
            0.05 * math.sin(2 * t),
            0.04 * math.cos(2.5 * t),
            0.0,
        )
        rate = (
            0.0,
            0.0,
            0.06 * math.cos(3 * t),
            0.1 * math.cos(2 * t),
            -0.1 * math.sin(2.5 * t),
            0.0,
        )
        follower.check(lim.step(off, rate, dt), dt)
    assert follower.most_in > 0.99 * v_in * dt  # retraction is what limits here
    assert follower.most_out > 1.3 * v_in * dt  # extension is not held to the slower direction
    assert L.speed_budget(0.05) == (0.05, 0.05) and L.speed_budget((0.05, 0.04)) == (0.05, 0.04)


def test_a_speed_budget_per_leg():
    """Six pairs: each leg keeps to its own budget, and a fast leg is not held to the slowest."""
    pairs = ((0.07, 0.05), (0.06, 0.03), (0.072, 0.06), (0.05, 0.05), (0.08, 0.07), (0.065, 0.04))
    assert L.leg_budgets(pairs) == (tuple(p[0] for p in pairs), tuple(p[1] for p in pairs))
    assert L.leg_budgets(0.05) == ((0.05,) * 6, (0.05,) * 6)
    assert L.leg_budgets((0.05, 0.04)) == ((0.05,) * 6, (0.04,) * 6)
    assert L.speed_budget(pairs) == (0.05, 0.03)  # the slowest leg's each way
    lim = L.PoseLimiter(v_max=pairs, lift=False)
    follower = Follower(K.leg_lengths(K.HOME), pairs)
    dt = 0.01
    for k in range(300):
        t = k * dt
        off = (0.0, 0.0, 0.0, 0.06 * math.sin(3 * t), 0.05 * math.cos(3 * t), 0.0)
        rate = (0.0, 0.0, 0.0, 0.18 * math.cos(3 * t), -0.15 * math.sin(3 * t), 0.0)
        follower.check(lim.step(off, rate, dt), dt)
    assert follower.most_out > 1.2 * 0.05 * dt and follower.most_in > 1.2 * 0.03 * dt


def _noisy_roll(lim, noise, ticks=200, dt=0.01):
    """A roll at a steady rate (legs well within the budget) whose samples carry alternating
    noise of `noise` rad: how many ticks the limiter limits, and the largest |command -
    desired| (rad)."""
    rate = 0.7 * 0.0721 / 0.24  # rad/s: about 0.7 of the budget on the busiest leg
    limited, worst = 0, 0.0
    for k in range(ticks):
        phi = -0.04 + rate * k * dt + (noise if k % 2 else -noise)
        r = lim.step((0.0, 0.0, 0.0, phi, 0.0, 0.0), (0.0, 0.0, 0.0, rate, 0.0, 0.0), dt)
        limited += r.u < 1.0
        worst = max(worst, abs(r.offset[3] - phi))
    return limited, worst


def test_sample_noise_within_the_budget_passes_unlimited():
    """The set points' sample-to-sample noise (in the emulated platform ~10 mm/s rms of leg
    speed) is not clipped while the motion is within the budget: the slack lets a set point
    run half a pulse ahead of a leg at full speed. Without slack every noisy tick is cut."""
    start = (0.0, 0.0, 0.0, -0.04, 0.0, 0.0)
    noise = 0.4 * 0.0721 * 0.01 / 0.24  # a noisy sample asks 1.1 of the budget for a tick
    limited, worst = _noisy_roll(L.PoseLimiter(start=start, lift=False), noise)
    assert limited <= 1 and worst < 1e-12
    limited, worst = _noisy_roll(L.PoseLimiter(start=start, lift=False, slack=0.0), noise)
    assert limited > 50 and worst > 0.5 * noise


def _loaded_sea(lift, seconds=6.0, dt=0.01):
    """The thesis sea (roll/pitch 2° at 6 rad/s) about the platform origin on legs that
    retract at 45 of their 72 mm/s (its peak asks ~48 mm/s of a leg each way); then 2 s at
    rest. Returns (results, desired offsets, follower)."""
    budget = (0.072, 0.045)
    q_ref = quat(0, 0, 0)
    start, lengths = L.compensating_pose(
        q_ref, quat(0, 2 * D * math.sin(1.1), 0), centre_z=K.HOME_Z
    )
    lim = L.PoseLimiter(v_max=budget, lift=lift, start=L.to_offset(start))
    follower = Follower(lengths, budget)
    out, want = [], []
    n = int(seconds / dt)
    for k in range(n + int(2.0 / dt)):
        t = min(k, n) * dt
        r_, p_ = 2 * D * math.sin(6 * t), 2 * D * math.sin(6 * t + 1.1)
        pose, _ = L.compensating_pose(q_ref, quat(r_, p_, 0), centre_z=K.HOME_Z)
        off = L.to_offset(pose)
        if k < n:  # the pose's rate: -(roll, pitch) rates (small angles, exact enough here)
            rate = (0, 0, 0, -12 * D * math.cos(6 * t), -12 * D * math.cos(6 * t + 1.1), 0)
        else:
            rate = (0.0,) * 6
        r = lim.step(off, rate, dt)
        follower.check(r, dt)
        out.append(r)
        want.append(off)
    return out, want


def test_the_lift_lets_legs_short_of_retract_speed_keep_the_attitude():
    """Without the lift the limiter scales the sea down on legs that retract too slowly;
    with it the attitude is kept exactly (only z differs, by at most LIFT_LIMIT), every leg
    within its budget each way, and the lift goes back to 0 at rest."""
    plain, _ = _loaded_sea(lift=False)
    assert min(r.s for r in plain) < 0.95
    lifted, want = _loaded_sea(lift=True)
    assert all(r.s == 1.0 for r in lifted)
    for r, w in zip(lifted, want):
        assert r.offset[3:] == pytest.approx(w[3:], abs=1e-12)
        assert r.offset[:2] == pytest.approx(w[:2], abs=1e-12)
        assert abs(r.offset[2] - w[2]) <= L.LIFT_LIMIT + 1e-12
    lifts = [r.lift for r in lifted]
    assert max(abs(x) for x in lifts) > 1e-4  # it did lift
    assert abs(lifts[-1]) < 1e-4  # and came back down at rest
