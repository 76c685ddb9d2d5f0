"""The derived channels of a recording (channels.py's module text): the platform's pose from
its legs (forward kinematics), the boat's and the platform's attitudes, and Foxglove's
transforms and scene, computed from the messages as they arrive. foxglove-sdk (and numpy): only
the recorder's process imports this (the controller's process does not).
"""

import json

import numpy as np
from foxglove import messages as fm

from tools.geometry import kinematics as K
from tools.rig.recording.channels import (
    ATTITUDE,
    OWN_ATTITUDE,
    POSE,
    RESIDUAL,
    Spec,
    quat_from_matrix,
    quat_z_to,
    rpy_deg,
    tilt_deg,
)

WORLD, BOAT, BASE, PLATFORM = "world", "boat", "base", "platform"
LINEAR_FK_M = 0.005  # legs moved further than this since the last FK pose: a full FK


def foxglove_spec(topic, cls):
    """A channel of a Foxglove schema (foxglove.messages class: protobuf, as the SDK encodes)."""
    s = cls.get_schema()
    return Spec(topic, s.name, s.encoding, bytes(s.data), "protobuf")


class Derived:
    """Computes the derived channels from the messages as they arrive (see the module text).
    on_message(sub, body, t_ns) -> [(Spec, bytes, publish_time_ns or None)]."""

    def __init__(self, pose_hz=20.0, foxglove=True):
        self.period_ns = int(round(1e9 / pose_hz))
        self.foxglove = foxglove
        self.pv = [None] * 6
        self.sp = [None] * 6
        self.dot = [0.0] * 6  # pulses/s
        self.pv_ns = [0] * 6  # when each leg's state arrived
        self._linear = None  # (pose, its lengths, inverse Jacobian) for _pose_at
        self.pose = None  # the last FK pose (base frame)
        self._guess = K.HOME
        self._next_ns = None
        self.boat = None  # the last boat rotation (row-major 9-tuple)
        if foxglove:
            self.fm = fm
            self.TF = foxglove_spec("/tf", fm.FrameTransforms)
            self.SCENE = foxglove_spec("/scene", fm.SceneUpdate)

    def on_message(self, sub, body, t_ns):
        if sub == "imu":
            return self._imu(body, t_ns)
        if sub == "controller/attitude":
            return self._estimate(body)
        if sub == "controller/residual":
            return ((RESIDUAL, json.dumps(body).encode(), None),)
        if sub.startswith("M") and sub.endswith("/P_Controller_State"):
            try:
                leg = int(sub[1 : sub.index("/")])
            except ValueError:
                return ()
            if 1 <= leg <= 6 and isinstance(body.get("process_value"), (int, float)):
                self.pv[leg - 1] = float(body["process_value"])
                dot = body.get("process_value_dot")  # m/s (SPEC §9.2)
                self.dot[leg - 1] = dot / K.PULSE_M if isinstance(dot, (int, float)) else 0.0
                self.pv_ns[leg - 1] = t_ns
                sp = body.get("set_point")
                self.sp[leg - 1] = float(sp) if isinstance(sp, (int, float)) else None
                return self._pose(t_ns)
        return ()

    # -- the platform from its legs --------------------------------------------------------
    def _pose(self, t_ns):
        if None in self.pv:
            return ()
        if self._next_ns is None:
            self._next_ns = t_ns - t_ns % self.period_ns
        if t_ns < self._next_ns:
            return ()
        while self._next_ns <= t_ns:
            self._next_ns += self.period_ns
        lengths = K.lengths_from_pulses(self.pv)
        pose, (it, res, ok) = K.forward(lengths, self._guess)
        if ok:
            self._guess = pose
        self.pose = pose
        self._linear = (
            pose,
            np.array(K.leg_lengths(pose)),
            np.linalg.inv(np.array(K.jacobian_euler(pose))),
        )
        r = K.rot_xyz(pose[3], pose[4], pose[5])
        roll, pitch, yaw = rpy_deg(r)
        body = {
            "t": t_ns / 1e9,
            "process_value": list(self.pv),
            "set_point": list(self.sp),
            "lengths_m": lengths,
            "x": pose[0],
            "y": pose[1],
            "z": pose[2],
            "phi": pose[3],
            "theta": pose[4],
            "psi": pose[5],
            "roll_deg": roll,
            "pitch_deg": pitch,
            "yaw_deg": yaw,
            "fk_ok": bool(ok),
            "fk_iterations": it,
            "fk_residual_m": res,
        }
        out = [(POSE, json.dumps(body).encode(), None)]
        if self.foxglove:
            out.append((self.TF, self._platform_tf(pose, r, t_ns), None))
            out.append((self.SCENE, self._scene(pose, t_ns), None))
        return out

    # -- the boat from the IMU -------------------------------------------------------------
    def _imu(self, body, t_ns):
        try:
            q = K.quat_normalize(K.quat_from_msg(body["orientation"]))
        except (KeyError, TypeError, ValueError):
            return ()
        boat = K.quat_to_matrix(q)
        self.boat = boat
        br, bp, by = rpy_deg(boat)
        d = {
            "stamp": (body.get("header") or {}).get("stamp"),
            "boat": {"roll": br, "pitch": bp, "yaw": by, "tilt": tilt_deg(boat)},
        }
        pose = self._pose_at(t_ns)
        if pose is not None:
            plat = K.mat_mul(boat, K.rot_xyz(pose[3], pose[4], pose[5]))
            pr, pp, _ = rpy_deg(plat)
            d["platform"] = {"roll": pr, "pitch": pp, "tilt": tilt_deg(plat)}
            d["residual_tilt_deg"] = d["platform"]["tilt"]
        out = [(ATTITUDE, json.dumps(d).encode(), None)]
        if self.foxglove:
            out.append((self.TF, self._boat_tf(q, t_ns), None))
        return out

    def _estimate(self, body):
        """/attitude/estimate: the controller's estimate, beside the chip's last fusion."""
        try:
            q = K.quat_normalize(K.quat_from_msg(body["quaternion"]))
        except (KeyError, TypeError, ValueError):
            return ()
        own = K.quat_to_matrix(q)
        r, p, y = rpy_deg(own)
        d = {
            "stamp": (body.get("header") or {}).get("stamp"),
            "own": {"roll": r, "pitch": p, "yaw": y, "tilt": tilt_deg(own)},
        }
        chip = self.boat
        if chip is not None:
            r, p, y = rpy_deg(chip)
            d["chip"] = {"roll": r, "pitch": p, "yaw": y, "tilt": tilt_deg(chip)}
            # the verticals in the body frame: the rotations' third rows
            dot = sum(own[6 + k] * chip[6 + k] for k in range(3))
            d["difference_deg"] = float(np.degrees(np.arccos(min(1.0, max(-1.0, dot)))))
        return [(OWN_ATTITUDE, json.dumps(d).encode(), None)]

    def _pose_at(self, t_ns):
        """The pose of the legs carried forward to t_ns by their speeds (None before the first
        /platform/pose): FK by the chord method from the last FK pose, with that pose's
        Jacobian inverted once per pose (the legs move ≤ 4 mm in a pose period), so an IMU
        sample costs two 6×6 products, not two 6×6 solves."""
        if self._linear is None:
            return None
        pose0, l0, j_inv = self._linear
        lengths = [
            K.L_ZERO + (self.pv[i] + self.dot[i] * (t_ns - self.pv_ns[i]) / 1e9) * K.PULSE_M
            for i in range(6)
        ]
        dl = np.array(lengths) - l0
        if np.abs(dl).max() > LINEAR_FK_M:  # a jump (homing zeroes the counts): the full FK
            return K.forward(lengths, pose0)[0]
        pose = np.asarray(pose0) + j_inv @ dl
        # a second step with the same Jacobian (the chord method) takes the error of the
        # first (~0.01° after 4 mm) to below 0.001°
        pose = pose + j_inv @ (np.array(lengths) - np.array(K.leg_lengths(pose.tolist())))
        return tuple(pose.tolist())

    # -- Foxglove ----------------------------------------------------------------------------
    def _stamp(self, t_ns):
        return self.fm.Timestamp(sec=t_ns // 1000000000, nsec=t_ns % 1000000000)

    def _tf(self, parent, child, xyz, q, t_ns):
        fm = self.fm
        return fm.FrameTransform(
            timestamp=self._stamp(t_ns),
            parent_frame_id=parent,
            child_frame_id=child,
            translation=fm.Vector3(x=xyz[0], y=xyz[1], z=xyz[2]),
            rotation=fm.Quaternion(x=q[1], y=q[2], z=q[3], w=q[0]),
        )

    def _boat_tf(self, q, t_ns):
        return self.fm.FrameTransforms(
            transforms=[
                self._tf(WORLD, BOAT, (0.0, 0.0, 0.0), q, t_ns),
                self._tf(BOAT, BASE, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), t_ns),
            ]
        ).encode()

    def _platform_tf(self, pose, r, t_ns):
        tfs = [self._tf(BASE, PLATFORM, pose[:3], quat_from_matrix(r), t_ns)]
        for i, v in enumerate(K.leg_vectors(pose)):
            tfs.append(self._tf(BASE, "leg%d" % (i + 1), K.B[i], quat_z_to(v), t_ns))
        return self.fm.FrameTransforms(transforms=tfs).encode()

    def _hexagon(self, frame, joints, colour, t_ns, thickness):
        fm = self.fm
        pts = [fm.Point3(x=j[0], y=j[1], z=j[2]) for j in joints]
        line = fm.LinePrimitive(
            type=fm.LinePrimitiveLineType.LineLoop, thickness=thickness, points=pts, color=colour
        )
        return fm.SceneEntity(
            timestamp=self._stamp(t_ns), frame_id=frame, id=frame, frame_locked=True, lines=[line]
        )

    def _scene(self, pose, t_ns):
        fm = self.fm
        r = K.rot_xyz(pose[3], pose[4], pose[5])
        pts = []
        for i in range(6):
            b = K.B[i]
            p = K.mat_vec(r, K.P[i])
            pts.append(fm.Point3(x=b[0], y=b[1], z=b[2]))
            pts.append(fm.Point3(x=pose[0] + p[0], y=pose[1] + p[1], z=pose[2] + p[2]))
        legs = fm.SceneEntity(
            timestamp=self._stamp(t_ns),
            frame_id=BASE,
            id="legs",
            frame_locked=True,
            lines=[
                fm.LinePrimitive(
                    type=fm.LinePrimitiveLineType.LineList,
                    thickness=0.03,
                    points=pts,
                    color=fm.Color(r=0.9, g=0.6, b=0.1, a=1.0),
                )
            ],
        )
        return fm.SceneUpdate(
            entities=[
                self._hexagon(BASE, K.B, fm.Color(r=0.4, g=0.4, b=0.45, a=1.0), t_ns, 0.04),
                self._hexagon(PLATFORM, K.P, fm.Color(r=0.2, g=0.5, b=0.9, a=1.0), t_ns, 0.04),
                legs,
            ]
        ).encode()
