"""The site file's schema: types and ranges of every key, checked with JSON Schema (jsonschema,
pinned in requirements.txt), every error reported at once.

The board sections (`pins`, `gains`, `motion`, `imu`) are built from the firmware's own defaults
(firmware/<kind>/defaults.py: plain dicts, no hardware), so a key the firmware has is a key the
site may set, with the type of its default; RANGES adds the limits the hardware and the
firmware's checks put on them (a value out of them would stop the board's boot or drive a pin
the ESP32 does not have).
"""

import importlib.util
import json

import jsonschema  # pinned in requirements.txt

from tools.rig import image

# ESP32 GPIO (ESP32 technical reference manual, IO_MUX): 0-39 exist; 34-39 are input only.
GPIO_IN = {"type": "integer", "minimum": 0, "maximum": 39}
GPIO_OUT = {"type": "integer", "minimum": 0, "maximum": 33}
# A rate whose period is a whole number of ms (the boards' ticks; firmware board.py checks it).
DIVISORS_OF_1000 = [1, 2, 4, 5, 8, 10, 20, 25, 40, 50, 100, 125, 200, 250, 500, 1000]
STROKE_PULSES = 359  # 457 mm of stroke / 1.27 mm per hall pulse (firmware/motor/units.py)
FRACTION = {"type": "number", "exclusiveMinimum": 0, "maximum": 1}
INT16 = {"type": "integer", "minimum": -32768, "maximum": 32767}
GAIN = {"type": "number", "minimum": 0, "maximum": 1e6}  # firmware/motor/node.py's bounds
LOOP = {"p": GAIN, "i": GAIN, "d": GAIN, "i_clamp": GAIN}
# BNO055 modes the IMU board runs (datasheet BST-BNO055-DS000 table 3-5; firmware/imu/bno055.py
# MODES): the fusion modes, and AMG (raw sensors, for the controller's own attitude estimate)
BNO055_MODES = ["AMG", "IMU", "COMPASS", "M4G", "NDOF_FMC_OFF", "NDOF"]
# Where the defaults of each board section live: (section, name in firmware/<kind>/defaults.py,
# or None for a section the kind has but leaves empty); firmware/<kind>/board.py's BOARD.
SECTIONS = {
    "motor": (("pins", "PINS"), ("gains", "GAINS"), ("motion", "MOTION")),
    "imu": (("pins", "PINS"), ("gains", None), ("imu", "IMU")),
}

RANGES = {  # "kind.section.key[.key]": schema keywords added to the default's type
    "motor.pins.pwm": {"items": GPIO_OUT},
    "motor.pins.dir": {"items": GPIO_OUT},
    "motor.pins.hall": {"items": GPIO_IN},
    "motor.pins.enable": GPIO_OUT,
    "motor.pins.pwm_hz": {"minimum": 10, "maximum": 5000},  # ESCON 50/5 PWM input: 10 Hz-5 kHz
    "motor.gains.position": {"properties": LOOP},
    "motor.gains.velocity": {"properties": LOOP},
    "motor.gains.dead_band": {"minimum": 0, "maximum": 1},
    "motor.gains.velocity_hz": {"enum": DIVISORS_OF_1000},
    "motor.gains.position_hz": {"enum": DIVISORS_OF_1000},
    "motor.motion.v_max_mm_s": {"exclusiveMinimum": 0, "maximum": 1000},
    "motor.motion.lag_ms": {"minimum": 0, "maximum": 1000},
    "motor.motion.soft_min": {"minimum": 0, "maximum": STROKE_PULSES},
    "motor.motion.soft_max": {"minimum": 0, "maximum": STROKE_PULSES},
    "motor.motion.park": {"minimum": 0, "maximum": STROKE_PULSES},
    "motor.motion.home_speed": FRACTION,
    "motor.motion.home_timeout_ms": {"minimum": 1000},
    "motor.motion.stall_ms": {"minimum": 10},
    "motor.motion.stall_speed": FRACTION,
    "motor.motion.link_timeout_ms": {"minimum": 10},
    "motor.motion.debounce_ms": {"minimum": 0, "maximum": 100},
    "motor.motion.tune_duty": {"minimum": 10, "maximum": 90},  # the ESCON's 10-90 % duty
    "motor.motion.tune_ms": {"minimum": 10},
    "motor.motion.tune_margin": {"minimum": 0, "maximum": STROKE_PULSES},
    "motor.motion.state_hz": {"minimum": 1, "maximum": 100},
    "motor.motion.quiet_state_hz": {"minimum": 1, "maximum": 100},
    "motor.motion.status_ms": {"minimum": 100},
    "motor.motion.wdt_ms": {"minimum": 0},
    "motor.motion.slew_ms": {"minimum": 0},
    "imu.pins.i2c": {"type": ["integer", "string"], "enum": [0, 1, "soft"]},
    "imu.pins.scl": GPIO_OUT,
    "imu.pins.sda": GPIO_OUT,
    "imu.pins.freq": {"minimum": 1000, "maximum": 400000},  # the BNO055's maximum: 400 kHz
    "imu.pins.timeout_us": {"minimum": 1},
    "imu.pins.address": {"enum": [0x28, 0x29]},  # COM3 low / high
    "imu.imu.mode": {"enum": BNO055_MODES},
    "imu.imu.placement": {
        "type": ["string", "array"],
        "oneOf": [
            {"enum": ["P%d" % n for n in range(8)]},
            {
                "type": "array",
                "items": {"type": "integer", "minimum": 0, "maximum": 255},
                "minItems": 2,
                "maxItems": 2,
            },
        ],
    },
    "imu.imu.offsets.accel": {"items": INT16},
    "imu.imu.offsets.mag": {"items": INT16},
    "imu.imu.offsets.gyro": {"items": INT16},
    "imu.imu.offsets.accel_radius": INT16,
    "imu.imu.offsets.mag_radius": INT16,
    "imu.imu.offsets_file": {"minLength": 1},
    "imu.imu.rate_hz": {"enum": [n for n in DIVISORS_OF_1000 if n <= 100]},
    "imu.imu.mag_every": {"minimum": 1},
    "imu.imu.calibration_ms": {"minimum": 100},
    "imu.imu.status_ms": {"minimum": 100},
    "imu.imu.boot_ms": {"minimum": 0},
    "imu.imu.retries": {"minimum": 0, "maximum": 10},
    "imu.imu.backoff_ms": {"minimum": 1},
    "imu.imu.backoff_max_ms": {"minimum": 1},
    "imu.imu.wdt_ms": {"minimum": 0},
    "imu.imu.stale_ms": {"minimum": 0},
    "imu.imu.quiet_probe_ms": {"minimum": 1},
}

