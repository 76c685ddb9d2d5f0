# board.json (SPEC §9.1) over the defaults of a board kind.
import json


def load(path="board.json"):
    with open(path) as f:
        return json.load(f)


def _kind(v):
    """The JSON kind of a value as the merge compares it (bool before int: True is an int)."""
    if isinstance(v, bool):
        return "true or false"
    if isinstance(v, int):
        return "an integer"
    if isinstance(v, float):
        return "a number"
    if isinstance(v, str):
        return "a string"
    if isinstance(v, (list, tuple)):
        return "a list"
    if isinstance(v, dict):
        return "an object"
    return "null"


def _fits(default, v):
    """A value may replace a default of its own kind; a number default also takes an integer
    (JSON's 112 for 112.0); a name default (a string) also takes a list of raw values (the
    IMU's placement: "P1" or [AXIS_MAP_CONFIG, AXIS_MAP_SIGN]; the board's own checks judge it)."""
    want, got = _kind(default), _kind(v)
    return (
        want == got
        or (want == "a number" and got == "an integer")
        or (want == "a string" and got == "a list")
    )


def merge(defaults, overrides, where="board.json"):
    """A copy of `defaults` updated from `overrides`, section by section.

    An unknown key or a value of the wrong kind (a string where the default is a number, ...)
    raises ValueError, so a typo in board.json stops the boot with a clear message instead of
    being silently ignored or failing later in the control loop.
    """
    if not isinstance(overrides, dict):
        raise ValueError("%s must be an object" % where)
    out = dict(defaults)
    for k in overrides:
        if k not in defaults:
            raise ValueError("%s: unknown key %r" % (where, k))
        v = overrides[k]
        d = defaults[k]
        if isinstance(d, dict):
            v = merge(d, v, where + "." + k)
        elif not _fits(d, v):
            raise ValueError("%s.%s must be %s, not %s" % (where, k, _kind(d), _kind(v)))
        out[k] = v
    return out
