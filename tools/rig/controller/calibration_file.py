"""The platform's calibration file: what `stewart calibrate platform|level` found, kept beside
the site (site/<rig>.calibration.json) and used by the controller from then on
(docs/CALIBRATION.md).

    {"kind": "stewart-calibration", "version": 1, "rig": "thesis-rig",
     "method": "platform" | "level", "created": "2026-12-25T03:10:00Z",
     "base_imu_deg": [roll, pitch, yaw],       # the base IMU's mounting on the base
     "plate_deg": [roll, pitch],               # the top plate's correction (see below)
     "top_imu_deg": [roll, pitch, yaw] | null, # the top IMU's mounting (see `levels`)
     "levels": "plate" | "top_imu",            # what plate_deg levels
     "fit": {...}}                             # residual, confidence, observability (reported)

`stewart calibrate yaw` (at sea, mount_yaw.py) stores the base IMU's mounting yaw it
estimated as base_imu_deg's yaw (the still calibrations leave it 0: they cannot see it) and
what the estimate said as fit["yaw_at_sea"] ({"yaw_deg", "fit_deg", "lag_ms", "misfit",
"seconds", "created"}): the format is unchanged, a file without it is read as before.

Angles in degrees, ZYX (roll, pitch, yaw) mountings as host_emulator.build's. `plate_deg`:
the constant tilt the controller adds to every commanded pose (the compensating pose's
rotation times Rz·Ry·Rx of it): what levels, when the base is level, the top plate
(`levels` "plate": calibrate level, or calibrate platform told the top IMU's mounting on the
plate by a level calibration; `top_imu_deg` is then that mounting, which the residual and the
trim take out) or the top IMU's own frame (`levels` "top_imu": calibrate platform alone;
`top_imu_deg` is then the top IMU as seen through the plate, the plate's own tilt in it).
Without `levels` (older files): "plate" for a level calibration, "top_imu" for a platform one.

load() checks the file against SCHEMA (jsonschema, as the site's); a missing file gives
None (the design), a corrupt one, another rig's or another kind's raises CalibrationError
with a message that says what is wrong: the controller then says so and uses the design.
"""

import datetime
import json
import math
import pathlib

import jsonschema

from tools.geometry import kinematics as K

KIND = "stewart-calibration"
VERSION = 1
LIMIT_DEG = 10.0  # no mounting or correction is this far off: a file saying so is wrong

_ANGLE = {"type": "number", "minimum": -LIMIT_DEG, "maximum": LIMIT_DEG}
_RPY = {"type": "array", "items": _ANGLE, "minItems": 3, "maxItems": 3}
SCHEMA = {
    "type": "object",
    "required": ["kind", "version", "rig", "method", "created", "base_imu_deg", "plate_deg"],
    "additionalProperties": False,
    "properties": {
        "kind": {"const": KIND},
        "version": {"const": VERSION},
        "rig": {"type": "string", "minLength": 1},
        "method": {"enum": ["platform", "level"]},
        "created": {"type": "string", "minLength": 1},
        "base_imu_deg": _RPY,
        "plate_deg": {"type": "array", "items": _ANGLE, "minItems": 2, "maxItems": 2},
        "top_imu_deg": {"oneOf": [_RPY, {"type": "null"}]},
        "levels": {"enum": ["plate", "top_imu"]},
        "fit": {"type": "object"},
        "_comment": {"type": "string"},
    },
}
DEG = math.pi / 180.0


def utc_now():
    """Now, as the file's `created`: 2026-12-25T03:10:00Z."""
    return datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


class CalibrationError(ValueError):
    """The calibration file cannot be used; the message says why."""


