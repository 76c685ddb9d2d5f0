"""A rig's site configuration: the broker, the boards and their serial ports, pins and gains
where they differ from the firmware's defaults, and the secrets in a separate untracked file.

    site/<rig>.json             tracked: broker, boards (node, kind, legs, port), overrides
    site/<rig>.secrets.json     untracked (.gitignore): WiFi and MQTT passwords
    site/secrets.template.json  the template for the latter

From them it makes each board's board.json (SPEC §9.1) and the rig's Mosquitto files
(password file via mosquitto_passwd, ACL, config from mosquitto/stewart.conf):

    .venv/bin/python -m tools.rig.site check site/thesis-rig.json
    .venv/bin/python -m tools.rig.site board-json site/thesis-rig.json motor1   # passwords masked
    .venv/bin/python -m tools.rig.site mosquitto site/thesis-rig.json --out DIR [--listener 1883]

Site file:

    {"rig": "thesis-rig",
     "broker": {"host": "192.168.1.10", "port": 1883, "prefix": "stewart"},
     "wifi": {"ssid": "stewart-rig"},
     "controller": {"user": "host"},
     "motor": {"gains": {...}, "motion": {...}},       # every motor board of this rig
     "imu": {"imu": {...}},                            # every IMU board
     "boards": [{"node": "motor1", "kind": "motor", "legs": [1, 2], "port": "/dev/ttyUSB0",
                 "pins": {...}}, ...]}                 # and per board

Secrets file: {"wifi": {"password": "..."}, "mqtt": {"motor1": "...", ..., "host": "..."}}.
Every board logs in to the broker as its node name; the controller as `controller.user`.
"""

import argparse
import copy
import importlib.util
import json
import os
import pathlib
import re
import shutil
import subprocess
import sys

from tools.rig import image

REPO = pathlib.Path(__file__).resolve().parents[2]
MOSQUITTO_TEMPLATE = REPO / "mosquitto" / "stewart.conf"
DEFAULT_CONF_DIR = "/etc/mosquitto/stewart"
PLACEHOLDER = "CHANGE-ME"
NAME = re.compile(r"^[A-Za-z0-9_-]{1,32}$")  # an MQTT topic level and a broker user name
SITE_KEYS = {"rig", "broker", "wifi", "controller", "boards", "_comment"} | set(image.KINDS)
BOARD_KEYS = {"node", "kind", "legs", "port", "_comment"}
BROKER_KEYS = {"host", "port", "prefix", "keepalive", "connect_timeout"}
LEGS = range(1, 7)


class SiteError(ValueError):
    """The site configuration or its secrets are wrong; the message says where and how."""


def _load_module(path, name):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def firmware_sections(kind):
    """{section: defaults dict} a board.json of `kind` may override: the upper-case dicts of
    firmware/<kind>/defaults.py (PINS -> "pins", ...); "pins" and "gains" always exist."""
    sections = {"pins": None, "gains": None}
    path = image.FIRMWARE / kind / "defaults.py"
    if path.exists():
        mod = _load_module(path, "_site_defaults_" + kind)
        for name, value in vars(mod).items():
            if name.isupper() and isinstance(value, dict):
                sections[name.lower()] = value
        board = image.FIRMWARE / kind / "board.py"
        # Only the sections the board's BOARD dict merges (THESIS_OFFSETS is not one).
        known = re.findall(r'"(\w+)": (defaults\.(\w+)|\{\})', board.read_text()) \
            if board.exists() else []
        if known:
            sections = {"pins": sections.get("pins"), "gains": sections.get("gains")}
            for key, expr, const in known:
                if key in ("node", "kind", "legs", "wifi", "mqtt"):
                    continue
                sections[key] = getattr(mod, const, None) if const else {}
    return sections


def _check_keys(where, value, defaults):
    """The firmware's merge rule (common/config.merge): every key must exist in the defaults."""
    if not isinstance(value, dict):
        raise SiteError("%s must be an object" % where)
    if defaults is None:
        return
    for k, v in value.items():
        if k not in defaults:
            raise SiteError("%s: unknown key %r (known: %s)"
                            % (where, k, ", ".join(sorted(defaults))))
        if isinstance(defaults[k], dict):
            _check_keys("%s.%s" % (where, k), v, defaults[k])


