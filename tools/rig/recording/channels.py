"""The channels of a recording: a schema for every MQTT topic, and the channels derived from
the messages as they arrive (the platform's pose, attitudes, Foxglove transforms and scene).

A channel is a `Spec`: topic, schema (name, encoding, bytes) and message encoding, the three
things an MCAP channel and a Foxglove WebSocket channel both need.

MQTT topics (SPEC §9.2) keep their names (`stewart/imu`, ...) and carry their JSON payloads as
they came, each with a JSON schema ("jsonschema" / "json"). A payload that is not a JSON object
goes to `/invalid` ({"topic", "payload"}: the text), so every channel holds valid JSON.

Derived channels (derived.py's `Derived.on_message`), computed from what arrives:
- `/platform/pose` (JSON, `pose_hz`, default 20 Hz on a fixed grid, once all six legs have
  reported): forward kinematics (tools/geometry/kinematics.py, Newton from the last pose) of the
  six legs' latest `process_value`s; with the pulses, set points and lengths it was made from.
- `/attitude` (JSON, one per `stewart/imu`): the boat's roll, pitch, yaw and tilt from the IMU's
  quaternion, the platform's in the world (the boat's rotation × the pose's), and the residual
  tilt (the platform's: the angle of its z axis from the vertical). The pose here is the FK of
  the legs carried forward to the sample's arrival by their `process_value_dot` (a leg's state
  is up to one state period old; at the sea's 12°/s that is worth ~0.5° if left out).
- `/attitude/estimate` (JSON, one per `stewart/controller/attitude`): the controller's own
  attitude estimate (docs/ATTITUDE.md) as roll, pitch, yaw and tilt, beside the chip's last
  fusion (`/attitude`'s boat) and the angle between the two verticals, so a recording has
  both sources whichever the controller compensated.
- `/residual/measured` (JSON, with every `stewart/controller/residual`): the top plate's
  tilt as the top IMU measures it (tools/rig/controller/residual.py), beside `/truth` in an
  emulated run's recording.
- `/tf` (foxglove.FrameTransforms): world → boat (the IMU's attitude) and boat → base (identity:
  the IMU is mounted aligned with the base, as the controller assumes) with every IMU sample;
  base → platform (the FK pose) and base → leg1…leg6 (at the base joint, z along the leg) with
  every pose.
- `/scene` (foxglove.SceneUpdate, with every pose): the base and the platform as hexagons of
  their joints (in their frames) and the six legs as lines (base frame).
"""

import json
import math

from tools.geometry import kinematics as K

JSON_SCHEMA = "jsonschema"


class Spec:
    """One channel: topic, schema name/encoding/data (bytes), message encoding."""

    __slots__ = ("topic", "schema_name", "schema_encoding", "schema_data", "message_encoding")

    def __init__(self, topic, schema_name, schema_encoding, schema_data, message_encoding):
        self.topic = topic
        self.schema_name = schema_name
        self.schema_encoding = schema_encoding
        self.schema_data = schema_data
        self.message_encoding = message_encoding

    def __repr__(self):
        return "Spec(%r, %r)" % (self.topic, self.schema_name)


def json_spec(topic, name, schema):
    return Spec(topic, name, JSON_SCHEMA, json.dumps(schema, sort_keys=True).encode(), "json")


# -- JSON schemas of the MQTT payloads (SPEC §9.2; ROS field names) --------------------------------
def _obj(props, required=(), extra=True):
    d = {"type": "object", "properties": props}
    if required:
        d["required"] = list(required)
    if not extra:
        d["additionalProperties"] = False
    return d


NUM = {"type": "number"}
INT = {"type": "integer"}
STR = {"type": "string"}
BOOL = {"type": "boolean"}
NULLABLE_STR = {"type": ["string", "null"]}
XYZ = _obj({"x": NUM, "y": NUM, "z": NUM}, ("x", "y", "z"))
HEADER = _obj({"seq": INT, "stamp": NUM, "frame_id": STR}, ("stamp",))
SIX = {"type": "array", "items": NUM, "minItems": 6, "maxItems": 6}

