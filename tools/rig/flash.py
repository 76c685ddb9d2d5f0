"""Flash MicroPython onto a board with esptool (pinned in requirements.txt), after checking that
the image is a MicroPython this firmware supports (v1.22 or later: umqtt.simple frozen in,
SPEC §9.1):

    stewart flash PORT|NODE FIRMWARE.bin [--site S] [--chip esp32] [--no-erase] [--dry-run]

The image is downloaded by the user (https://micropython.org/download/ESP32_GENERIC/, e.g.
ESP32_GENERIC-20241129-v1.24.1.bin); nothing here fetches it. Its version is read from the
banner inside the image ("MicroPython v1.24.1 on 2024-11-29"), not from its name.
"""

import pathlib
import re
import subprocess
import sys

MIN_MICROPYTHON = (1, 22)  # deploy.py checks the running board against the same
# Where the image goes (esptool's --chip, MicroPython's download page per chip family):
# the classic ESP32 and the S2 keep their second-stage boot loader at 0x1000, later chips at 0.
OFFSETS = {"esp32": 0x1000, "esp32s2": 0x1000, "esp32s3": 0x0, "esp32c3": 0x0, "esp32c6": 0x0}
BANNER = re.compile(rb"MicroPython v(\d+)\.(\d+)(?:\.(\d+))?(?:-[\w.]+)? on (\d{4}-\d\d-\d\d)")
BAUD = 460800


class FlashError(Exception):
    """The image or the port is not fit to flash; the message says why."""


def image_version(path):
    """(major, minor, patch, date) of the MicroPython in an image file, from its banner."""
    path = pathlib.Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise FlashError("cannot read %s: %s" % (path, e.strerror or e)) from e
    m = BANNER.search(data)
    if m is None:
        raise FlashError(
            '%s is not a MicroPython image (no "MicroPython vX.Y" banner in it); '
            "download one from https://micropython.org/download/ESP32_GENERIC/" % path
        )
    return int(m.group(1)), int(m.group(2)), int(m.group(3) or 0), m.group(4).decode()


def check_image(path):
    """The image's version text; FlashError for an unsupported MicroPython."""
    major, minor, patch, date = image_version(path)
    text = "v%d.%d.%d (%s)" % (major, minor, patch, date)
    if (major, minor) < MIN_MICROPYTHON:
        raise FlashError(
            "%s holds MicroPython %s; this firmware needs v%d.%d or later "
            "(umqtt.simple frozen in): download a newer one"
            % (path, text, MIN_MICROPYTHON[0], MIN_MICROPYTHON[1])
        )
    return text


def esptool_commands(port, image, chip="esp32", erase=True, baud=BAUD):
    """The esptool runs (argument lists after `python -m esptool`), esptool v5's spelling."""
    if chip not in OFFSETS:
        raise FlashError("unknown chip %r (one of %s)" % (chip, ", ".join(OFFSETS)))
    base = ["--chip", chip, "--port", port]
    cmds = [base + ["erase-flash"]] if erase else []
    cmds.append(
        base + ["--baud", str(baud), "write-flash", "-z", "0x%x" % OFFSETS[chip], str(image)]
    )
    return cmds


def run(cmds, out=print):
    for args in cmds:
        cmd = [sys.executable, "-m", "esptool"] + args
        out("flash: " + " ".join(cmd[2:]))
        r = subprocess.run(cmd, stdin=subprocess.DEVNULL)
        if r.returncode != 0:
            raise FlashError(
                "esptool %s failed (exit %d). If the board does not enter its "
                "boot loader, hold BOOT while esptool connects" % (args[4], r.returncode)
            )