def _merge(a, b):
    out = copy.deepcopy(a)
    for k, v in b.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


class Board:
    def __init__(self, node, kind, legs, port, sections):
        self.node = node
        self.kind = kind
        self.legs = legs
        self.port = port
        self.sections = sections  # {"pins": {...}, "gains": {...}, ...} site + board overrides

    def __repr__(self):
        return "<Board %s %s %s on %s>" % (self.node, self.kind, self.legs or "", self.port)


class Site:
    def __init__(self, path, raw, secrets_path):
        self.path = pathlib.Path(path)
        self.raw = raw
        self.secrets_path = pathlib.Path(secrets_path)
        self._secrets = None
        self.rig = raw.get("rig") or self.path.stem
        b = raw.get("broker")
        where = "%s: broker" % self.path
        if not isinstance(b, dict) or not isinstance(b.get("host"), str) or not b["host"]:
            raise SiteError("%s: needs \"host\" (the broker's address as the boards reach it)"
                            % where)
        unknown = set(b) - BROKER_KEYS
        if unknown:
            raise SiteError("%s: unknown key(s) %s (known: %s)"
                            % (where, ", ".join(sorted(unknown)), ", ".join(sorted(BROKER_KEYS))))
        port = b.get("port", 1883)
        if not isinstance(port, int) or not 0 < port < 65536:
            raise SiteError("%s: port must be a TCP port number" % where)
        prefix = b.get("prefix", "stewart")
        if not isinstance(prefix, str) or not prefix or any(c in prefix for c in "+#") \
                or prefix.startswith("/") or prefix.endswith("/"):
            raise SiteError("%s: prefix %r is not a topic prefix" % (where, prefix))
        self.broker = {"host": b["host"], "port": port, "prefix": prefix}
        for k in ("keepalive", "connect_timeout"):
            if k in b:
                self.broker[k] = b[k]
        self.prefix = prefix
        wifi = raw.get("wifi", {})
        if not isinstance(wifi, dict) or set(wifi) - {"ssid", "_comment"}:
            raise SiteError("%s: wifi takes only \"ssid\" (the password is a secret: %s)"
                            % (self.path, self.secrets_path.name))
        self.wifi_ssid = wifi.get("ssid")
        controller = raw.get("controller", {})
        self.controller_user = controller.get("user", "host")
        if not NAME.match(self.controller_user):
            raise SiteError("%s: controller.user %r: letters, digits, - and _ only"
                            % (self.path, self.controller_user))
        self.boards = self._boards()

    def _boards(self):
        raw = self.raw
        unknown = set(raw) - SITE_KEYS
        if unknown:
            raise SiteError("%s: unknown key(s) %s (known: %s)"
                            % (self.path, ", ".join(sorted(unknown)), ", ".join(sorted(SITE_KEYS))))
        boards = raw.get("boards")
        if not isinstance(boards, list) or not boards:
            raise SiteError("%s: \"boards\" must list the rig's boards" % self.path)
        out = []
        nodes, ports, legs_of = {}, {}, {}
        for i, b in enumerate(boards):
            where = "%s: boards[%d]" % (self.path, i)
            if not isinstance(b, dict):
                raise SiteError("%s must be an object" % where)
            node = b.get("node")
            if not isinstance(node, str) or not NAME.match(node):
                raise SiteError("%s: node %r must be a name of letters, digits, - and _ "
                                "(it is the MQTT user and a topic level)" % (where, node))
            where = "%s: board %s" % (self.path, node)
            if node in nodes or node == self.controller_user:
                raise SiteError("%s: the node name %s is used twice" % (where, node))
            kind = b.get("kind")
            if kind not in image.KINDS:
                raise SiteError("%s: unknown board kind %r (one of %s)"
                                % (where, kind, ", ".join(image.KINDS)))
            port = b.get("port")
            if not isinstance(port, str) or not port:
                raise SiteError("%s: needs \"port\", its serial port (e.g. /dev/ttyUSB0)" % where)
            if port in ports:
                raise SiteError("%s: port %s is also board %s's" % (where, port, ports[port]))
            sections = firmware_sections(kind)
            allowed = BOARD_KEYS | set(sections)
            unknown = set(b) - allowed
            if unknown:
                raise SiteError("%s: unknown key(s) %s (known: %s)"
                                % (where, ", ".join(sorted(unknown)), ", ".join(sorted(allowed))))
            legs = b.get("legs")
            if kind == "motor":
                if (not isinstance(legs, list) or len(legs) != 2 or len(set(legs)) != 2
                        or any(not isinstance(n, int) or isinstance(n, bool) or n not in LEGS
                               for n in legs)):
                    raise SiteError("%s: legs must name two legs of 1..6, e.g. [1, 2]" % where)
                for n in legs:
                    if n in legs_of:
                        raise SiteError("%s: leg %d is also driven by board %s"
                                        % (where, n, legs_of[n]))
                    legs_of[n] = node
            elif legs is not None:
                raise SiteError("%s: an %s board drives no legs (remove \"legs\")" % (where, kind))
            kind_defaults = raw.get(kind, {})
            _check_keys("%s: %s" % (self.path, kind), kind_defaults, None)
            merged = {}
            for name, defaults in sections.items():
                site_part = kind_defaults.get(name, {})
                _check_keys("%s: %s.%s" % (self.path, kind, name), site_part, defaults)
                board_part = b.get(name, {})
                _check_keys("%s.%s" % (where, name), board_part, defaults)
                value = _merge(site_part, board_part)
                if value or name in ("pins", "gains"):
                    merged[name] = value
            unknown = set(kind_defaults) - set(sections) - {"_comment"}
            if unknown:
                raise SiteError("%s: %s: unknown section(s) %s (known: %s)"
                                % (self.path, kind, ", ".join(sorted(unknown)),
                                   ", ".join(sorted(sections))))
            nodes[node] = kind
            ports[port] = node
            out.append(Board(node, kind, list(legs) if legs else None, port, merged))
        return out

    # -- lookup ------------------------------------------------------------------------------
    def board(self, node):
        for b in self.boards:
            if b.node == node:
                return b
        raise SiteError("%s has no board %r (boards: %s)"
                        % (self.path, node, ", ".join(b.node for b in self.boards)))

    def select(self, names):
        """The boards named (all of them for no names or "all"), in site order."""
        if not names or list(names) == ["all"]:
            return list(self.boards)
        want = [self.board(n) for n in names]
        return [b for b in self.boards if b in want]

    def users(self):
        """[(broker user, its kind or "controller")]."""
        return [(self.controller_user, "controller")] + [(b.node, b.kind) for b in self.boards]

    # -- secrets -----------------------------------------------------------------------------
    def secrets(self):
        if self._secrets is None:
            p = self.secrets_path
            if not p.exists():
                raise SiteError("secrets file %s not found: copy %s to it and fill in the WiFi "
                                "and MQTT passwords (it stays out of git)"
                                % (p, self.path.parent / "secrets.template.json"))
            try:
                s = json.loads(p.read_text())
            except ValueError as e:
                raise SiteError("%s: not valid JSON (%s)" % (p, e))
            if not isinstance(s, dict) or not isinstance(s.get("wifi", {}), dict) \
                    or not isinstance(s.get("mqtt", {}), dict):
                raise SiteError("%s: wants {\"wifi\": {...}, \"mqtt\": {user: password}}" % p)
            self._secrets = s
        return self._secrets

    def _secret(self, value, what):
        if not isinstance(value, str) or not value:
            raise SiteError("%s: no %s" % (self.secrets_path, what))
        if PLACEHOLDER in value:
            raise SiteError("%s: %s is still the template's %s" % (self.secrets_path, what,
                                                                   PLACEHOLDER))
        return value

    def mqtt_password(self, user):
        return self._secret(self.secrets().get("mqtt", {}).get(user),
                            "MQTT password for user %r (\"mqtt\": {\"%s\": \"...\"})"
                            % (user, user))

    def wifi(self):
        w = self.secrets().get("wifi", {})
        ssid = w.get("ssid", self.wifi_ssid)
        if not isinstance(ssid, str) or not ssid:
            raise SiteError("%s: no WiFi SSID (\"wifi\": {\"ssid\": ...} in the site or the "
                            "secrets file)" % self.path)
        return {"ssid": ssid, "password": self._secret(w.get("password"), "WiFi password "
                                                       "(\"wifi\": {\"password\": \"...\"})")}

    # -- products ----------------------------------------------------------------------------
    def board_json(self, node):
        """The board.json (SPEC §9.1) for `node`, secrets included."""
        b = self.board(node)
        mqtt = dict(self.broker)
        mqtt["user"] = b.node
        mqtt["password"] = self.mqtt_password(b.node)
        out = {"node": b.node, "kind": b.kind}
        if b.kind == "motor":
            out["legs"] = list(b.legs)
        out["wifi"] = self.wifi()
        out["mqtt"] = mqtt
        for name, value in b.sections.items():
            out[name] = copy.deepcopy(value)
        return out

    def acl(self):
        return acl_text(self)


