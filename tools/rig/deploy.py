"""Put the firmware and its configuration on the rig's boards, with the real `mpremote`.

    stewart deploy --site site/thesis-rig.json [BOARD ...|all] [--dry-run] [--stage DIR]
                   [--mpy] [--port URL] [--no-reset] [--boot-timeout S]

For each board named (all of the site's by default):
1. build its image (tools/rig/image.py): main.py, common/, <kind>/ and the board.json made from
   the site and its secrets (tools/rig/site.py); with --mpy every module but main.py is
   precompiled with mpy-cross. Emulator modules and files shadowing MicroPython's built-ins
   (machine.py, ...: FACTS B3) are refused.
2. survey the board (`mpremote connect PORT exec ...`): its MicroPython version (v1.22 or
   later) and its files. The same call stretches the ESP32's task watchdog to an hour: once
   the firmware has armed machine.WDT it survives Ctrl-C and soft resets, and would reset
   the board in the middle of a copy that takes longer than its 1.2 s (wdt_ms).
3. copy (`mpremote connect PORT fs rm :main.py + fs mkdir ... + fs cp ... + fs rm ...`):
   main.py first removed and copied last, so a board cut off half-way boots to the REPL
   instead of running half-new firmware; mpremote skips files whose SHA-256 already
   matches, so a rerun after an interruption only copies what is missing; stale modules
   (e.g. a .py left next to a new .mpy, which it would shadow) are removed.
4. verify (`mpremote connect PORT fs sha256sum ...`) against the image.
5. reset (`mpremote connect PORT reset`) and watch the console (pyserial) until the board
   says it joined the broker, or why not (wrong MQTT password, broker unreachable, ...).

--dry-run prints the plan and the mpremote commands, and touches no board; the images are built
in a temporary directory that is gone when it ends, so the commands name it IMAGE, unless
--stage DIR keeps the images in DIR/<node> (then the printed commands can be run as they are).
Exit status 0 when every board was deployed (and, unless --no-reset, joined the broker); 2 for
a wrong site file or command line.
"""

import argparse
import os
import pathlib
import re
import shlex
import subprocess
import sys
import tempfile
import time

import serial  # pyserial, pinned in requirements.txt

from tools.rig import image, serial_ports, site as sitemod

MIN_MICROPYTHON = (1, 22)
POINTERS = ("image.json", "trial.json")  # firmware/loader.py: which image boots
WDT_GUARD_MS = 3600 * 1000
SURVEY = (
    """\
import os, sys
try:
    import machine
    machine.WDT(0, %d)
except Exception as e:
    print('W', repr(e))
v = sys.implementation
print('V', v.name, '.'.join(str(x) for x in v.version[:3]))
def walk(d):
    for e in os.ilistdir(d or '/'):
        p = (d + '/' if d else '') + e[0]
        if e[1] & 0x4000:
            print('D', p)
            walk(p)
        else:
            print('F', p, e[3] if len(e) > 3 else -1)
walk('')
"""
    % WDT_GUARD_MS
)
OK_LINE = re.compile(r"mqtt: connected to")
BAD_LINES = [
    (
        re.compile(r"mqtt: (bad user name or password|not authorised)"),
        "the broker refused the board's MQTT login ({line}): check the password for user {node!r} "
        "in {secrets} and the broker's password file (stewart site mosquitto), then deploy again",
    ),
    (
        re.compile(r"wifi: wrong password"),
        "the board cannot join the WiFi ({line}): check the WiFi password in {secrets}",
    ),
    (re.compile(r"\bfatal\b|^Traceback"), "the firmware stopped at boot: {line}"),
]
SLOW_LINES = [  # may heal by themselves: reported only if nothing better comes
    (
        re.compile(r"mqtt: cannot reach"),
        "the board cannot reach the broker ({line}): is Mosquitto running at {broker}, and is "
        "that address reachable from the boards' WiFi?",
    ),
    (re.compile(r"wifi: joining"), "the board did not get onto the WiFi ({line})"),
]


class DeployError(Exception):
    """One board's deploy failed; the message says what to do."""


