"""tools/geometry/kinematics.py against values worked out independently (SPEC §5), and the same
module in the genuine MicroPython VM (tests/vm/scn_kinematics.py, compared with CPython)."""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tools.geometry import kinematics as K
from tools.dev import mpvm

REPO = Path(__file__).resolve().parent.parent
D = math.pi / 180
RB, RP = 0.408, 0.210
DZ_HOME = 1.2 - 0.106 - 0.105  # vertical joint separation at home


def _home_length_by_hand():
    # every leg's joints are 35° apart in azimuth (42-7, -42+7, 282-247, 198-233, ...):
    # law of cosines in the horizontal plane plus the vertical separation
    h2 = RB**2 + RP**2 - 2 * RB * RP * math.cos(35 * D)
    return math.sqrt(h2 + DZ_HOME**2), h2


def test_joint_angles_are_35_degrees_apart():
    for a, c in zip(K.BASE_DEG, K.PLATFORM_DEG):
        assert abs(((c - a + 180) % 360) - 180) == pytest.approx(35.0)


def test_home_legs_equal_and_by_hand():
    ls = K.leg_lengths(K.HOME)
    want, _ = _home_length_by_hand()
    assert ls == pytest.approx([want] * 6, abs=1e-12)
    assert want == pytest.approx(1.02387, abs=1e-5)


def test_home_set_points():
    want, _ = _home_length_by_hand()
    sp = K.pulses(K.leg_lengths(K.HOME))
    assert sp == pytest.approx([(want - 0.88) / 0.00127] * 6)
    assert sp[0] == pytest.approx(113.29, abs=0.01)
    assert K.in_soft_range(K.leg_lengths(K.HOME), margin=100)
    assert K.lengths_from_pulses([0, 354]) == pytest.approx([0.88, 0.88 + 354 * 0.00127])


@pytest.mark.parametrize("dz", [-0.14, -0.05, 0.0, 0.1, 0.3])
def test_pure_heave_changes_legs_equally(dz):
    _, h2 = _home_length_by_hand()
    ls = K.leg_lengths((0, 0, 1.2 + dz, 0, 0, 0))
    assert ls == pytest.approx([math.sqrt(h2 + (DZ_HOME + dz) ** 2)] * 6, abs=1e-12)


def _rx(a):
    return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])


def _ry(a):
    return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])


def _rz(a):
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])


angles = st.floats(-0.6, 0.6)


@given(angles, angles, angles)
def test_rotations_match_elementary_products(a, b, c):
    assert np.allclose(np.array(K.rot_xyz(a, b, c)).reshape(3, 3), _rx(a) @ _ry(b) @ _rz(c))
    assert np.allclose(np.array(K.rot_zyx(a, b, c)).reshape(3, 3), _rz(c) @ _ry(b) @ _rx(a))
    assert K.xyz_from_matrix(K.rot_xyz(a, b, c)) == pytest.approx((a, b, c), abs=1e-12)
    assert K.zyx_from_matrix(K.rot_zyx(a, b, c)) == pytest.approx((a, b, c), abs=1e-12)
    q = K.quat_from_rpy(a, b, c)
    assert np.allclose(K.quat_to_matrix(q), K.rot_zyx(a, b, c))
    assert K.quat_to_rpy(q) == pytest.approx((a, b, c), abs=1e-12)  # thesis eq. 5.7
    # the transpose of a ZYX rotation is the XYZ rotation of the negated angles (limiter)
    assert np.allclose(K.transpose(K.rot_zyx(a, b, c)), K.rot_xyz(-a, -b, -c))


def _lengths_from_matrix(t, r):
    r = np.asarray(r).reshape(3, 3)
    v = np.asarray(t)[None, :] + (r @ np.array(K.P).T).T - np.array(K.B)
    return np.linalg.norm(v, axis=1)


def _axis_rot(k, h):
    return (_rx, _ry, _rz)[k](h)


poses = st.tuples(
    st.floats(-0.12, 0.12),
    st.floats(-0.12, 0.12),
    st.floats(1.08, 1.40),
    st.floats(-0.15, 0.15),
    st.floats(-0.15, 0.15),
    st.floats(-0.35, 0.35),
)


