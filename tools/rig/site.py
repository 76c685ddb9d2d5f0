"""A rig's site configuration and its secrets: the broker, the boards and their serial ports,
pins, gains and motion where they differ from the firmware's defaults; the WiFi and MQTT
passwords in a separate untracked file. From them: each board's board.json (SPEC §9.1).

    site/<rig>.json             tracked: broker, boards (node, kind, legs, port), overrides
    site/<rig>.secrets.json     untracked (.gitignore): WiFi and MQTT passwords
    site/secrets.template.json  the template for the latter

    stewart site check site/thesis-rig.json
    stewart site board-json site/thesis-rig.json motor1      # passwords masked

Site file:

    {"rig": "thesis-rig",
     "broker": {"host": "192.168.1.10", "port": 1883, "prefix": "stewart"},
     "wifi": {"ssid": "stewart-rig"},
     "controller": {"user": "host", "attitude": "own"},  # the attitude compensated
     "boat": {"imu_lever_arm_m": [0.0, 0.0, 0.5]},     # the IMU from the centre of rotation
     "motor": {"gains": {...}, "motion": {...}},       # every motor board of this rig
     "imu": {"imu": {...}},                            # every IMU board
     "boards": [{"node": "motor1", "kind": "motor", "legs": [1, 2], "port": "/dev/ttyUSB0",
                 "pins": {...}}, ...]}                 # and per board

An IMU board sits on the base (`"mount": "base"`, the default: the controller's attitude) or
on the top plate (`"mount": "top"`: the residual measured, docs/CALIBRATION.md); the top one
is optional (`"optional"`, default true for it: the platform runs without it) and publishes
on topics of its own, <prefix>/<node> and <prefix>/<node>/mag (board.json imu.topic,
imu.mag_topic).

Types and ranges of every key are checked against tools/rig/site_schema.py (JSON Schema, built
from the firmware's defaults), every problem reported at once. Secrets file:
{"wifi": {"password": "..."}, "mqtt": {"motor1": "...", ..., "host": "..."}}. Every board logs
in to the broker as its node name; the controller as `controller.user`. The broker's files
(password file, ACL, config) are tools/rig/mosquitto.py's.
"""

import copy
import json
import os
import pathlib

from tools.rig import image, ota, site_schema

PLACEHOLDER = "CHANGE-ME"
IMU_LEVER_ARM_M = (0.0, 0.0, 0.5)  # boat.imu_lever_arm_m when the site does not say (SPEC §9.5)
MASK = "***"
SECRETS_TEMPLATE = "secrets.template.json"
SECRETS_ENV = "STEWART_SECRETS"  # a secrets file's path instead of <rig>.secrets.json


class SiteError(ValueError):
    """The site configuration or its secrets are wrong; the message says where and how
    (`errors`: every problem found, one line each)."""

    def __init__(self, message, errors=None):
        super().__init__(message)
        self.errors = errors or [message]


def firmware_sections(kind):
    """{section: defaults dict} a board.json of `kind` may override
    (firmware/<kind>/defaults.py)."""
    return site_schema.firmware_defaults(kind)


def _merge(a, b):
    out = copy.deepcopy(a)
    for k, v in b.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def validate(raw, secrets_name="<rig>.secrets.json"):
    """Every problem of a site file's content, ["where: what", ...] (empty: none)."""
    errors = site_schema.errors(raw, site_schema.site_schema())
    for i, line in enumerate(errors):
        if line.startswith("wifi: unknown key 'password'"):
            errors[i] = line + " (the password is a secret: it goes into %s)" % secrets_name
    boards = raw.get("boards") if isinstance(raw, dict) else None
    if not isinstance(boards, list):
        return errors
    controller = raw.get("controller") if isinstance(raw.get("controller"), dict) else {}
    nodes = {controller.get("user", "host"): "the controller"}
    ports, legs_of, mounts = {}, {}, {}
    for i, b in enumerate(boards):
        if not isinstance(b, dict) or b.get("kind") not in image.KINDS:
            continue  # the site schema has said why
        where = "boards[%d]" % i
        errors += site_schema.errors(b, site_schema.board_schema(b["kind"]), ["boards", i])
        node, port = b.get("node"), b.get("port")
        if isinstance(node, str):
            if node in nodes:
                errors.append(
                    "%s: the node name %s is used twice (also %s)" % (where, node, nodes[node])
                )
            nodes.setdefault(node, "board " + node)
        if isinstance(port, str):
            if port in ports:
                errors.append("%s: port %s is also board %s's" % (where, port, ports[port]))
            ports.setdefault(port, node)
        if b["kind"] == "imu":
            mount = b.get("mount", "base")
            if mount in mounts:
                errors.append(
                    "%s: a second IMU board on the %s (also %s): one on the base, one on top"
                    % (where, mount, mounts[mount])
                )
            mounts.setdefault(mount, node)
        legs = b.get("legs")
        if b["kind"] == "imu" and legs is not None:
            errors.append('%s: an imu board drives no legs (remove "legs")' % where)
        elif b["kind"] == "motor" and isinstance(legs, list):
            for n in legs:
                if isinstance(n, int) and n in legs_of:
                    errors.append("%s: leg %d is also driven by board %s" % (where, n, legs_of[n]))
                legs_of.setdefault(n, node)
    return errors


