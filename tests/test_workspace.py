"""tools/dev/workspace.py on small grids (fast), against tools/geometry/kinematics.py and by
hand."""

import io
import math

import numpy as np
import pytest

from tools.geometry import kinematics as K
from tools.dev import workspace as W

D = math.pi / 180
H2 = 0.408**2 + 0.210**2 - 2 * 0.408 * 0.210 * math.cos(35 * D)  # horizontal leg², level
DZ = 0.106 + 0.105  # platform origin above the joint planes' separation


def test_numpy_lengths_match_the_pure_module():
    rng = np.random.default_rng(7)
    poses = np.column_stack(
        [
            rng.uniform(-0.2, 0.2, 50),
            rng.uniform(-0.2, 0.2, 50),
            rng.uniform(1.0, 1.5, 50),
            rng.uniform(-0.3, 0.3, (50, 3)),
        ]
    )
    ls = W.leg_lengths(poses)
    assert ls.shape == (50, 6)
    for q, l in zip(poses, ls):
        assert l == pytest.approx(K.leg_lengths(tuple(q)), abs=1e-12)


def test_small_grid_against_the_pure_module():
    xs = np.linspace(-0.6, 0.6, 13)
    ys = np.linspace(-0.6, 0.0, 7)
    zs = np.linspace(0.9, 1.6, 15)
    for psi in (0.0, 30 * D):
        m = W.grid_workspace(xs, ys, zs, psi=psi)
        assert m.shape == (15, 7, 13)
        for k, z in enumerate(zs):
            for j, y in enumerate(ys):
                for i, x in enumerate(xs):
                    ls = K.leg_lengths((x, y, z, 0.0, 0.0, psi))
                    assert m[k, j, i] == (min(ls) > 0.88 and max(ls) < 1.33)
    # tilted: the general (per-leg z) path
    m = W.grid_workspace(xs, ys, zs, phi=4 * D, theta=-3 * D)
    ls = K.leg_lengths((0.0, 0.0, 1.2, 4 * D, -3 * D, 0.0))
    assert m[np.argmin(abs(zs - 1.2)), -1, 6] == (min(ls) > 0.88 and max(ls) < 1.33)


def test_heave_range_by_hand_and_on_a_grid():
    lo, hi = W.heave_range(0.0)
    assert lo == pytest.approx(DZ + math.sqrt(0.88**2 - H2), abs=1e-12)
    assert hi == pytest.approx(DZ + math.sqrt(1.33**2 - H2), abs=1e-12)
    assert hi - lo == pytest.approx(0.464, abs=1e-3)
    # the thesis' claim of 43 cm at 45° yaw does not hold at the centre (40.4 cm)
    lo45, hi45 = W.heave_range(45 * D)
    assert 0.40 < hi45 - lo45 < 0.41
    zs = np.arange(1.0, 1.6, 0.001)
    col = W.grid_workspace([0.0], [0.0], zs, psi=45 * D)[:, 0, 0]
    assert zs[col].min() == pytest.approx(lo45, abs=1.1e-3)
    assert zs[col].max() == pytest.approx(hi45, abs=1.1e-3)
    run, extent = W.vertical_extent(W.grid_workspace([0.0], [0.0], zs, psi=45 * D), zs)
    assert run == pytest.approx(hi45 - lo45, abs=2.1e-3)
    assert W.heave_range(0.0, x=2.0) is None


def test_requirement_box_returns_margins():
    box = W.box_check(n=3, n_random=500)
    assert box["inside"] and box["min_headroom"] > 0.01
    assert box["corners"] <= box["random"]  # the corners are the tight ones
    for a in box["axes"]:
        for sign in (-1, 1):
            assert box["reach"][(a, sign)] >= W.BOX[a]
    assert box["reach"][("z", -1)] == pytest.approx(0.1186, abs=2e-3)  # heave down: tightest
    # the same box as boat motion: about the base origin the corners fall out (the platform
    # translates ~11 cm), about the platform origin it fits
    hr0, at0, side0 = W.compensation_box_check(0.0, n=3)
    hr1, _, side1 = W.compensation_box_check(K.HOME_Z, n=3)
    assert hr0 < 0 < hr1
    assert side0 > 0.1 > 0.01 > side1


def test_compensating_poses_match_the_limiter():
    from tools.geometry import limiter as L

    for cz in (0.0, K.HOME_Z):
        p = W.compensating_poses(
            np.array([3 * D]), np.array([-2 * D]), np.array([5 * D]), np.array([0.04]), cz
        )[0]
        want = L.compensating_pose_rpy(3 * D, -2 * D, 5 * D, 0.04, cz)
        assert p == pytest.approx(want, abs=1e-12)


def test_sea_leg_speeds():
    v_rot, _ = W.sea_leg_speeds(centre_z=K.HOME_Z)
    assert 0.03 < v_rot < K.V_DATASHEET  # the thesis' "within spec"
    v_base, _ = W.sea_leg_speeds(centre_z=0.0)
    assert K.V_DATASHEET < v_base < K.V_MEASURED
    # pure heave: leg speed = heave speed · cos(leg angle) at home
    v_h, ex = W.sea_leg_speeds(amp_deg=0.0, heave_amp=0.1, heave_omega=2.0)
    cos_leg = (1.2 - DZ) / math.sqrt(H2 + (1.2 - DZ) ** 2)
    assert v_h == pytest.approx(0.2 * cos_leg, rel=0.02)
    v_hr, _ = W.sea_leg_speeds(heave_amp=0.1, heave_omega=2.0, centre_z=K.HOME_Z)
    assert v_hr > K.V_MEASURED  # heave compensation at 0.4 m/s² is out of reach
    a = W.max_heave_amplitude(K.V_DATASHEET, 2.0, amp_deg=0.0)
    assert a == pytest.approx(K.V_DATASHEET / (2.0 * cos_leg), rel=0.02)


def test_report_and_plot(tmp_path):
    pytest.importorskip("matplotlib")
    out = io.StringIO()
    png = tmp_path / "ws.png"
    W.report(step=0.1, plot=str(png), out=out)
    text = out.getvalue()
    assert "does NOT hold" in text and "inside" in text
    assert png.stat().st_size > 10000


def test_cli_help():
    with pytest.raises(SystemExit) as e:
        W.main(["--help"])
    assert e.value.code == 0
