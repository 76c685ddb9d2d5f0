# The stable loader (SPEC §9.1, docs/UPDATES.md): main.py calls start(), which picks the
# image to boot and runs its kind's entry point (<kind>/main.py). An update over the air
# (common/update.py) never rewrites this file or main.py; only `stewart deploy` over USB does.
#
# Images: "" is the one deploy put at the top of the flash, "a" and "b" are the directories
# updates are staged into. Two small files, each replaced only by a rename (atomic on
# LittleFS v2, the ESP32 port's filesystem: FACTS B5), say which one boots:
#   image.json  {"slot": S}: the confirmed image (absent: "")
#   trial.json  {"slot": S, "boots": n, "trial_ms": T, "why": ...}: an image switched to and
#               not yet confirmed healthy. Booting it counts a boot; a boot that finds
#               TRIAL_BOOTS already counted goes back to image.json's and writes
#               rollback.json {"slot", "version", "why"} for the node to report.
# The trial image confirms itself (confirm(), once its node is healthy); unless it does
# within trial_ms, a one-shot timer resets the board, and an exception out of it resets the
# board at once: both end the trial on the next boot.
import json
import os
import sys

IMAGE = "image.json"
TRIAL = "trial.json"
ROLLBACK = "rollback.json"
TRIAL_BOOTS = 2  # boots a trial image gets (one power cut during a trial is forgiven)
TRIAL_TIMER = 1  # ESP32 hardware timer 1 (the loop guard has timer 0)
SLOTS = ("a", "b")
_S_IFDIR = 0x4000  # os.stat()[0]: a directory


class Files:
    """The flash as the loader and the updater use it, relative to `root` ("" on a board:
    the working directory). Tests give an emulated flash with the same methods."""

    def __init__(self, root=""):
        self.root = root

    def path(self, rel):
        if not self.root:
            return rel
        return self.root + "/" + rel if rel else self.root

    def open(self, rel, mode="rb"):
        return open(self.path(rel), mode)

    def rename(self, a, b):
        os.rename(self.path(a), self.path(b))

    def remove(self, rel):
        os.remove(self.path(rel))

    def mkdir(self, rel):
        os.mkdir(self.path(rel))

    def rmdir(self, rel):
        os.rmdir(self.path(rel))

    def listdir(self, rel):
        """[(name, is_dir)] of a directory; [] if it does not exist."""
        d = self.path(rel)
        try:  # listdir and stat: MicroPython's and CPython's os have both (ilistdir: not CPython)
            return [(n, os.stat(d + "/" + n)[0] & _S_IFDIR != 0) for n in os.listdir(d)]
        except OSError:
            return []

    def free(self):
        """Bytes free on the flash, or None where the port cannot say."""
        try:
            s = os.statvfs(self.path("") or "/")
        except (AttributeError, OSError):
            return None
        return s[0] * s[3]

    def exists(self, rel):
        try:
            os.stat(self.path(rel))
            return True
        except OSError:
            return False


def read_json(fs, rel):
    """The object in `rel`, or None when it is missing or not JSON (a cut write)."""
    try:
        with fs.open(rel, "rb") as f:
            d = json.loads(f.read())
    except (OSError, ValueError):
        return None
    return d if isinstance(d, dict) else None


def write_json(fs, rel, obj):
    """Replace `rel` in one step: written beside it, then renamed over it."""
    tmp = rel + ".tmp"
    with fs.open(tmp, "wb") as f:
        f.write(json.dumps(obj).encode())
    fs.rename(tmp, rel)


def discard(fs, rel):
    try:
        fs.remove(rel)
    except OSError:
        pass


def active_slot(fs):
    d = read_json(fs, IMAGE)
    s = d.get("slot") if d else ""
    return s if s in SLOTS else ""


def select(fs):
    """The image this boot runs, as (slot, trial): trial is the trial record when the slot
    boots on trial, else None. Counts the trial boot, or rolls back, on the flash."""
    active = active_slot(fs)
    trial = read_json(fs, TRIAL)
    if trial is not None and (trial.get("slot") not in SLOTS or trial["slot"] == active):
        discard(fs, TRIAL)  # confirmed (cut before the trial file went) or not ours
        trial = None
    if trial is None:
        return active, None
    boots = trial.get("boots", 0)
    if boots >= TRIAL_BOOTS:
        why = trial.get("why") or "no healthy report in %d boots" % boots
        write_json(
            fs, ROLLBACK, {"slot": trial["slot"], "version": trial.get("version"), "why": why}
        )
        discard(fs, TRIAL)
        return active, None
    trial["boots"] = boots + 1
    write_json(fs, TRIAL, trial)
    return trial["slot"], trial


def switch(fs, slot, version, trial_ms):
    """Boot `slot` on trial from the next boot on: the one step of an update that changes
    what boots."""
    write_json(fs, TRIAL, {"slot": slot, "version": version, "boots": 0, "trial_ms": trial_ms})


def confirm(fs):
    """The trial image is healthy: it becomes the confirmed one. True if there was a trial."""
    trial = read_json(fs, TRIAL)
    if trial is None:
        return False
    write_json(fs, IMAGE, {"slot": trial["slot"]})
    discard(fs, TRIAL)
    return True


def end_trial(fs, why):
    """The trial failed (`why`): the next boot rolls back."""
    trial = read_json(fs, TRIAL)
    if trial is not None:
        trial["boots"] = TRIAL_BOOTS
        trial["why"] = why
        write_json(fs, TRIAL, trial)


def start(fs=None):
    """Boot: pick the image, put it first on sys.path, run its kind's main."""
    fs = fs if fs is not None else Files()
    config = read_json(fs, "board.json") or {}
    kind = config.get("kind", "motor")
    slot, trial = select(fs)
    if slot:
        sys.path.insert(0, fs.path(slot))
    if trial is None:
        __import__(kind + ".main")
        return
    import machine

    def expire(timer):
        if fs.exists(TRIAL):
            end_trial(fs, "no healthy report within %d ms" % trial["trial_ms"])
            machine.reset()

    machine.Timer(TRIAL_TIMER).init(
        mode=machine.Timer.ONE_SHOT, period=trial["trial_ms"], callback=expire
    )
    try:
        __import__(kind + ".main")
    except Exception as e:  # the trial image failed: back to the confirmed one
        end_trial(fs, "the image stopped: %r" % (e,))
        machine.reset()