class Board:
    def __init__(self, node, kind, legs, port, sections, mount=None, optional=False):
        self.node = node
        self.kind = kind
        self.legs = legs
        self.port = port
        self.sections = sections  # {"pins": {...}, "gains": {...}, ...} site + board overrides
        self.mount = mount  # an IMU board: "base" or "top" (the top plate's: the residual)
        self.optional = optional  # the platform runs without it (the top IMU)

    def __repr__(self):
        return "<Board %s %s %s on %s>" % (self.node, self.kind, self.legs or "", self.port)


class Site:
    """A validated site (load() checks it first)."""

    def __init__(self, path, raw, secrets_path):
        self.path = pathlib.Path(path)
        self.raw = raw
        self.secrets_path = pathlib.Path(secrets_path)
        self._secrets = None
        self.rig = raw.get("rig") or self.path.stem
        b = raw["broker"]
        self.broker = {
            "host": b["host"],
            "port": b.get("port", 1883),
            "prefix": b.get("prefix", "stewart"),
        }
        for k in ("keepalive", "connect_timeout"):
            if k in b:
                self.broker[k] = b[k]
        self.prefix = self.broker["prefix"]
        self.wifi_ssid = raw.get("wifi", {}).get("ssid")
        self.controller_user = raw.get("controller", {}).get("user", "host")
        self.attitude = raw.get("controller", {}).get("attitude")  # None: the controller's
        # where the IMU sits from the boat's centre of rotation (boat frame, m; SPEC §9.5)
        self.imu_lever_arm_m = tuple(
            float(v) for v in raw.get("boat", {}).get("imu_lever_arm_m", IMU_LEVER_ARM_M)
        )
        self.boards = []
        for b in raw["boards"]:
            kind_part = raw.get(b["kind"], {})
            merged = {}
            for name in firmware_sections(b["kind"]):
                value = _merge(kind_part.get(name, {}), b.get(name, {}))
                if value or name in ("pins", "gains"):
                    merged[name] = value
            mount = b.get("mount", "base") if b["kind"] == "imu" else None
            if mount == "top":  # its own topics (SPEC §9.2), unless the site names them
                own = {"topic": b["node"], "mag_topic": b["node"] + "/mag"}
                merged["imu"] = _merge(own, merged.get("imu", {}))
            self.boards.append(
                Board(
                    b["node"],
                    b["kind"],
                    list(b["legs"]) if b.get("legs") else None,
                    b["port"],
                    merged,
                    mount,
                    bool(b.get("optional", mount == "top")),
                )
            )

    # -- lookup ------------------------------------------------------------------------------
    def board(self, node):
        for b in self.boards:
            if b.node == node:
                return b
        raise SiteError(
            "%s has no board %r (boards: %s)"
            % (self.path, node, ", ".join(b.node for b in self.boards))
        )

    def select(self, names):
        """The boards named (all of them for no names or "all"), in site order."""
        if not names or list(names) == ["all"]:
            return list(self.boards)
        want = [self.board(n) for n in names]
        return [b for b in self.boards if b in want]

    def motor_boards(self):
        return [b for b in self.boards if b.kind == "motor"]

    def imu_board(self, mount="base"):
        """The IMU board on the base (or "top": the top plate's), or None."""
        for b in self.boards:
            if b.kind == "imu" and b.mount == mount:
                return b
        return None

    def imu_topics(self, board):
        """(imu, mag) topics of an IMU board, below the prefix (firmware/imu/defaults.py,
        board.json imu.topic / imu.mag_topic)."""
        imu = _merge(firmware_sections("imu")["imu"], board.sections.get("imu", {}))
        return imu["topic"], imu["mag_topic"]

    def leg_board(self, leg):
        """The motor board that drives `leg` (1..6)."""
        for b in self.motor_boards():
            if leg in b.legs:
                return b
        raise SiteError(
            "%s: no board drives leg %r (legs: %s)"
            % (self.path, leg, ", ".join(str(n) for b in self.motor_boards() for n in b.legs))
        )

    def users(self):
        """[(broker user, its kind or "controller")]."""
        return [(self.controller_user, "controller")] + [(b.node, b.kind) for b in self.boards]

    def motion(self, node=None):
        """A motor board's `motion` section as it boots with it: the firmware's defaults under
        the site's overrides (one source for v_max_mm_s, soft_max, park, ...)."""
        board = self.board(node) if node else self.motor_boards()[0]
        return _merge(firmware_sections("motor")["motion"], board.sections.get("motion", {}))

    # -- secrets -----------------------------------------------------------------------------
    def secrets(self):
        if self._secrets is None:
            p = self.secrets_path
            template = self.path.parent / SECRETS_TEMPLATE
            if not p.exists():
                raise SiteError(
                    "secrets file %s not found: copy %s to it and fill in the WiFi "
                    "and MQTT passwords (it stays out of git)" % (p, template)
                )
            try:
                s = json.loads(p.read_text())
            except ValueError as e:
                raise SiteError("%s: not valid JSON (%s)" % (p, e))
            except OSError as e:
                raise SiteError("secrets file %s cannot be read: %s" % (p, e.strerror or e))
            if (
                not isinstance(s, dict)
                or not isinstance(s.get("wifi", {}), dict)
                or not isinstance(s.get("mqtt", {}), dict)
            ):
                raise SiteError('%s: wants {"wifi": {...}, "mqtt": {user: password}}' % p)
            self._secrets = s
        return self._secrets

    def _secret(self, value, what):
        if not isinstance(value, str) or not value:
            raise SiteError("%s: no %s" % (self.secrets_path, what))
        if PLACEHOLDER in value:
            raise SiteError(
                "%s: %s is still the template's %s: put the real one in"
                % (self.secrets_path, what, PLACEHOLDER)
            )
        return value

    def mqtt_password(self, user):
        return self._secret(
            self.secrets().get("mqtt", {}).get(user),
            'MQTT password for user %r ("mqtt": {"%s": "..."})' % (user, user),
        )

    def wifi(self):
        w = self.secrets().get("wifi", {})
        ssid = w.get("ssid", self.wifi_ssid)
        if not isinstance(ssid, str) or not ssid:
            raise SiteError(
                '%s: no WiFi SSID ("wifi": {"ssid": ...} in the site or the '
                "secrets file)" % self.path
            )
        return {
            "ssid": ssid,
            "password": self._secret(
                w.get("password"), 'WiFi password ("wifi": {"password": "..."})'
            ),
        }

    def update_key(self, required=True):
        """The site's update key (bytes) from the secrets file's "update_key" (64 hex digits;
        docs/UPDATES.md); absent: SiteError, or None when not `required` (deploy)."""
        value = self.secrets().get("update_key")
        if value is None and not required:
            return None
        what = 'update key ("update_key": 64 hex digits, e.g. from secrets.token_hex(32))'
        try:
            return ota.parse_key(self._secret(value, what))
        except ValueError as e:
            raise SiteError("%s: %s: %s" % (self.secrets_path, what, e)) from None

    def check_secrets(self):
        """Every secret the rig needs, present and not the template's (SiteError if not)."""
        for b in self.boards:
            self.board_json(b.node)
        self.mqtt_password(self.controller_user)

    # -- products ----------------------------------------------------------------------------
    def board_json(self, node, masked=False):
        """The board.json (SPEC §9.1) for `node`, secrets included (`masked`: "***" for the
        passwords, the secrets file not read)."""
        b = self.board(node)
        mqtt = dict(self.broker)
        mqtt["user"] = b.node
        mqtt["password"] = MASK if masked else self.mqtt_password(b.node)
        out = {"node": b.node, "kind": b.kind}
        if b.kind == "motor":
            out["legs"] = list(b.legs)
        out["wifi"] = {"ssid": self.wifi_ssid or "", "password": MASK} if masked else self.wifi()
        out["mqtt"] = mqtt
        for name, value in b.sections.items():
            out[name] = copy.deepcopy(value)
        return out