IMU_MOUNTS = ("base", "top")
NAME = {"type": "string", "pattern": "^[A-Za-z0-9_-]{1,32}$"}  # an MQTT topic level and user
COMMENT = {"type": "string"}
TOPIC_PREFIX = {"type": "string", "pattern": "^[^+#/](?:[^+#]*[^+#/])?$"}
PATTERNS = {
    NAME["pattern"]: "a name of 1-32 letters, digits, - and _ (it is an MQTT user and "
    "a topic level)",
    TOPIC_PREFIX["pattern"]: "a topic prefix: no + or #, no / at either end",
}


def firmware_defaults(kind):
    """{section: defaults dict} of a board kind, from firmware/<kind>/defaults.py (loaded by
    its path: it imports nothing, constructs no hardware)."""
    path = image.FIRMWARE / kind / "defaults.py"
    spec = importlib.util.spec_from_file_location("_firmware_defaults_" + kind, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return {section: getattr(mod, name) if name else {} for section, name in SECTIONS[kind]}


def _typed(value, where):
    """A schema of the JSON type of a default `value` (and its shape), plus RANGES[where]."""
    if isinstance(value, bool):
        schema = {"type": "boolean"}
    elif isinstance(value, int):
        schema = {"type": "integer"}
    elif isinstance(value, float):
        schema = {"type": "number"}
    elif isinstance(value, str):
        schema = {"type": "string"}
    elif isinstance(value, (list, tuple)):
        schema = {"type": "array", "minItems": len(value), "maxItems": len(value)}
        if value:
            schema["items"] = _typed(value[0], None)
    elif isinstance(value, dict):
        schema = {
            "type": "object",
            "additionalProperties": False,
            "properties": {k: _typed(v, where and "%s.%s" % (where, k)) for k, v in value.items()},
        }
    else:
        raise TypeError("%s: no JSON type for %r" % (where, value))
    extra = RANGES.get(where) if where else None
    if extra:
        schema = dict(schema)
        for k, v in extra.items():
            if k in ("items", "properties") and k in schema and isinstance(schema[k], dict):
                merged = dict(schema[k])
                if k == "properties":
                    for name, sub in v.items():
                        merged[name] = dict(merged.get(name, {}), **sub)
                else:
                    merged.update(v)
                schema[k] = merged
            else:
                schema[k] = v
    return schema


def sections_schema(kind):
    """{section: schema} of the board sections a board of `kind` may set."""
    out = {}
    for section, value in firmware_defaults(kind).items():
        s = _typed(value, "%s.%s" % (kind, section))
        if not value:  # a section the firmware leaves empty takes nothing
            s = {"type": "object", "additionalProperties": False, "properties": {}}
        out[section] = s
    return out


def kind_schema(kind):
    """The site's top-level `motor` / `imu` object: the kind's sections, for every board."""
    props = dict(sections_schema(kind), _comment=COMMENT)
    return {"type": "object", "additionalProperties": False, "properties": props}


def board_schema(kind):
    """One entry of `boards` of a known kind."""
    props = {
        "node": NAME,
        "kind": {"enum": [kind]},
        "port": {"type": "string", "minLength": 1},
        "_comment": COMMENT,
    }
    props.update(sections_schema(kind))
    required = ["node", "kind", "port"]
    if kind == "motor":
        props["legs"] = {
            "type": "array",
            "items": {"type": "integer", "minimum": 1, "maximum": 6},
            "minItems": 2,
            "maxItems": 2,
            "uniqueItems": True,
        }
        required.append("legs")
    if kind == "imu":
        # where the board sits (docs/CALIBRATION.md): on the base (the controller's attitude)
        # or on the top plate (the residual measured; optional: the platform runs without it)
        props["mount"] = {"enum": list(IMU_MOUNTS)}
        props["optional"] = {"type": "boolean"}
    return {
        "type": "object",
        "additionalProperties": False,
        "properties": props,
        "required": required,
    }


def site_schema():
    """The site file; the boards' own sections are checked by board_schema(kind)."""
    return {
        "type": "object",
        "additionalProperties": False,
        "required": ["broker", "boards"],
        "properties": {
            "_comment": COMMENT,
            "rig": NAME,
            "broker": {
                "type": "object",
                "additionalProperties": False,
                "required": ["host"],
                "properties": {
                    "host": {"type": "string", "minLength": 1},
                    "port": {"type": "integer", "minimum": 1, "maximum": 65535},
                    "prefix": TOPIC_PREFIX,
                    "keepalive": {"type": "integer", "minimum": 1, "maximum": 65535},
                    "connect_timeout": {"type": "number", "exclusiveMinimum": 0, "maximum": 60},
                    "_comment": COMMENT,
                },
            },
            "wifi": {
                "type": "object",
                "additionalProperties": False,
                "properties": {
                    "ssid": {
                        "type": "string",
                        "minLength": 1,
                        "maxLength": 32,
                    },  # IEEE 802.11: 32 octets
                    "_comment": COMMENT,
                },
            },
            "controller": {
                "type": "object",
                "additionalProperties": False,
                "properties": {
                    "user": NAME,
                    # the attitude the controller compensates (docs/ATTITUDE.md)
                    "attitude": {"enum": ["auto", "chip", "own"]},
                    "_comment": COMMENT,
                },
            },
            "boat": {
                "type": "object",
                "additionalProperties": False,
                "properties": {
                    "imu_lever_arm_m": {
                        "type": "array",
                        "items": {"type": "number", "minimum": -20, "maximum": 20},
                        "minItems": 3,
                        "maxItems": 3,
                    },
                    "_comment": COMMENT,
                },
            },
            "motor": kind_schema("motor"),
            "imu": kind_schema("imu"),
            "boards": {
                "type": "array",
                "minItems": 1,
                "items": {
                    "type": "object",
                    "required": ["node", "kind"],
                    "properties": {"kind": {"enum": list(image.KINDS)}},
                },
            },
        },
    }


def _validator_class():
    base = jsonschema.Draft202012Validator
    # JSON's 30.0 is a float to the firmware's json.loads: it is no integer there (config.merge).
    checker = base.TYPE_CHECKER.redefine(
        "integer", lambda _, x: isinstance(x, int) and not isinstance(x, bool)
    )
    return jsonschema.validators.extend(base, type_checker=checker)


def _path(parts):
    out = ""
    for p in parts:
        out += "[%d]" % p if isinstance(p, int) else ("." if out else "") + str(p)
    return out or "(top level)"


def _message(error):
    """One line for a jsonschema error, in the site's words."""
    v = error.validator
    if v == "additionalProperties":
        known = sorted(error.schema.get("properties", {}))
        unknown = sorted(set(error.instance) - set(known))
        return "unknown key%s %s (known: %s)" % (
            "s" if len(unknown) > 1 else "",
            ", ".join(repr(k) for k in unknown),
            ", ".join(known) or "none",
        )
    if v == "pattern":
        what = PATTERNS.get(error.validator_value, "a value matching %s" % error.validator_value)
        return "%r must be %s" % (error.instance, what)
    if v == "required":
        return error.message.replace("is a required property", "is missing")
    if v == "enum":
        return "%r is not one of %s" % (
            error.instance,
            ", ".join(repr(x) for x in error.validator_value),
        )
    if v == "type":
        want = error.validator_value
        want = " or ".join(want) if isinstance(want, list) else want
        return "%s is %s, must be %s" % (
            _json(error.instance),
            _kind(error.instance),
            {
                "integer": "an integer",
                "number": "a number",
                "array": "a list",
                "object": "an object",
                "boolean": "true or false",
                "string": "a string",
            }.get(want, want),
        )
    return error.message


def _json(x):
    text = json.dumps(x)
    return text if len(text) <= 40 else text[:37] + "..."


def _kind(x):
    if isinstance(x, bool):
        return "a boolean"
    if isinstance(x, (int, float)):
        return "a number"
    return {str: "a string", list: "a list", dict: "an object", type(None): "null"}.get(
        type(x), type(x).__name__
    )


def errors(instance, schema, where=()):
    """Every error of `instance` against `schema`: ["path: message", ...], in document order."""
    found = sorted(
        _validator_class()(schema).iter_errors(instance),
        key=lambda e: [str(p) for p in e.absolute_path],
    )
    out = []
    for e in found:
        if e.validator == "oneOf" and e.context:  # name the alternatives' first complaint
            e = e.context[0]
        out.append("%s: %s" % (_path(list(where) + list(e.absolute_path)), _message(e)))
    return out