class Calibration:
    """A calibration in radians: base_imu (roll, pitch, yaw), plate (roll, pitch), top_imu
    (roll, pitch, yaw) or None; method, created, rig, fit, path."""

    def __init__(
        self,
        base_imu,
        plate,
        top_imu=None,
        method="platform",
        rig="",
        created=None,
        fit=None,
        levels=None,
    ):
        self.levels = levels or ("plate" if method == "level" else "top_imu")
        self.base_imu = tuple(base_imu)
        self.plate = tuple(plate)
        self.top_imu = None if top_imu is None else tuple(top_imu)
        self.method = method
        self.rig = rig
        self.created = created or utc_now()
        self.fit = fit or {}
        self.path = None

    def as_dict(self):
        def deg(v):
            return [round(x / DEG, 5) for x in v]

        return {
            "kind": KIND,
            "version": VERSION,
            "rig": self.rig,
            "method": self.method,
            "created": self.created,
            "base_imu_deg": deg(self.base_imu),
            "plate_deg": deg(self.plate),
            "top_imu_deg": None if self.top_imu is None else deg(self.top_imu),
            "levels": self.levels,
            "fit": self.fit,
        }

    @classmethod
    def from_dict(cls, d):
        top = d.get("top_imu_deg")
        return cls(
            [v * DEG for v in d["base_imu_deg"]],
            [v * DEG for v in d["plate_deg"]],
            None if top is None else [v * DEG for v in top],
            d["method"],
            d["rig"],
            d["created"],
            d.get("fit"),
            d.get("levels"),
        )

    def vertical(self):
        """The vertical the base saw at the calibration, in the base's frame (a level
        calibration's pose's z axis), or None (not known: a platform calibration's)."""
        pose = self.fit.get("pose_deg") if self.method == "level" else None
        if not pose or len(pose) != 3:
            return None
        r = K.rot_xyz(*(v * DEG for v in pose))
        return (r[2], r[5], r[8])

    def describe(self):
        """One line for the status and the log."""
        return "%s calibration of %s, %s (%s), levels the %s" % (
            self.method,
            self.rig,
            self.created,
            self.path or "not saved",
            "plate" if self.levels == "plate" else "top IMU",
        )


def with_yaw(cal, yaw, at_sea):
    """`cal` with the base IMU's mounting yaw (rad) estimated at sea, and what the estimate
    said (`at_sea`, a dict: fit["yaw_at_sea"]); the rest as it was."""
    fit = dict(cal.fit, yaw_at_sea=at_sea)
    base = (cal.base_imu[0], cal.base_imu[1], yaw)
    out = Calibration(
        base, cal.plate, cal.top_imu, cal.method, cal.rig, cal.created, fit, cal.levels
    )
    out.path = cal.path
    return out


def path_beside(site_path):
    """site/<rig>.json -> site/<rig>.calibration.json."""
    p = pathlib.Path(site_path)
    stem = p.name[: -len(".json")] if p.name.endswith(".json") else p.name
    return p.with_name(stem + ".calibration.json")


def save(cal, path):
    path = pathlib.Path(path)
    path.write_text(json.dumps(cal.as_dict(), indent=2) + "\n")
    cal.path = str(path)
    return path


def load(path, rig=None):
    """The calibration at `path` (None if there is none); CalibrationError if it is corrupt,
    not a calibration, or another rig's (`rig`: the site's)."""
    path = pathlib.Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        return None
    except OSError as e:
        raise CalibrationError("%s cannot be read: %s" % (path, e.strerror or e)) from None
    try:
        raw = json.loads(text)
    except ValueError as e:
        raise CalibrationError("%s is not valid JSON (%s)" % (path, e)) from None
    if not isinstance(raw, dict) or raw.get("kind") != KIND:
        raise CalibrationError('%s is not a calibration file (no "kind": "%s")' % (path, KIND))
    problems = sorted(
        jsonschema.Draft202012Validator(SCHEMA).iter_errors(raw), key=lambda e: list(e.path)
    )
    if problems:
        e = problems[0]
        where = ".".join(str(p) for p in e.absolute_path) or "(top level)"
        raise CalibrationError("%s: %s: %s" % (path, where, e.message))
    if rig is not None and raw["rig"] != rig:
        raise CalibrationError(
            "%s is the calibration of rig %r, not of %r" % (path, raw["rig"], rig)
        )
    cal = Calibration.from_dict(raw)
    cal.path = str(path)
    return cal


def load_or_design(path, rig=None):
    """(Calibration or None, a line for the log): a file that cannot be used is refused with
    its reason, and the design is used."""
    try:
        cal = load(path, rig)
    except CalibrationError as e:
        return None, "design: calibration refused: %s" % e
    if cal is None:
        return None, "design (no calibration at %s)" % path
    return cal, cal.describe()