def default_secrets_path(path):
    """<rig>.secrets.json next to the site file, or $STEWART_SECRETS."""
    if os.environ.get(SECRETS_ENV):
        return pathlib.Path(os.environ[SECRETS_ENV])
    path = pathlib.Path(path)
    stem = path.name[: -len(".json")] if path.name.endswith(".json") else path.name
    return path.with_name(stem + ".secrets.json")


def load(path, secrets=None):
    """The site at `path`, checked (SiteError lists every problem); its secrets at `secrets`
    (default: default_secrets_path), read only when needed."""
    path = pathlib.Path(path)
    try:
        raw = json.loads(path.read_text())
    except FileNotFoundError:
        raise SiteError("site file %s not found" % path)
    except IsADirectoryError:
        raise SiteError("site file %s is a directory" % path)
    except ValueError as e:
        raise SiteError("%s: not valid JSON (%s)" % (path, e))
    if not isinstance(raw, dict):
        raise SiteError("%s: must be a JSON object" % path)
    secrets = pathlib.Path(secrets) if secrets else default_secrets_path(path)
    errors = validate(raw, secrets.name)
    if len(errors) == 1:  # one problem, one line
        raise SiteError("%s: %s" % (path, errors[0]), ["%s: %s" % (path, errors[0])])
    if errors:
        raise SiteError(
            "%s: %d problems:\n  %s" % (path, len(errors), "\n  ".join(errors)),
            ["%s: %s" % (path, e) for e in errors],
        )
    return Site(path, raw, secrets)


if __name__ == "__main__":  # `python -m tools.rig.site check ...`: the same as `stewart site`
    import sys

    from tools.rig import cli

    cli.exit_cleanly(lambda: cli.main(["site"] + sys.argv[1:]))
