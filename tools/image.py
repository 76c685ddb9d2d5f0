"""A board's filesystem image (SPEC §9.1): what goes on the flash of one board.

    main.py          the kind's entry point (firmware/<kind>/main.py)
    board.json       the board's configuration
    common/          firmware/common
    <kind>/          firmware/<kind>

The emulator boots from such an image exactly as a board boots from its flash; the deploy
tool copies the same image to a real board. Emulator modules never go into it.
"""

import json
import pathlib
import shutil

FIRMWARE = pathlib.Path(__file__).resolve().parent.parent / "firmware"
KINDS = ("motor", "imu")


def firmware_files(kind):
    """(source path, path on the board) of every firmware file for `kind`."""
    if kind not in KINDS:
        raise ValueError("unknown board kind %r (one of %s)" % (kind, ", ".join(KINDS)))
    files = [(FIRMWARE / kind / "main.py", "main.py")]
    for pkg in ("common", kind):
        for src in sorted((FIRMWARE / pkg).rglob("*.py")):
            files.append((src, "%s/%s" % (pkg, src.relative_to(FIRMWARE / pkg).as_posix())))
    return files


def build(kind, board_json, dest):
    """Write the image for a board of `kind` with configuration `board_json` (a dict)."""
    dest = pathlib.Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    for src, rel in firmware_files(kind):
        target = dest / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, target)
    (dest / "board.json").write_text(json.dumps(board_json, indent=2) + "\n")
    return dest
