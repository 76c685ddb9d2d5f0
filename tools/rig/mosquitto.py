"""The rig's Mosquitto files, made from its site (tools/rig/site.py): the password file (hashed
by mosquitto_passwd), the ACL (each board publishes only its own topics and reads only what it
needs; the controller user everything) and the config (mosquitto/stewart.conf):

    stewart site mosquitto site/thesis-rig.json --out DIR [--conf-dir /etc/mosquitto/stewart]

Who may read them: Mosquitto starts as root and drops to its own user (`mosquitto`) before it
reads the password file and the ACL, so they must be readable by that user and by nobody
else. Written as root where the group `mosquitto` exists, DIR is root:mosquitto 0750 and the
files in it root:mosquitto 0640, as the README's `install -g mosquitto -m 640` puts them into
/etc/mosquitto/stewart; written as another user, passwd and acl stay 0600 (that user's alone)
until `sudo install` copies them with the right owner. A DIR that exists already keeps its
owner and mode (it may be /etc/mosquitto itself): only the files are set.
"""

import grp
import os
import pathlib
import re
import shutil
import subprocess

from tools.rig import image
from tools.rig.site import SiteError

TEMPLATE = image.DATA / "mosquitto" / "stewart.conf"
DEFAULT_CONF_DIR = "/etc/mosquitto/stewart"
GROUP = "mosquitto"  # Debian's mosquitto package: user and group mosquitto
DIR_MODE, FILE_MODE, PRIVATE_MODE, CONF_MODE = 0o750, 0o640, 0o600, 0o644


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
    imu, mag = site.imu_topics(board)  # a top IMU's are its own (site.py)
    t = "%s/%s" % (p, imu)
    return (
        [t, t + "/raw", "%s/%s" % (p, mag), t + "/calibration", t + "/offsets"],
        ["%s/cmd" % p],
    )


def _display(path):
    path = pathlib.Path(path).resolve()
    try:
        return path.relative_to(image.REPO).as_posix()
    except ValueError:
        return str(path)


def acl_text(site):
    p = site.prefix
    lines = [
        "# Mosquitto ACL for the rig %s, made by tools/rig/mosquitto.py from %s;"
        % (site.rig, _display(site.path)),
        "# regenerate it, do not edit it: stewart site mosquitto %s --out DIR"
        % _display(site.path),
        "#",
        "# Every board logs in as its node name (%u): it writes its own status and error",
        "# topics (the status is retained, the last will too) and reads its own commands.",
        "pattern write %s/node/%%u/status" % p,
        "pattern write %s/node/%%u/error" % p,
        "pattern read %s/node/%%u/cmd" % p,
        "# Firmware updates (docs/UPDATES.md): a board reports on its own update/state and",
        "# reads its own update/cmd and update/chunk, which only the controller may write.",
        "pattern write %s/node/%%u/update/state" % p,
        "pattern read %s/node/%%u/update/cmd" % p,
        "pattern read %s/node/%%u/update/chunk" % p,
        "",
        "# The platform controller (stewart run) and operators' tools: everything.",
        "user %s" % site.controller_user,
        "topic readwrite %s/#" % p,
    ]
    for b in site.boards:
        pub, sub = board_topics(site, b)
        what = "legs %s" % " ".join(str(n) for n in b.legs) if b.kind == "motor" else "BNO055"
        lines += [
            "",
            "# %s board %s (%s): publishes only its own topics, reads what it needs."
            % (b.kind, b.node, what),
            "user %s" % b.node,
        ]
        lines += ["topic write %s" % t for t in pub]
        lines += ["topic read %s" % t for t in sub]
    return "\n".join(lines) + "\n"


def conf_text(site, conf_dir, listener=None):
    """mosquitto/stewart.conf with the password file and ACL in `conf_dir` (and `listener`,
    "PORT" or "PORT ADDRESS", instead of the template's)."""
    text = TEMPLATE.read_text().replace(DEFAULT_CONF_DIR, str(conf_dir).rstrip("/"))
    if listener is not None:
        text = re.sub(r"(?m)^listener .*$", "listener %s" % listener, text)
    return text


def find_mosquitto_passwd():
    exe = shutil.which("mosquitto_passwd") or "/usr/bin/mosquitto_passwd"
    if not os.access(exe, os.X_OK):
        raise SiteError(
            "mosquitto_passwd is not installed (Debian: sudo apt-get install mosquitto)"
        )
    return exe


def broker_group():
    """The gid of Mosquitto's group when this process may hand files to it (root), else None."""
    if os.geteuid() != 0:
        return None
    try:
        return grp.getgrnam(GROUP).gr_gid
    except KeyError:
        return None


def _own(path, mode, gid):
    if gid is not None:
        os.chown(path, 0, gid)
    os.chmod(path, mode)


def write_passwd(site, path, gid=None):
    """The broker's password file: every board and the controller, hashed by mosquitto_passwd;
    root:`gid` 0640 with a gid, else 0600."""
    exe = find_mosquitto_passwd()
    path = pathlib.Path(path)
    entries = [(u, site.mqtt_password(u)) for u, _ in site.users()]
    tmp = path.with_name(path.name + ".new")
    tmp.unlink(missing_ok=True)
    tmp.touch(mode=PRIVATE_MODE)
    for user, password in entries:
        r = subprocess.run(
            [exe, "-b", str(tmp), user, password], capture_output=True, text=True, timeout=30
        )
        if r.returncode != 0:
            raise SiteError("mosquitto_passwd failed for %s: %s" % (user, r.stderr.strip()))
    _own(tmp, FILE_MODE if gid is not None else PRIVATE_MODE, gid)
    os.replace(tmp, path)
    return path


def write(site, out, listener=None, conf_dir=None, gid=False):
    """Write passwd, acl and stewart.conf into `out`; the config names `conf_dir` (default:
    `out`) as where passwd and acl will live. `gid`: the group that may read them (default:
    broker_group()). Returns the config's path."""
    gid = broker_group() if gid is False else gid
    out = pathlib.Path(out)
    if not out.is_dir():  # a directory that was there keeps its owner and mode
        out.mkdir(parents=True)
        _own(out, DIR_MODE if gid is not None else 0o700, gid)
    write_passwd(site, out / "passwd", gid)
    acl = out / "acl"
    acl.write_text(acl_text(site))
    _own(acl, FILE_MODE if gid is not None else PRIVATE_MODE, gid)
    conf = out / "stewart.conf"
    conf.write_text(conf_text(site, conf_dir or out.resolve(), listener))
    os.chmod(conf, CONF_MODE)
    return conf
