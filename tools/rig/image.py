"""A board's filesystem image (SPEC §9.1): what goes on the flash of one board.

    main.py          the entry point: the stable loader's call (firmware/main.py)
    loader.py        the stable loader (firmware/loader.py): picks the image that boots
                     (this one, or one an update staged in a/ or b/: docs/UPDATES.md)
    board.json       the board's configuration
    manifest.json    the image's files with their sizes and sha256 (tools/rig/ota.py)
    common/          firmware/common
    <kind>/          firmware/<kind>, with its entry point <kind>/main.py
    common/version.py  VERSION: the release and git commit of the tools that built the image
                     (tools/rig/version.py; firmware/common/version.py's "dev" where no image
                     was built: the lockstep emulator); every board reports it in its status

The emulator boots from such an image exactly as a board boots from its flash; the deploy
tool copies the same image to a real board. Emulator modules never go into it.
"""

import hashlib
import json
import pathlib
import shutil
import subprocess

import mpy_cross  # PyPI mpy-cross, pinned in requirements.txt: the package holds the binary

from tools.rig import ota, version

PACKAGE = pathlib.Path(__file__).resolve().parent
REPO = PACKAGE.parents[1]  # a checkout's root (site-packages when installed)
# firmware/ and mosquitto/: the checkout's, or the copy an installed package carries
# (setup.py puts them into tools/rig/bundle/ of the wheel).
BUNDLE = PACKAGE / "bundle"
DATA = REPO if (REPO / "firmware" / "common").is_dir() else BUNDLE
FIRMWARE = DATA / "firmware"
EMULATOR = REPO / "host_emulator"
VERSION_FILE = "common/version.py"
KEY_FILE = "update.key"  # firmware/common/update.py KEY_FILE
STABLE = ("main.py", "loader.py")  # at the top of the flash; an update never changes them
KINDS = ("motor", "imu")

# Top-level names that must never be files on a board: from v1.21 a machine.py/time.py/...
# on the flash overrides the built-in module (FACTS B3); the emulator's stand-ins of
# machine, network, micropython and umqtt are exactly such files.
SHADOWS = frozenset(
    (
        "machine",
        "network",
        "micropython",
        "umqtt",
        "time",
        "utime",
        "json",
        "os",
        "sys",
        "esp",
        "esp32",
        "socket",
        "select",
        "struct",
        "gc",
        "math",
        "io",
        "errno",
        "binascii",
        "hashlib",
        "random",
        "re",
        "asyncio",
        "uasyncio",
        "collections",
        "array",
        "neopixel",
        "onewire",
        "vfs",
        "_thread",
        "bluetooth",
        "ssl",
        "tls",
        "requests",
        "mip",
        "ntptime",
        "webrepl",
        "dht",
        "ds18x20",
        "inisetup",
        "_boot",
        "flashbdev",
    )
)


class ImageError(ValueError):
    """The image would not be a correct board image (names the file and why)."""


def check_files(files):
    """Refuse emulator modules and files that would shadow MicroPython's built-ins (FACTS B3).
    `files` is [(source path, path on the board)] as firmware_files() gives."""
    for src, rel in files:
        src = pathlib.Path(src).resolve()
        if src == EMULATOR or EMULATOR in src.parents:
            raise ImageError(
                "refusing to put %s on a board: it is the host emulator's "
                "stand-in (%s), not firmware" % (rel, src)
            )
        top = rel.split("/")[0]
        for ext in (".py", ".mpy"):
            if top.endswith(ext):
                top = top[: -len(ext)]
        if top in SHADOWS:
            raise ImageError(
                "refusing to put %s on a board: a file or package named %r "
                "shadows MicroPython's built-in module (FACTS B3)" % (rel, top)
            )
    return files


def sha256(path):
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def mpy_cross_command():
    """The mpy-cross of this venv (PyPI mpy-cross, pinned in requirements.txt)."""
    mpy_cross.fix_perms()
    return [mpy_cross.mpy_cross]


def compile_mpy(src, dest, board_path, march="xtensawin"):
    """mpy-cross `src` into `dest`; the traceback names `board_path`. ImageError on failure."""
    cmd = mpy_cross_command() + ["-o", str(dest), "-s", board_path]
    if march:
        cmd.append("-march=" + march)
    r = subprocess.run(cmd + [str(src)], capture_output=True, text=True, timeout=60)
    if r.returncode != 0:
        raise ImageError("mpy-cross failed on %s: %s" % (src, (r.stderr + r.stdout).strip()))


def firmware_files(kind):
    """(source path, path on the board) of every firmware file for `kind`."""
    if kind not in KINDS:
        raise ValueError("unknown board kind %r (one of %s)" % (kind, ", ".join(KINDS)))
    files = [(FIRMWARE / name, name) for name in STABLE]  # at the top: the board runs /main.py
    for pkg in ("common", kind):
        for src in sorted((FIRMWARE / pkg).rglob("*.py")):
            files.append((src, "%s/%s" % (pkg, src.relative_to(FIRMWARE / pkg).as_posix())))
    return files


def version_module(text):
    """The source of common/version.py for the image (firmware/common/version.py's shape)."""
    return (
        "# Written by tools/rig/image.py: the release and commit of the tools that built\n"
        "# this image.\nVERSION = %r\n" % text
    )


def build(kind, board_json, dest, mpy=False, march="xtensawin", version_text=None, key=None):
    """Write the image for a board of `kind` with configuration `board_json` (a dict).
    With `mpy`, every module but main.py is precompiled to .mpy (mpy-cross, bytecode for
    MicroPython v1.22+; `march` only matters for @native/@viper code). common/version.py
    holds `version_text` (default: version.describe(), the release and git commit).
    manifest.json lists the image's files, signed with the site's update `key` if given, which
    then also goes into update.key (the board checks updates with it)."""
    dest = pathlib.Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    stamped = dest / ".version.py"
    version_text = version_text or version.describe()
    stamped.write_text(version_module(version_text))
    files = [
        (stamped if rel == VERSION_FILE else src, rel)
        for src, rel in check_files(firmware_files(kind))
    ]
    for src, rel in files:
        if mpy and rel != "main.py":
            rel = rel[:-3] + ".mpy"
            target = dest / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            compile_mpy(src, target, rel[:-4] + ".py", march)
            continue
        target = dest / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, target)
    stamped.unlink()
    (dest / "board.json").write_text(json.dumps(board_json, indent=2) + "\n")
    text = ota.manifest_text(board_json.get("node", ""), kind, version_text, ota.image_files(dest))
    (dest / "manifest.json").write_text(ota.stored_manifest(text, key))
    if key is not None:  # the site's update key: on the board, never in an update's image
        (dest / KEY_FILE).write_text(key.hex() + "\n")
    return dest


def listing(dest):
    """{path on the board: (size, sha256 hex)} of every file of a built image."""
    dest = pathlib.Path(dest)
    out = {}
    for p in sorted(dest.rglob("*")):
        if p.is_file():
            out[p.relative_to(dest).as_posix()] = (p.stat().st_size, sha256(p))
    return out