IMU = _obj(
    {
        "header": HEADER,
        "orientation": _obj({"x": NUM, "y": NUM, "z": NUM, "w": NUM}, "xyzw"),
        "orientation_covariance": {"type": "array", "items": NUM},
        "angular_velocity": XYZ,
        "angular_velocity_covariance": {"type": "array"},
        "linear_acceleration": XYZ,
        "linear_acceleration_covariance": {"type": "array"},
    },
    ("header", "orientation"),
)
MAG = _obj({"header": HEADER, "magnetic_field": XYZ}, ("header", "magnetic_field"))
TWIST = _obj(  # geometry_msgs/TwistStamped: stewart/speed (SPEC §9.2)
    {"header": HEADER, "twist": _obj({"linear": XYZ, "angular": XYZ}, ("linear",))},
    ("twist",),
)
ESTIMATE = _obj(  # geometry_msgs/QuaternionStamped and the estimate's own fields
    {
        "header": HEADER,
        "quaternion": _obj({"x": NUM, "y": NUM, "z": NUM, "w": NUM}, "xyzw"),
        "gyro_bias": XYZ,
        "turning": BOOL,
        "speed_known": BOOL,
    },
    ("header", "quaternion"),
)
CONTROLLER_STATE = _obj(
    {  # the thesis' P/V_Controller_State (firmware/motor: one per leg and loop)
        "header": HEADER,
        "set_point": NUM,
        "process_value": NUM,
        "process_value_dot": NUM,
        "error": NUM,
        "time_step": NUM,
        "command": NUM,
        "p": NUM,
        "i": NUM,
        "d": NUM,
        "i_clamp": NUM,
        "antiwindup": BOOL,
        "state": STR,
    },
    ("set_point", "process_value"),
)
CONTROLLER_SETTING = _obj(
    {"set_point": NUM, "p": NUM, "i": NUM, "d": NUM, "i_clamp": NUM, "antiwindup": BOOL}
)
SETPOINTS = _obj({"stamp": NUM, "set_point": SIX, "set_point_dot": SIX}, ("stamp", "set_point"))
COMMAND = _obj({"cmd": STR}, ("cmd",))
NODE_STATUS = _obj(
    {
        "online": BOOL,
        "node": STR,
        "kind": STR,
        "state": STR,
        "fault": NULLABLE_STR,
        "halted": NULLABLE_STR,
        "homed": BOOL,
        "uptime_ms": NUM,
        "version": STR,
    }
)
ERROR = _obj({"error": STR})
CALIBRATION = _obj({"sys": INT, "gyro": INT, "accel": INT, "mag": INT})
RPY = _obj({"roll": NUM, "pitch": NUM, "yaw": NUM})
HOLD = _obj({"boards": {"type": "array", "items": STR}, "why": STR, "held_s": NUM, "ended": STR})
CONTROLLER_STATUS = _obj(
    {
        "state": STR,
        "reason": NULLABLE_STR,
        "t": NUM,
        "boat_deg": RPY,
        "lead_ms": NUM,
        "rtt_ms": {"type": ["number", "null"]},
        "set_point": SIX,
        "holding": BOOL,
        "hold": HOLD,  # while a gap in the boards' streams is ridden through
        "board_gaps": INT,
        "imu_gaps": INT,
        "last_hold": {"anyOf": [HOLD, {"type": "null"}]},
    },
    ("state",),
)
# what the controller did about a fault: a hold began or ended, an abort (controller/holds.py)
CONTROLLER_ERROR = _obj(
    {"node": STR, "about": STR, "error": STR, "state": STR, "hold": HOLD}, ("about", "error")
)
ANY = {"type": "object"}
INVALID = _obj({"topic": STR, "payload": STR}, ("topic", "payload"))