def load(path, secrets=None):
    """The site at `path`; its secrets at `secrets` (default: <rig>.secrets.json next to it,
    read only when needed)."""
    path = pathlib.Path(path)
    try:
        raw = json.loads(path.read_text())
    except FileNotFoundError:
        raise SiteError("site file %s not found" % path)
    except ValueError as e:
        raise SiteError("%s: not valid JSON (%s)" % (path, e))
    if not isinstance(raw, dict):
        raise SiteError("%s: must be a JSON object" % path)
    if secrets is None:
        secrets = path.with_name(path.name[:-len(".json")] + ".secrets.json"
                                 if path.name.endswith(".json") else path.name + ".secrets.json")
    return Site(path, raw, secrets)


# --- Mosquitto -------------------------------------------------------------------------------

def board_topics(site, board):
    """(publishes, subscribes) of a board: what its firmware uses (firmware/*/node.py, SPEC §9.2),
    beyond its own stewart/node/<node>/{status,error,cmd} (the ACL's patterns)."""
    p = site.prefix
    if board.kind == "motor":
        pub, sub = [], ["%s/cmd" % p, "%s/setpoints" % p]
        for n in board.legs:
            m = "%s/M%d/" % (p, n)
            pub += [m + "P_Controller_State", m + "V_Controller_State", m + "tune"]
            sub += [m + "P_Controller_Setting", m + "V_Controller_Setting"]
        return pub, sub
    return (["%s/imu" % p, "%s/mag" % p, "%s/imu/calibration" % p, "%s/imu/offsets" % p],
            ["%s/cmd" % p])