@given(poses)
@settings(max_examples=40)
def test_jacobian_matches_numerical_derivative(q):
    j = np.array(K.jacobian(q))
    r = np.array(K.rot_xyz(*q[3:])).reshape(3, 3)
    h = 1e-6
    num = np.zeros((6, 6))
    for k in range(3):  # translation
        dt = np.zeros(3)
        dt[k] = h
        num[:, k] = (
            _lengths_from_matrix(np.array(q[:3]) + dt, r)
            - _lengths_from_matrix(np.array(q[:3]) - dt, r)
        ) / (2 * h)
    for k in range(3):  # a small rotation about base axis k: R' = Rot_k(h)·R
        num[:, 3 + k] = (
            _lengths_from_matrix(q[:3], _axis_rot(k, h) @ r)
            - _lengths_from_matrix(q[:3], _axis_rot(k, -h) @ r)
        ) / (2 * h)
    assert np.allclose(j, num, atol=1e-8)
    # the Euler-angle Jacobian (Newton's) against differences of leg_lengths itself
    je = np.array(K.jacobian_euler(q))
    nume = np.zeros((6, 6))
    for k in range(6):
        qp = list(q)
        qm = list(q)
        qp[k] += h
        qm[k] -= h
        nume[:, k] = (np.array(K.leg_lengths(qp)) - np.array(K.leg_lengths(qm))) / (2 * h)
    assert np.allclose(je, nume, atol=1e-8)


@given(poses, st.tuples(angles, angles, angles))
@settings(max_examples=40)
def test_omega_from_euler_rates_and_leg_speeds(q, rates):
    w = np.array(K.euler_rates_to_omega(q, rates))
    h = 1e-6
    qp = list(q)
    qm = list(q)
    for k in range(3):
        qp[3 + k] += h * rates[k]
        qm[3 + k] -= h * rates[k]
    rp = np.array(K.rot_xyz(*qp[3:])).reshape(3, 3)
    rm = np.array(K.rot_xyz(*qm[3:])).reshape(3, 3)
    r = np.array(K.rot_xyz(*q[3:])).reshape(3, 3)
    skew = (rp - rm) / (2 * h) @ r.T  # [omega]x
    assert np.allclose([skew[2, 1], skew[0, 2], skew[1, 0]], w, atol=1e-7)
    tdot = (0.01, -0.02, 0.05)
    speeds = K.leg_speeds(q, tdot, w)
    assert np.allclose(speeds, K.pose_rate_leg_speeds(q, tdot + tuple(rates)), atol=1e-12)


@given(poses)
@settings(max_examples=60, deadline=None)
def test_forward_inverts_inverse(q):
    pose, (it, res, ok) = K.forward(K.leg_lengths(q), K.HOME)
    assert ok and res <= K.FK_TOL
    assert pose == pytest.approx(q, abs=1e-8)
    assert it <= 8


@given(poses, st.tuples(*[st.floats(-1, 1)] * 6))
@settings(max_examples=60, deadline=None)
def test_forward_from_a_close_pose_takes_few_steps(q, d):
    # the emulator's case: the last pose is a few ms old (legs move <= 0.11 m/s)
    guess = [q[k] + 2e-4 * d[k] for k in range(6)]
    pose, (it, res, ok) = K.forward(K.leg_lengths(q), guess)
    assert ok and it <= 3 and res <= K.FK_TOL
    # within what FK_TOL leaves: a guess already within it is taken as it is (yaw at home
    # moves a leg by ~0.05 m/rad, so 2e-9 rad of yaw is 1e-10 m of length)
    assert pose == pytest.approx(q, abs=1e-8)


def test_forward_reports_failure():
    _, (it, res, ok) = K.forward([0.5, 3.0, 0.5, 3.0, 0.5, 3.0], K.HOME, max_iter=5)
    assert not ok and it <= 5 and res > 1e-3


def test_vertical_load_at_home_splits_equally():
    want, _ = _home_length_by_hand()
    ez = DZ_HOME / want
    g = K.leg_forces(K.HOME, [0, 0, 100.0, 0, 0, 0])
    assert g == pytest.approx([100.0 / (6 * ez)] * 6, rel=1e-12)


@given(poses, st.tuples(*[st.floats(-50, 50)] * 6))
@settings(max_examples=30)
def test_forces_balance_the_wrench(q, tau):
    g = K.leg_forces(q, tau)
    j = np.array(K.jacobian(q))
    assert np.allclose(j.T @ np.array(g), tau, atol=1e-8)
    # and directly: the legs' forces along e_i and their moments about the platform origin
    v = np.array(K.leg_vectors(q))
    e = v / np.linalg.norm(v, axis=1)[:, None]
    rp = (np.array(K.rot_xyz(*q[3:])).reshape(3, 3) @ np.array(K.P).T).T
    f = (np.array(g)[:, None] * e).sum(axis=0)
    m = np.cross(rp, np.array(g)[:, None] * e).sum(axis=0)
    assert np.allclose(np.concatenate([f, m]), tau, atol=1e-8)