# (the topic below the prefix: exact, or a "*" segment), schema name, schema
MQTT_SCHEMAS = (
    ("imu", "sensor_msgs/Imu", IMU),
    ("imu/raw", "sensor_msgs/Imu", IMU),
    ("speed", "geometry_msgs/TwistStamped", TWIST),
    ("controller/attitude", "stewart/AttitudeEstimate", ESTIMATE),
    ("mag", "sensor_msgs/MagneticField", MAG),
    ("imu/calibration", "stewart/ImuCalibration", CALIBRATION),
    ("imu/offsets", "stewart/ImuOffsets", ANY),
    ("imu*", "sensor_msgs/Imu", IMU),  # a second IMU board (the top plate's imu2)
    ("imu*/mag", "sensor_msgs/MagneticField", MAG),
    ("imu*/calibration", "stewart/ImuCalibration", CALIBRATION),
    ("imu*/offsets", "stewart/ImuOffsets", ANY),
    ("M*/P_Controller_State", "stewart/P_Controller_State", CONTROLLER_STATE),
    ("M*/V_Controller_State", "stewart/V_Controller_State", CONTROLLER_STATE),
    ("M*/P_Controller_Setting", "stewart/P_Controller_Setting", CONTROLLER_SETTING),
    ("M*/V_Controller_Setting", "stewart/V_Controller_Setting", CONTROLLER_SETTING),
    ("M*/tune", "stewart/Tune", ANY),
    ("setpoints", "stewart/Setpoints", SETPOINTS),
    ("cmd", "stewart/Command", COMMAND),
    ("node/*/cmd", "stewart/Command", COMMAND),
    ("node/*/status", "stewart/NodeStatus", NODE_STATUS),
    ("node/*/error", "stewart/Error", ERROR),
    ("controller/status", "stewart/ControllerStatus", CONTROLLER_STATUS),
    ("controller/error", "stewart/ControllerError", CONTROLLER_ERROR),
    ("controller/residual", "stewart/ResidualMeasured", ANY),
)

# What the controller publishes (tools/rig/controller.py); a recording made inside the
# controller process records these as it sends them, not as the broker echoes them back.
CONTROLLER_OUTPUTS = (
    "setpoints",
    "cmd",
    "node/*/cmd",
    "controller/status",
    "controller/error",
    "controller/attitude",
    "controller/residual",
    "M*/P_Controller_Setting",
    "M*/V_Controller_Setting",
)


def _match(pattern, sub):
    ps, ss = pattern.split("/"), sub.split("/")
    if len(ps) != len(ss):
        return False
    for p, s in zip(ps, ss):
        if p == "*" or (p.endswith("*") and s.startswith(p[:-1]) and s[len(p) - 1 :].isdigit()):
            continue
        if p != s:
            return False
    return True


def mqtt_schema(sub):
    """(schema name, JSON schema) for a topic below the prefix."""
    for pattern, name, schema in MQTT_SCHEMAS:
        if _match(pattern, sub):
            return name, schema
    return "stewart/Message", ANY


def is_controller_output(sub):
    return any(_match(p, sub) for p in CONTROLLER_OUTPUTS)


def stamp_ns(body):
    """The payload's own stamp (header.stamp or stamp, s) in ns, or None."""
    h = body.get("header")
    s = h.get("stamp") if isinstance(h, dict) else body.get("stamp")
    if isinstance(s, (int, float)) and not isinstance(s, bool) and math.isfinite(s) and s >= 0:
        return int(round(s * 1e9))
    return None