def _display(path):
    path = pathlib.Path(path).resolve()
    try:
        return path.relative_to(REPO).as_posix()
    except ValueError:
        return str(path)


def acl_text(site):
    p = site.prefix
    lines = ["# Mosquitto ACL for the rig %s, made by tools/rig/site.py from %s;"
             % (site.rig, _display(site.path)),
             "# regenerate it, do not edit it: .venv/bin/python -m tools.rig.site mosquitto %s --out DIR"
             % _display(site.path),
             "#",
             "# Every board logs in as its node name (%u): it writes its own status and error",
             "# topics (the status is retained, the last will too) and reads its own commands.",
             "pattern write %s/node/%%u/status" % p,
             "pattern write %s/node/%%u/error" % p,
             "pattern read %s/node/%%u/cmd" % p,
             "",
             "# The platform controller (tools/rig/controller.py) and operators' tools: everything.",
             "user %s" % site.controller_user,
             "topic readwrite %s/#" % p]
    for b in site.boards:
        pub, sub = board_topics(site, b)
        what = "legs %s" % " ".join(str(n) for n in b.legs) if b.kind == "motor" else "BNO055"
        lines += ["", "# %s board %s (%s): publishes only its own topics, reads what it needs."
                  % (b.kind, b.node, what), "user %s" % b.node]
        lines += ["topic write %s" % t for t in pub]
        lines += ["topic read %s" % t for t in sub]
    return "\n".join(lines) + "\n"


def mosquitto_conf(site, conf_dir, listener=None):
    """mosquitto/stewart.conf with the password file and ACL in `conf_dir` (and `listener`,
    "PORT" or "PORT ADDRESS", instead of the template's)."""
    text = MOSQUITTO_TEMPLATE.read_text().replace(DEFAULT_CONF_DIR, str(conf_dir).rstrip("/"))
    if listener is not None:
        text = re.sub(r"(?m)^listener .*$", "listener %s" % listener, text)
    return text


