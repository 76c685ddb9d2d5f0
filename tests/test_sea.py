"""Motion sources: the thesis profile's peaks, determinism, exact body rates, rotations."""

import math

import pytest
from hypothesis import given, settings, strategies as st

from host_emulator import sea

DEG = math.pi / 180


def _samples(src, t_end=30.0, dt=0.005):
    return [src.state(k * dt) for k in range(int(t_end / dt))]


def test_sine_sea_is_the_thesis_profile():
    ss = _samples(sea.SineSea())
    assert max(abs(s.roll) for s in ss) == pytest.approx(2 * DEG, rel=1e-3)
    assert max(abs(s.pitch) for s in ss) == pytest.approx(2 * DEG, rel=1e-3)
    assert max(abs(s.droll) for s in ss) == pytest.approx(12 * DEG, rel=1e-3)
    assert max(abs(s.dpitch) for s in ss) == pytest.approx(12 * DEG, rel=1e-3)
    assert max(abs(s.acc_world[2]) for s in ss) == pytest.approx(0.4, rel=1e-3)
    assert all(s.acc_world[:2] == (0.0, 0.0) for s in ss)
    assert max(abs(s.dyaw) for s in ss) < 1 * DEG  # a slow yaw


@pytest.mark.parametrize("seed", [0, 1, 7])
def test_irregular_sea_peaks_within_the_profile(seed):
    src = sea.IrregularSea(seed)
    ss = _samples(src, t_end=120.0, dt=0.01)  # the horizon the peaks are scaled over
    for ang, rate in (("roll", "droll"), ("pitch", "dpitch")):
        pa = max(abs(getattr(s, ang)) for s in ss) / DEG
        pr = max(abs(getattr(s, rate)) for s in ss) / DEG
        assert pa <= 2.0 + 1e-9 and pr <= 12.0 + 1e-9
        assert max(pa / 2.0, pr / 12.0) == pytest.approx(1.0)  # one of them is the binding peak
        assert pa > 1.5  # "about 2°"
    assert max(abs(s.acc_world[2]) for s in ss) == pytest.approx(0.4)
    # the heave displacement is the double integral of the acceleration
    h = 1e-3
    for s in ss[:200:17]:
        z0, z1, z2 = (src.state(s.t + d).heave for d in (-h, 0.0, h))
        assert (z0 - 2 * z1 + z2) / h**2 == pytest.approx(s.acc_world[2], abs=1e-5)


def test_irregular_sea_is_deterministic_per_seed():
    a, b, c = sea.IrregularSea(3), sea.IrregularSea(3), sea.IrregularSea(4)
    for t in (0.0, 1.234, 99.9):
        sa, sb, sc = a.state(t), b.state(t), c.state(t)
        assert (sa.roll, sa.pitch, sa.yaw, sa.heave) == (sb.roll, sb.pitch, sb.yaw, sb.heave)
        assert sa.roll != sc.roll


def _omega_numeric(src, t, h=1e-6):
    """vee(Rᵀ·dR/dt) by central differences (small h: Stations has kinks in ω̇)."""
    r = src.state(t).matrix()
    r0, r1 = src.state(t - h).matrix(), src.state(t + h).matrix()
    dr = tuple(tuple((r1[i][j] - r0[i][j]) / (2 * h) for j in range(3)) for i in range(3))
    w = sea.mat_mul(sea.transpose(r), dr)  # skew-symmetric [ω]×
    return (w[2][1], w[0][2], w[1][0])


SOURCES = [
    sea.SineSea(yaw_rate_deg_s=3.0),
    sea.IrregularSea(5, yaw_amp_deg=40.0),
    sea.SineSea(roll_deg=40, pitch_deg=60, omega=1.0, yaw_amp_deg=90, yaw_omega=0.7),
    sea.Stations(),
]


@settings(max_examples=60, deadline=None)
@given(t=st.floats(0.01, 60.0), k=st.integers(0, len(SOURCES) - 1))
def test_omega_body_is_the_derivative_of_the_attitude(t, k):
    src = SOURCES[k]
    w = src.state(t).omega_body
    wn = _omega_numeric(src, t)
    for a, b in zip(w, wn):
        assert a == pytest.approx(b, abs=2e-5)


@settings(max_examples=200, deadline=None)
@given(r=st.floats(-179, 179), p=st.floats(-89, 89), y=st.floats(-179, 179))
def test_quaternion_euler_matrix_agree(r, p, y):
    q = sea.quat_from_euler(r * DEG, p * DEG, y * DEG)
    assert sum(c * c for c in q) == pytest.approx(1.0)
    assert q[0] >= 0
    back = sea.euler_from_quat(q)
    for a, b in zip(back, (r * DEG, p * DEG, y * DEG)):
        assert a == pytest.approx(b, abs=1e-7)
    m1, m2 = sea.matrix_from_quat(q), sea.matrix_from_euler(r * DEG, p * DEG, y * DEG)
    for i in range(3):
        for j in range(3):
            assert m1[i][j] == pytest.approx(m2[i][j], abs=1e-12)
    q2 = sea.quat_from_matrix(m2)
    for a, b in zip(q, q2):
        assert a == pytest.approx(b, abs=1e-9)


def test_tilt_and_specific_force():
    s = sea.Still(roll_deg=3, pitch_deg=4, yaw_deg=50).state(0.0)
    assert s.tilt() / DEG == pytest.approx(
        math.degrees(math.acos(math.cos(3 * DEG) * math.cos(4 * DEG)))
    )
    assert sea.Still(roll_deg=3).tilt_deg(1.0) == pytest.approx(3.0)
    f = s.specific_force_body()
    assert math.sqrt(sum(x * x for x in f)) == pytest.approx(sea.G)
    assert f[2] == pytest.approx(sea.G * math.cos(3 * DEG) * math.cos(4 * DEG))
    assert s.omega_body == (0.0, 0.0, 0.0)


def test_stations_hold_each_face_at_rest():
    src = sea.Stations(dwell_s=1.0, move_s=0.5)
    for k, att in enumerate(src.att):
        s = src.state(k * 1.5 + 0.5)  # mid-dwell
        assert (s.roll, s.pitch, s.yaw) == att
        assert s.omega_body == (0.0, 0.0, 0.0)
    g_dirs = [
        sea.mat_vec(sea.transpose(src.state(k * 1.5 + 0.5).matrix()), (0, 0, 1)) for k in range(6)
    ]
    # six faces: each axis up and down
    assert sorted(tuple(round(c) for c in g) for g in g_dirs) == sorted(
        [(0, 0, 1), (0, 0, -1), (0, 1, 0), (0, -1, 0), (-1, 0, 0), (1, 0, 0)]
    )
