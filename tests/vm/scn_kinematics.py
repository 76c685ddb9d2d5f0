# Scenario: tools/geometry/kinematics.py and tools/geometry/limiter.py on fixed inputs. Runs
# unchanged in the MicroPython VM (tools/ mapped to /lib: `import kinematics`) and under CPython
# (tools/ on PYTHONPATH); prints one JSON line. Floats: compared with a tolerance
# (tests/test_kinematics).
import json
import sys

import kinematics as K
import limiter as L

D = K._DEG
POSES = [
    K.HOME,
    (0.0, 0.0, 1.30, 0.0, 0.0, 0.0),
    (0.03, -0.02, 1.25, 3 * D, -2 * D, 7 * D),
    (-0.05, 0.04, 1.12, -4 * D, 4.5 * D, -9 * D),
    (0.1, 0.1, 1.35, 8 * D, 6 * D, 20 * D),
]


def rounded(v):
    if isinstance(v, float):
        return v
    if isinstance(v, (list, tuple)):
        return [rounded(x) for x in v]
    return v


out = {"impl": sys.implementation.name}
out["B"] = [list(b) for b in K.B]
out["P"] = [list(p) for p in K.P]
out["lengths"] = [K.leg_lengths(q) for q in POSES]
out["pulses_home"] = K.pulses(K.leg_lengths(K.HOME))
out["jacobian"] = [K.jacobian(q) for q in POSES[2:4]]
out["jacobian_euler"] = K.jacobian_euler(POSES[3])
out["omega"] = list(K.euler_rates_to_omega(POSES[3], (0.1, -0.2, 0.3)))
out["forces_home"] = K.leg_forces(K.HOME, [0.0, 0.0, 98.1, 0.0, 0.0, 0.0])
out["forces_tilted"] = K.leg_forces(POSES[2], [1.0, -2.0, 98.1, 0.5, -0.3, 0.2])
fk = []
for q in POSES[1:]:
    pose, info = K.forward(K.leg_lengths(q), K.HOME)
    fk.append([list(pose), info[0], info[1], info[2]])
near = [v + 1e-4 for v in POSES[2]]
pose, info = K.forward(K.leg_lengths(POSES[2]), near)
fk.append([list(pose), info[0], info[1], info[2]])
out["fk"] = fk
j = K.jacobian(K.HOME)
out["sv_home"] = K.singular_values(j)
out["manip_home"] = K.manipulability(j)
out["cond_home"] = K.condition(j)
out["sv_tilted"] = K.singular_values(K.jacobian(POSES[3]))
out["solve"] = K.solve([[2.0, 1.0, -1.0], [-3.0, -1.0, 2.0], [-2.0, 1.0, 2.0]], [8.0, -11.0, -3.0])

q_ref = K.quat_from_rpy(1 * D, -2 * D, 123 * D)
atts = [
    (0.0, 0.0, 0.0, 0.0),
    (3 * D, 0.0, 0.0, 0.0),
    (-2 * D, 1.5 * D, 4 * D, 0.05),
    (8 * D, -7 * D, 15 * D, 0.2),
]
comp = []
for r, p, y, h in atts:
    q_now = K.quat_mul(q_ref, K.quat_from_rpy(r, p, y))
    pose, ls = L.compensating_pose(q_ref, q_now, h)
    comp.append([list(pose), ls, L.relative_attitude(q_ref, q_now)])
out["compensating"] = comp

lim = []
prev = (0.0,) * 6
for offset, rate in [
    ((0.0, 0.0, 0.05, 2 * D, 0.0, 0.0), None),
    ((0.0, 0.0, 0.05, 2 * D, 0.0, 0.0), (0.0, 0.0, 0.1, 0.1, 0.0, 0.0)),
    ((0.0, 0.0, 0.5, 0.0, 0.0, 0.0), None),
    ((0.0, 0.0, -0.3, 0.1, 0.1, 0.0), (0.0, 0.0, 0.3, 0.2, 0.0, 0.0)),
]:
    r = L.limit_pose(offset, rate, prev, 0.02)
    lim.append([r.s, r.u, r.set_point, r.set_point_dot, r.headroom])
    prev = r.offset
out["limiter"] = lim
print(json.dumps(rounded(out)))
