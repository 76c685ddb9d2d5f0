"""The legs' speed budget from what the boards learned (issue 9): each motor board reports its
legs' speeds in its retained status, "legs": {"<leg>": {"v_out_mm_s", "v_in_mm_s", ...}}; the
limiter keeps every leg within its own speed each way."""

import math


def _speed(x):
    """x (mm/s) as m/s, or None if it is no usable speed."""
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) or x <= 0:
        return None
    return x / 1000.0


def learned_speeds(boards):
    """{leg: (v_out, v_in) m/s} from [(status dict or None, the board's legs)]; a leg its board
    does not report, or reports with no usable number, is left out."""
    out = {}
    for status, legs in boards:
        reported = (status or {}).get("legs")
        if not isinstance(reported, dict):
            continue
        for leg in legs:
            d = reported.get(str(leg))
            if isinstance(d, dict):
                v = (_speed(d.get("v_out_mm_s")), _speed(d.get("v_in_mm_s")))
                if None not in v:
                    out[leg] = v
    return out


def leg_speed_budgets(learned, fallback, cap=None, legs=range(1, 7)):
    """((v_out, v_in) m/s per leg, in the order of `legs`): each leg's learned speeds,
    `fallback` both ways for a leg not in `learned`, neither above `cap` (None: no cap)."""
    out = []
    for leg in legs:
        v_out, v_in = learned.get(leg, (fallback, fallback))
        if cap is not None:
            v_out, v_in = min(v_out, cap), min(v_in, cap)
        out.append((v_out, v_in))
    return tuple(out)