def find_mosquitto_passwd():
    exe = shutil.which("mosquitto_passwd") or "/usr/bin/mosquitto_passwd"
    if not os.access(exe, os.X_OK):
        raise SiteError("mosquitto_passwd is not installed (Debian: sudo apt-get install "
                        "mosquitto)")
    return exe


def write_passwd(site, path):
    """The broker's password file: every board and the controller, hashed by mosquitto_passwd."""
    exe = find_mosquitto_passwd()
    path = pathlib.Path(path)
    entries = [(u, site.mqtt_password(u)) for u, _ in site.users()]
    tmp = path.with_name(path.name + ".new")
    tmp.unlink(missing_ok=True)
    tmp.touch(mode=0o600)
    for user, password in entries:
        r = subprocess.run([exe, "-b", str(tmp), user, password], capture_output=True,
                           text=True, timeout=30)
        if r.returncode != 0:
            raise SiteError("mosquitto_passwd failed for %s: %s" % (user, r.stderr.strip()))
    os.replace(tmp, path)
    return path


def write_mosquitto(site, out, listener=None, conf_dir=None):
    """Write passwd, acl and stewart.conf into `out`; the config names `conf_dir` (default:
    `out`) as where passwd and acl will live. Returns the config's path."""
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_passwd(site, out / "passwd")
    (out / "acl").write_text(acl_text(site))
    conf = out / "stewart.conf"
    conf.write_text(mosquitto_conf(site, conf_dir or out.resolve(), listener))
    return conf


# --- command line ----------------------------------------------------------------------------

def _masked(board_json):
    out = copy.deepcopy(board_json)
    for sec in ("wifi", "mqtt"):
        if out.get(sec, {}).get("password"):
            out[sec]["password"] = "***"
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="what", required=True)
    c = sub.add_parser("check", help="validate the site (and its secrets, if present)")
    c.add_argument("site")
    c.add_argument("--secrets")
    j = sub.add_parser("board-json", help="print a board's board.json")
    j.add_argument("site")
    j.add_argument("node")
    j.add_argument("--secrets")
    j.add_argument("--show-secrets", action="store_true", help="do not mask the passwords")
    m = sub.add_parser("mosquitto", help="write the broker's passwd, acl and stewart.conf")
    m.add_argument("site")
    m.add_argument("--secrets")
    m.add_argument("--out", required=True, help="directory to write them into")
    m.add_argument("--conf-dir", help="where passwd and acl will be installed (default: --out)")
    m.add_argument("--listener", help="listener line instead of the template's, e.g. "
                   "\"1883 192.168.1.10\"")
    args = ap.parse_args(argv)
    try:
        site = load(args.site, args.secrets)
        if args.what == "check":
            for b in site.boards:
                extra = ", ".join("%s: %s" % (k, ", ".join(sorted(v))) for k, v in
                                  b.sections.items() if v)
                print("%-8s %-5s %-7s %s%s" % (b.node, b.kind,
                                               "legs %s" % ",".join(map(str, b.legs))
                                               if b.legs else "", b.port,
                                               "  (%s)" % extra if extra else ""))
            print("broker %s:%d prefix %s, controller user %s" % (
                site.broker["host"], site.broker["port"], site.prefix, site.controller_user))
            if site.secrets_path.exists():
                for b in site.boards:
                    site.board_json(b.node)
                site.mqtt_password(site.controller_user)
                print("secrets %s: complete" % site.secrets_path)
            else:
                print("secrets %s: missing (copy %s)" % (site.secrets_path,
                                                         site.path.parent / "secrets.template.json"))
                return 1
        elif args.what == "board-json":
            bj = site.board_json(args.node)
            print(json.dumps(bj if args.show_secrets else _masked(bj), indent=2))
        else:
            conf = write_mosquitto(site, args.out, args.listener, args.conf_dir)
            print("wrote %s, %s, %s" % (conf.with_name("passwd"), conf.with_name("acl"), conf))
    except (SiteError, image.ImageError) as e:
        print("site: %s" % e, file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