def mpremote_command():
    return [sys.executable, "-m", "mpremote"]


def _short(path):
    try:
        return os.path.relpath(path)
    except ValueError:
        return str(path)


class BoardDeploy:
    def __init__(
        self,
        site,
        board,
        port=None,
        mpy=False,
        march="xtensawin",
        echo=print,
        boot_timeout=30.0,
        timeout=600.0,
    ):
        self.site = site
        self.board = board
        self.port = port or board.port
        self.mpy = mpy
        self.march = march
        self.echo = echo
        self.boot_timeout = boot_timeout
        self.timeout = timeout
        self.stage = None
        self.files = {}  # board path -> (size, sha256)
        self.copied = []
        self.up_to_date = []
        self.removed = []
        self.left = []
        self.version = None
        self.summary = ""

    def say(self, text):
        self.echo("%s: %s" % (self.board.node, text))

    # -- the image ---------------------------------------------------------------------------
    def build(self, workdir, masked=False):
        board_json = self.site.board_json(self.board.node, masked=masked)
        self.stage = pathlib.Path(workdir) / self.board.node
        key = None if masked else self.site.update_key(required=False)
        image.build(
            self.board.kind, board_json, self.stage, mpy=self.mpy, march=self.march, key=key
        )
        self.files = image.listing(self.stage)
        return self.files

    def package_dirs(self):
        return sorted({p.split("/")[0] for p in self.files if "/" in p})

    def copy_args(self, on_board=None, dirs_on_board=None):
        """mpremote arguments (after `connect PORT`) of the copy step."""
        on_board = on_board if on_board is not None else {}
        dirs_on_board = dirs_on_board if dirs_on_board is not None else set()
        args = []

        def cmd(*a):
            if args:
                args.append("+")
            args.extend(a)

        if "main.py" in on_board:
            cmd("fs", "rm", ":main.py")
        for p in POINTERS:  # an image an update put in a/ or b/ no longer boots
            if p in on_board:
                cmd("fs", "rm", ":" + p)
        dirs = sorted(
            {"/".join(p.split("/")[:i]) for p in self.files for i in range(1, p.count("/") + 1)}
        )
        for d in dirs:
            if d not in dirs_on_board:
                cmd("fs", "mkdir", ":" + d)
        rest = [p for p in self.files if p != "main.py"]
        for p in rest:
            cmd("fs", "cp", str(self.stage / p), ":" + p)
        for p in self.stale(on_board):
            cmd("fs", "rm", ":" + p)
        cmd("fs", "cp", str(self.stage / "main.py"), ":main.py")
        return args

    def stale(self, on_board):
        """Files on the board to remove: modules under the image's packages (or another
        kind's) that the image does not have, and files shadowing built-ins (FACTS B3)."""
        packages = set(self.package_dirs()) | set(image.KINDS) | {"common"}
        out = []
        for p in sorted(on_board):
            if p in self.files:
                continue
            top = p.split("/")[0]
            name = top[:-3] if top.endswith(".py") else top[:-4] if top.endswith(".mpy") else top
            if ("/" in p and top in packages) or name in image.SHADOWS:
                out.append(p)
        return out

    # -- mpremote ----------------------------------------------------------------------------
    def mpremote(self, args, step):
        cmd = mpremote_command() + ["connect", self.port] + list(args)
        try:
            r = subprocess.run(
                cmd, capture_output=True, text=True, timeout=self.timeout, stdin=subprocess.DEVNULL
            )
        except subprocess.TimeoutExpired:
            raise DeployError(
                "%s: no end after %d s (mpremote %s); unplug and replug the "
                "board, then run deploy again" % (step, self.timeout, step)
            ) from None
        if r.returncode != 0:
            raise DeployError(self._explain(step, r))
        return r.stdout

    def _explain(self, step, r):
        err = (r.stderr or "") + (r.stdout or "")
        last = [ln for ln in err.strip().splitlines() if ln.strip()]
        last = last[-1].strip() if last else "exit %d" % r.returncode
        again = (
            "then run deploy again for this board (files already on it are skipped by "
            "their SHA-256): stewart deploy --site %s %s"
            % (_short(self.site.path), self.board.node)
        )
        if "failed to access" in err or "no device found" in err:
            why = serial_ports.diagnose(self.port) or (
                "is the board plugged in, is this its port, and is no other program (monitor, "
                "a serial terminal) using it?"
            )
            return "%s: cannot open %s (%s): %s; %s" % (step, self.port, last, why, again)
        # A board that vanished mid-step also fails to enter the raw REPL on the way out:
        # the disconnect is the cause, so it is looked for first.
        if (
            re.search(
                r"socket disconnected|write failed|read failed|device disconnected|"
                r"device reports readiness|Input/output error|Errno 5|"
                r"SerialException|Broken pipe|Connection reset|ECONNRESET",
                err,
            )
            or "TypeError" in err
        ):  # mpremote 1.29 on a vanished port: os.strerror(None)
            return (
                "%s: lost the board on %s in the middle of it (%s). Check its USB cable "
                "and power; %s" % (step, self.port, last, again)
            )
        if "could not enter raw repl" in err:
            return (
                "%s: the board on %s does not answer like MicroPython's REPL (%s): is "
                "MicroPython flashed on it (README, On real hardware)? Press its EN/RST "
                "button, %s" % (step, self.port, last, again)
            )
        return "%s: mpremote failed (%s); %s" % (step, last, again)

    # -- steps -------------------------------------------------------------------------------
    def survey(self):
        out = self.mpremote(["exec", SURVEY], "survey")
        files, dirs = {}, set()
        for ln in out.splitlines():
            parts = ln.split(" ")
            if parts[0] == "V" and len(parts) >= 3:
                self.version = parts[2]
                if parts[1] != "micropython":
                    raise DeployError(
                        "survey: the board on %s runs %s, not MicroPython" % (self.port, parts[1])
                    )
            elif parts[0] == "D" and len(parts) >= 2:
                dirs.add(ln[2:])
            elif parts[0] == "F" and len(parts) >= 3:
                path, size = ln[2:].rsplit(" ", 1)
                files[path] = int(size)
            elif parts[0] == "W":
                self.say("could not stretch the watchdog (%s)" % ln[2:])
        if self.version is None:
            raise DeployError("survey: no answer from MicroPython on %s: %r" % (self.port, out))
        v = tuple(int(x) for x in re.findall(r"\d+", self.version)[:2])
        if v < MIN_MICROPYTHON:
            raise DeployError(
                "survey: the board runs MicroPython v%s; this firmware needs "
                "v%d.%d or later: flash a newer MicroPython with esptool (README, "
                "On real hardware), then deploy again" % ((self.version,) + MIN_MICROPYTHON)
            )
        return files, dirs

    def copy(self, on_board, dirs_on_board):
        out = self.mpremote(self.copy_args(on_board, dirs_on_board), "copy")
        self.up_to_date = [
            ln.split(":", 1)[1].strip().lstrip("./")
            for ln in out.splitlines()
            if ln.startswith("Up to date:")
        ]
        self.copied = [p for p in self.files if p not in self.up_to_date]
        self.removed = self.stale(on_board)
        self.left = [p for p in sorted(on_board) if p not in self.files and p not in self.removed]

    def verify(self):
        args = ["fs", "sha256sum"] + [":" + p for p in self.files]
        out = self.mpremote(args, "verify")
        got, current = {}, None
        for ln in out.splitlines():
            ln = ln.strip()
            if ln.startswith("sha256sum :"):
                current = ln[len("sha256sum :") :]
            elif current is not None and re.fullmatch(r"[0-9a-f]{64}", ln):
                got[current] = ln
                current = None
        bad = [p for p, (size, digest) in self.files.items() if got.get(p) != digest]
        if bad:
            raise DeployError(
                "verify: %d file(s) differ on the board after the copy: %s; "
                "run deploy again" % (len(bad), ", ".join(bad))
            )

    def reset(self):
        self.mpremote(["reset"], "reset")

    def watch_boot(self):
        """Read the console after the reset until the board joins the broker or says why not."""
        deadline = time.monotonic() + self.boot_timeout
        ser = None
        lines, buf = [], b""
        slow = None
        while time.monotonic() < deadline:
            if ser is None:
                try:
                    ser = serial.serial_for_url(
                        self.port, do_not_open=True, baudrate=115200, timeout=0.2
                    )
                    ser.dtr = False  # ESP32 auto-reset wiring: neither EN nor IO0 asserted
                    ser.rts = False
                    ser.open()
                except (serial.SerialException, OSError, ValueError):
                    ser = None
                    time.sleep(0.2)
                    continue
            try:
                data = ser.read(4096)
            except (serial.SerialException, OSError):
                ser = None
                continue
            buf += data
            *done, buf = buf.split(b"\n")
            for raw in done:
                line = raw.decode("utf-8", "replace").strip("\r")
                lines.append(line)
                if OK_LINE.search(line):
                    ser.close()
                    m = re.search(r"connected to (\S+)", line)
                    return "booted and joined the broker at %s" % (m.group(1) if m else "?")
                for pattern, text in BAD_LINES:
                    if pattern.search(line):
                        ser.close()
                        raise DeployError("boot: " + self._fill(text, line))
                for pattern, text in SLOW_LINES:
                    if pattern.search(line):
                        slow = self._fill(text, line)
        if ser is not None:
            ser.close()
        tail = "; last lines: " + " | ".join(lines[-5:]) if lines else " (it printed nothing)"
        raise DeployError(
            "boot: the board did not report joining the broker within %.0f s%s%s."
            " Watch it with: stewart monitor --site %s %s"
            % (
                self.boot_timeout,
                ": " + slow if slow else "",
                tail,
                _short(self.site.path),
                self.board.node,
            )
        )

    def _fill(self, text, line):
        return text.format(
            line=line.split(" ", 2)[-1] if line[:1].isdigit() else line,
            node=self.board.node,
            secrets=_short(self.site.secrets_path),
            broker="%s:%d" % (self.site.broker["host"], self.site.broker["port"]),
        )

    def run(self, workdir, reset=True):
        self.build(workdir)
        self.say(
            "%d files, %d bytes%s -> %s"
            % (
                len(self.files),
                sum(s for s, _ in self.files.values()),
                " (.mpy)" if self.mpy else "",
                self.port,
            )
        )
        on_board, dirs = self.survey()
        self.say("MicroPython v%s, %d files on the board" % (self.version, len(on_board)))
        self.copy(on_board, dirs)
        self.say(
            "copied %d, up to date %d%s"
            % (
                len(self.copied),
                len(self.up_to_date),
                ", removed %s" % " ".join(self.removed) if self.removed else "",
            )
        )
        self.verify()
        self.say("verified (SHA-256 of all %d files)" % len(self.files))
        parts = [
            "MicroPython v%s" % self.version,
            "%d files (%d copied, %d up to date)"
            % (len(self.files), len(self.copied), len(self.up_to_date)),
            "verified",
        ]
        if reset:
            self.reset()
            self.say("reset; watching its console")
            parts.append(self.watch_boot())
        self.summary = ", ".join(parts)
        return self.summary

    def plan(self, stage_name=None):
        """The plan: files, hashes and the mpremote commands; `stage_name` is how the image's
        directory is named in them (default: its path)."""
        if stage_name is None:
            return self._plan()
        real, self.stage = self.stage, pathlib.PurePosixPath(stage_name)
        try:
            return self._plan()
        finally:
            self.stage = real

    def _plan(self):
        lines = [
            "%s (%s%s) on %s: %d files, %d bytes%s"
            % (
                self.board.node,
                self.board.kind,
                ", legs %s" % " ".join(map(str, self.board.legs)) if self.board.legs else "",
                self.port,
                len(self.files),
                sum(s for s, _ in self.files.values()),
                ", precompiled .mpy" if self.mpy else "",
            )
        ]
        for p, (size, digest) in self.files.items():
            lines.append("    %-28s %6d  %s" % (p, size, digest[:16]))
        base = mpremote_command() + ["connect", self.port]
        lines.append("  survey:  " + " ".join(shlex.quote(a) for a in base + ["exec", "<survey>"]))
        lines.append("  copy:    " + " ".join(shlex.quote(a) for a in base + self.copy_args()))
        lines.append(
            "  verify:  "
            + " ".join(
                shlex.quote(a) for a in base + ["fs", "sha256sum"] + [":" + p for p in self.files]
            )
        )
        lines.append("  reset:   " + " ".join(shlex.quote(a) for a in base + ["reset"]))
        return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(prog="stewart deploy", description=__doc__.splitlines()[0])
    ap.add_argument("boards", nargs="*", help="node names (default: all of the site's boards)")
    ap.add_argument(
        "--site",
        default=os.environ.get("STEWART_SITE"),
        help="site file, e.g. site/thesis-rig.json (default: $STEWART_SITE)",
    )
    ap.add_argument("--secrets", help="secrets file (default: <site>.secrets.json)")
    ap.add_argument("--port", help="serial port or pyserial URL instead of the site's (one board)")
    ap.add_argument("--mpy", action="store_true", help="precompile the modules with mpy-cross")
    ap.add_argument(
        "--march",
        default="xtensawin",
        help="mpy-cross -march: xtensawin (ESP32, S2, S3, the default) or rv32imc (C3, C6)",
    )
    ap.add_argument("--dry-run", action="store_true", help="print the plan, touch no board")
    ap.add_argument("--stage", metavar="DIR", help="build the images into DIR/<node> and keep them")
    ap.add_argument("--no-reset", action="store_true", help="leave the board in the REPL")
    ap.add_argument(
        "--boot-timeout",
        type=float,
        default=30.0,
        help="seconds to wait for a reset board to join the broker (default 30)",
    )
    args = ap.parse_args(argv)
    if not args.site:
        ap.error("name the site file: --site site/<rig>.json (or set STEWART_SITE)")

    try:
        site = sitemod.load(args.site, args.secrets)
        boards = site.select(args.boards)
        if args.port and len(boards) != 1:
            raise sitemod.SiteError("--port needs exactly one board named")
    except sitemod.SiteError as e:
        print("deploy: %s" % e, file=sys.stderr)
        return 2
    masked = False
    if args.dry_run:
        try:
            site.check_secrets()
        except sitemod.SiteError as e:
            masked = True
            print(
                "deploy: %s\n(dry run: board.json planned with *** for the passwords; its "
                "size and hash will differ)" % e,
                file=sys.stderr,
            )
    results = []
    with tempfile.TemporaryDirectory(prefix="deploy-") as tmp:
        work = args.stage or tmp
        for b in boards:
            d = BoardDeploy(
                site,
                b,
                port=args.port,
                mpy=args.mpy,
                march=args.march,
                echo=lambda s: print("deploy: " + s, flush=True),
                boot_timeout=args.boot_timeout,
            )
            try:
                if args.dry_run:
                    d.build(work, masked=masked)
                    print(d.plan(None if args.stage else "IMAGE"), flush=True)
                    results.append((b.node, True, "dry run"))
                    continue
                results.append((b.node, True, d.run(work, reset=not args.no_reset)))
            except (DeployError, sitemod.SiteError, image.ImageError) as e:
                results.append((b.node, False, str(e)))
                print("deploy: %s: FAILED: %s" % (b.node, e), file=sys.stderr, flush=True)
    if args.dry_run and not args.stage:
        print(
            "(IMAGE: each board's image, built in a temporary directory that is now "
            "deleted; --stage DIR keeps them)"
        )
    print("deploy report (%s):" % _short(site.path))
    for node, ok, text in results:
        print("  %-8s %-6s %s" % (node, "OK" if ok else "FAILED", text))
    return 0 if all(ok for _, ok, _ in results) else 1


if __name__ == "__main__":
    from tools.rig.cli import exit_cleanly

    exit_cleanly(main)
