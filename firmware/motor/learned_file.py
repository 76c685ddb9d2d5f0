# What a motor board learned about its actuators (their speed at full command, per direction,
# and the ESCON's lag: motor/estimator.py, motor/lag.py), kept on its flash beside board.json
# so that a reboot starts from it. Written rarely (flash wear): after homing, on `drive` when
# it changed by more than 2 %, and after `tune`.
#
#   {"legs": {"1": {"v_out_mm_s": 71.9, "v_in_mm_s": 60.2, "lag_ms": 48.5}, "2": {...}}}
#
# lag_ms is optional (files written before it was learned have none).
import json
import os

from common.log import log
from common.wire import number

_RANGE_MM_S = (5.0, 300.0)  # a stored speed outside this is not a speed this board learned
KEYS = ("v_out_mm_s", "v_in_mm_s")
LAG_KEY = "lag_ms"
_LAG_RANGE_MS = (10.0, 150.0)  # the estimator's range


class LearnedFile:
    def __init__(self, path):
        self.path = path

    def load(self, legs):
        """{leg: (v_out_mm_s, v_in_mm_s, lag_ms or None)} for the legs stored, or {} (no
        file; an unreadable or invalid one is logged and ignored)."""
        try:
            with open(self.path) as f:
                d = json.load(f)
        except OSError:
            return {}
        except ValueError:
            log(
                "motor",
                "%s is not JSON: ignored, learning from board.json's v_max_mm_s" % self.path,
            )
            return {}
        try:
            return _check(d, legs)
        except ValueError as e:
            log("motor", "%s: %s: ignored, learning from board.json's v_max_mm_s" % (self.path, e))
            return {}

    def save(self, speeds):
        """speeds: {leg: (v_out_mm_s, v_in_mm_s, lag_ms)}. Write, then rename over the old
        file (littlefs replaces it; FAT needs it removed first)."""
        d = {}
        for leg in speeds:
            v = speeds[leg]
            d[str(leg)] = {
                KEYS[0]: round(v[0], 2),
                KEYS[1]: round(v[1], 2),
                LAG_KEY: round(v[2], 2),
            }
        tmp = self.path + ".tmp"
        with open(tmp, "w") as f:
            json.dump({"legs": d}, f)
        try:
            os.rename(tmp, self.path)
        except OSError:
            try:
                os.remove(self.path)
            except OSError:
                pass
            os.rename(tmp, self.path)


def _check(d, legs):
    if not isinstance(d, dict) or not isinstance(d.get("legs"), dict):
        raise ValueError('not {"legs": {...}}')
    out = {}
    stored = d["legs"]
    for leg in legs:
        e = stored.get(str(leg))
        if e is None:
            continue
        if not isinstance(e, dict):
            raise ValueError("leg %s is not an object" % leg)
        where = "leg %s: " % leg
        v_out, v_in = (_value(e.get(k), where + k, _RANGE_MM_S) for k in KEYS)
        lag = e.get(LAG_KEY)
        out[leg] = (
            v_out,
            v_in,
            None if lag is None else _value(lag, where + LAG_KEY, _LAG_RANGE_MS),
        )
    return out


def _value(x, name, bounds):
    """x as a float, or ValueError if it is no number within bounds (lo, hi)."""
    number(x, name, bounds[0], bounds[1])
    return float(x)