@given(poses)
@settings(max_examples=30)
def test_singular_values_manipulability_condition(q):
    j = K.jacobian(q)
    sv = K.singular_values(j)
    ref = np.linalg.svd(np.array(j), compute_uv=False)
    assert np.allclose(sv, ref, rtol=1e-9, atol=1e-12)
    assert K.manipulability(j) == pytest.approx(float(np.prod(ref)), rel=1e-9)
    assert K.manipulability(j) == pytest.approx(abs(np.linalg.det(np.array(j))), rel=1e-9)
    assert K.condition(j) == pytest.approx(ref[0] / ref[-1], rel=1e-9)


def test_home_is_far_from_singular():
    j = K.jacobian(K.HOME)
    assert 0 < K.manipulability(j) < math.inf
    assert 1 < K.condition(j) < 50
    sv = K.singular_values(j)
    # three-fold symmetry: two pairs of equal singular values
    assert sv[1] == pytest.approx(sv[2]) and sv[3] == pytest.approx(sv[4])


def test_solve_and_det():
    rng = np.random.default_rng(3)
    for n in (1, 3, 6):
        a = rng.normal(size=(n, n))
        b = rng.normal(size=n)
        assert np.allclose(K.solve(a.tolist(), b.tolist()), np.linalg.solve(a, b))
        assert K.det(a.tolist()) == pytest.approx(np.linalg.det(a))
    with pytest.raises(ValueError):
        K.solve([[1.0, 2.0], [2.0, 4.0]], [1.0, 2.0])
    assert K.det([[1.0, 2.0], [2.0, 4.0]]) == 0.0
    a = rng.normal(size=(6, 6))
    s = a + a.T
    assert np.allclose(K.sym_eigenvalues(s.tolist()), np.linalg.eigvalsh(s))


# -- the same module in the MicroPython VM ------------------------------------------------
SCENARIO = REPO / "tests" / "vm" / "scn_kinematics.py"


def _json_line(out, where):
    lines = [ln for ln in out.splitlines() if ln.startswith("{")]
    assert len(lines) == 1, "%s: expected one JSON line, got:\n%s" % (where, out)
    return json.loads(lines[0])


def _close(a, b, path="", tol=1e-9):
    if isinstance(a, bool) or isinstance(b, bool) or isinstance(a, int) and isinstance(b, int):
        assert a == b, path
    elif isinstance(a, (int, float)):
        assert isinstance(b, (int, float)), path
        assert b == pytest.approx(a, rel=tol, abs=tol), path
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), path
        for k, (x, y) in enumerate(zip(a, b)):
            _close(x, y, "%s[%d]" % (path, k), tol)
    elif isinstance(a, dict):
        assert set(a) == set(b), path
        for k in a:
            _close(a[k], b[k], "%s.%s" % (path, k), tol)
    else:
        assert a == b, path


@pytest.fixture(scope="module")
def vm_and_cpython():
    vm = mpvm.run(SCENARIO.read_text(), paths={"/lib": "tools/geometry"}, timeout=60)
    env = dict(os.environ, PYTHONPATH=str(REPO / "tools" / "geometry"))
    p = subprocess.run(
        [sys.executable, str(SCENARIO)],
        cwd=str(REPO / "tests"),
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
    )
    assert p.returncode == 0, p.stderr
    return _json_line(vm, "VM"), _json_line(p.stdout, "CPython")


def test_same_in_micropython_vm(vm_and_cpython):
    vm, cpy = dict(vm_and_cpython[0]), dict(vm_and_cpython[1])
    assert vm.pop("impl") == "micropython"
    assert cpy.pop("impl") == "cpython"
    # the wasm port computes in double precision like CPython, but its libm may differ in the
    # last bits; the ESP32 (single precision) would need ~1e-5
    _close(cpy, vm, tol=1e-9)


def test_vm_results_are_right(vm_and_cpython):
    vm = vm_and_cpython[0]
    want, _ = _home_length_by_hand()
    assert vm["lengths"][0] == pytest.approx([want] * 6, abs=1e-12)
    for (pose, _it, _res, ok), q in zip(
        vm["fk"],
        [
            (0.0, 0.0, 1.30, 0.0, 0.0, 0.0),
            (0.03, -0.02, 1.25, 3 * D, -2 * D, 7 * D),
            (-0.05, 0.04, 1.12, -4 * D, 4.5 * D, -9 * D),
            (0.1, 0.1, 1.35, 8 * D, 6 * D, 20 * D),
            (0.03, -0.02, 1.25, 3 * D, -2 * D, 7 * D),
        ],
    ):
        assert ok and pose == pytest.approx(q, abs=1e-8)
    assert vm["fk"][-1][1] <= 2  # from 1e-4 away
    assert vm["solve"] == pytest.approx([2.0, 3.0, -1.0])
    for r in vm["limiter"]:
        s, u, sp = r[0], r[1], r[2]
        assert 0 <= s <= 1 and 0 <= u <= 1
        assert all(0 <= v <= 354 for v in sp)
