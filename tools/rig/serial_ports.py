"""The host's serial ports (pyserial's list_ports) with their stable /dev/serial/by-id names, and
why a port cannot be opened: missing (with the ports that do exist), no permission (the
dialout group) or busy (with the program holding it).

    stewart ports
"""

import errno
import grp
import os
import pathlib
import stat

from serial.tools import list_ports as lp  # pyserial, pinned in requirements.txt

BY_ID = pathlib.Path("/dev/serial/by-id")
URL_SCHEMES = ("socket://", "rfc2217://", "loop://", "spy://", "alt://", "hwgrep://")


class Port:
    def __init__(self, device, by_id=None, description="", hwid=""):
        self.device = device
        self.by_id = by_id  # /dev/serial/by-id/... or None
        self.description = description
        self.hwid = hwid

    @property
    def name(self):
        """The name to put in a site file: the stable by-id one where there is one."""
        return self.by_id or self.device


def by_id_names(root=BY_ID):
    """{real device path: /dev/serial/by-id/... path}."""
    out = {}
    try:
        entries = sorted(pathlib.Path(root).iterdir())
    except OSError:
        return out
    for link in entries:
        try:
            out[os.path.realpath(link)] = str(link)
        except OSError:
            pass
    return out


def list_ports(by_id_root=BY_ID):
    """[Port] of the host (pyserial list_ports.comports), USB ones first."""
    names = by_id_names(by_id_root)
    ports = [
        Port(p.device, names.get(os.path.realpath(p.device)), p.description or "", p.hwid or "")
        for p in lp.comports()
    ]
    return sorted(ports, key=lambda p: (p.hwid in ("", "n/a"), p.device))


def describe_ports(ports=None):
    ports = list_ports() if ports is None else ports
    if not ports:
        return (
            "no serial ports on this host (is the board plugged in? `dmesg | tail` shows "
            "what the kernel saw)"
        )
    lines = []
    for p in ports:
        desc = " ".join(x for x in (p.description, p.hwid) if x and x != "n/a")
        lines.append(
            "%s%s%s" % (p.name, "  (%s)" % p.device if p.by_id else "", "  " + desc if desc else "")
        )
    return "\n".join(lines)


def holders(device):
    """[(pid, program)] of the processes that have `device` open (from /proc/*/fd)."""
    real = os.path.realpath(device)
    out = []
    me = os.getpid()
    for pid in os.listdir("/proc"):
        if not pid.isdigit() or int(pid) == me:
            continue
        fd_dir = "/proc/%s/fd" % pid
        try:
            fds = os.listdir(fd_dir)
        except OSError:
            continue
        for fd in fds:
            try:
                if os.readlink(os.path.join(fd_dir, fd)) == real:
                    with open("/proc/%s/comm" % pid) as f:
                        out.append((int(pid), f.read().strip()))
                    break
            except OSError:
                continue
    return out


def _groups_hint(device):
    try:
        group = grp.getgrgid(os.stat(device).st_gid).gr_name
    except (OSError, KeyError):
        group = "dialout"
    return (
        'no permission to open %s (it belongs to group %s): `sudo usermod -aG %s "$USER"`,'
        " then log out and in again" % (device, group, group)
    )


def diagnose(port, error=None):
    """Why `port` cannot be opened, as one sentence that says what to do; None for a URL
    (socket://...) or a port that looks fine. `error`: the OSError/SerialException seen."""
    if port.startswith(URL_SCHEMES):
        return None
    code = getattr(error, "errno", None)
    if not os.path.exists(port) or code == errno.ENOENT:
        here = [p.name for p in list_ports()]
        return "%s does not exist (not plugged in, or another name); ports on this host: %s" % (
            port,
            ", ".join(here) if here else "none (`stewart ports`)",
        )
    try:
        mode = os.stat(port).st_mode
    except OSError:
        mode = 0
    if mode and not stat.S_ISCHR(mode):
        return "%s is not a serial device" % port
    if code in (errno.EACCES, errno.EPERM) or not os.access(port, os.R_OK | os.W_OK):
        return _groups_hint(port)
    held = holders(port)
    if held or code == errno.EBUSY or "lock" in str(error or "").lower():
        who = ", ".join("%s (pid %d)" % (name, pid) for pid, name in held)
        return (
            "%s is in use by %s: stop it (a monitor, a serial terminal, another deploy) "
            "and try again" % (port, who or "another program")
        )
    return None
