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
        v = []
        for k in KEYS:
            x = e.get(k)
            if (
                isinstance(x, bool)
                or not isinstance(x, (int, float))
                or not _RANGE_MM_S[0] <= x <= _RANGE_MM_S[1]
            ):
                raise ValueError(
                    "leg %s: %s=%r is not a speed of %g … %g mm/s"
                    % (leg, k, x, _RANGE_MM_S[0], _RANGE_MM_S[1])
                )
            v.append(float(x))
        lag = e.get(LAG_KEY)
        if lag is not None and (
            isinstance(lag, bool)
            or not isinstance(lag, (int, float))
            or not _LAG_RANGE_MS[0] <= lag <= _LAG_RANGE_MS[1]
        ):
            raise ValueError(
                "leg %s: %s=%r is not a lag of %g … %g ms"
                % (leg, LAG_KEY, lag, _LAG_RANGE_MS[0], _LAG_RANGE_MS[1])
            )
        out[leg] = (v[0], v[1], None if lag is None else float(lag))
    return out