# -- derived channels ------------------------------------------------------------------------------
DEG = 180.0 / math.pi
POSE = json_spec(
    "/platform/pose",
    "stewart/PlatformPose",
    _obj(
        {
            "t": NUM,
            "process_value": SIX,
            "set_point": SIX,
            "lengths_m": SIX,
            "x": NUM,
            "y": NUM,
            "z": NUM,
            "phi": NUM,
            "theta": NUM,
            "psi": NUM,
            "roll_deg": NUM,
            "pitch_deg": NUM,
            "yaw_deg": NUM,
            "fk_ok": BOOL,
            "fk_iterations": INT,
            "fk_residual_m": NUM,
        },
        ("process_value", "x", "y", "z", "phi", "theta", "psi"),
    ),
)
ATTITUDE = json_spec(
    "/attitude",
    "stewart/Attitude",
    _obj(
        {
            "stamp": NUM,
            "boat": _obj({"roll": NUM, "pitch": NUM, "yaw": NUM, "tilt": NUM}),
            "platform": _obj({"roll": NUM, "pitch": NUM, "tilt": NUM}),
            "residual_tilt_deg": NUM,
        }
    ),
)
ESTIMATE_RPY = _obj({"roll": NUM, "pitch": NUM, "yaw": NUM, "tilt": NUM})
OWN_ATTITUDE = json_spec(
    "/attitude/estimate",
    "stewart/AttitudeEstimateDeg",
    _obj(
        {
            "stamp": {"type": ["number", "null"]},
            "own": ESTIMATE_RPY,
            "chip": ESTIMATE_RPY,
            "difference_deg": NUM,
        },
        ("own",),
    ),
)
TRUTH = json_spec(
    "/truth",
    "stewart/GroundTruth",
    _obj(
        {
            "t": NUM,
            "boat_roll": NUM,
            "boat_pitch": NUM,
            "boat_tilt": NUM,
            "plat_roll": NUM,
            "plat_pitch": NUM,
            "plat_tilt": NUM,
            "leg_speed": NUM,
            "fk_ok": BOOL,
        }
    ),
)
RESIDUAL = json_spec(
    "/residual/measured",
    "stewart/ResidualMeasured",
    _obj(
        {
            "stamp": {"type": ["number", "null"]},
            "measured": BOOL,
            "node": STR,
            "tilt_deg": NUM,
            "roll_deg": NUM,
            "pitch_deg": NUM,
            "mean_tilt_deg": NUM,
            "rel_roll_deg": NUM,
            "rel_pitch_deg": NUM,
            "model_disagreement_deg": NUM,
        },
        ("measured",),
    ),
)
POLL = json_spec("/controller/poll", "stewart/ControllerPoll", _obj({}))
INVALID_SPEC = json_spec("/invalid", "stewart/InvalidPayload", INVALID)


def tilt_deg(r):
    """Angle between the z axis of rotation r (row-major 9-tuple) and the vertical (°)."""
    return math.degrees(math.acos(max(-1.0, min(1.0, r[8]))))


def quat_from_matrix(r):
    """Unit quaternion (w, x, y, z) of a rotation matrix (row-major 9-tuple; Shepperd)."""
    tr = r[0] + r[4] + r[8]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = (0.25 * s, (r[7] - r[5]) / s, (r[2] - r[6]) / s, (r[3] - r[1]) / s)
    elif r[0] > r[4] and r[0] > r[8]:
        s = 2.0 * math.sqrt(1.0 + r[0] - r[4] - r[8])
        q = ((r[7] - r[5]) / s, 0.25 * s, (r[1] + r[3]) / s, (r[2] + r[6]) / s)
    elif r[4] > r[8]:
        s = 2.0 * math.sqrt(1.0 + r[4] - r[0] - r[8])
        q = ((r[2] - r[6]) / s, (r[1] + r[3]) / s, 0.25 * s, (r[5] + r[7]) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + r[8] - r[0] - r[4])
        q = ((r[3] - r[1]) / s, (r[2] + r[6]) / s, (r[5] + r[7]) / s, 0.25 * s)
    return K.quat_normalize(q)


def quat_z_to(v):
    """The shortest rotation (w, x, y, z) that turns +z onto the direction of v."""
    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    x, y, z = v[0] / n, v[1] / n, v[2] / n
    # axis ẑ × v = (-y, x, 0), angle acos(z): half-angle form without trigonometry
    w = 1.0 + z
    if w < 1e-12:
        return (0.0, 1.0, 0.0, 0.0)
    return K.quat_normalize((w, -y, x, 0.0))


def rpy_deg(r):
    roll, pitch, yaw = K.zyx_from_matrix(r)
    return roll * DEG, pitch * DEG, yaw * DEG
