# The calibration offsets a `calibrate` command read from the chip, kept on the board's
# filesystem so that the next start writes them instead of the thesis' averages.
import json
import os

from common.log import log
from imu.bno055 import pack_offsets


class OffsetsFile:
    def __init__(self, path):
        self.path = path

    def load(self):
        """The stored offsets, or None (no file; an unreadable or invalid one is logged)."""
        try:
            with open(self.path) as f:
                d = json.load(f)
        except OSError:
            return None
        except ValueError:
            log("imu", "%s is not JSON: ignored" % self.path)
            return None
        try:
            if not isinstance(d, dict):
                raise ValueError("not an object")
            pack_offsets(d)
        except ValueError as e:
            log("imu", "%s: %s: ignored" % (self.path, e))
            return None
        return d

    def save(self, offsets):
        """Write, then rename over the old file (littlefs replaces it; FAT needs it removed
        first, which leaves a moment without one)."""
        tmp = self.path + ".tmp"
        with open(tmp, "w") as f:
            json.dump(offsets, f)
        try:
            os.rename(tmp, self.path)
        except OSError:
            self.clear()
            os.rename(tmp, self.path)

    def clear(self):
        try:
            os.remove(self.path)
        except OSError:  # nothing stored
            pass
