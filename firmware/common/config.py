# board.json (SPEC §9.1) over the defaults of a board kind.
import json


def load(path="board.json"):
    with open(path) as f:
        return json.load(f)


def merge(defaults, overrides, where="board.json"):
    """A copy of `defaults` updated from `overrides`, section by section.

    An unknown key raises ValueError, so a typo in board.json stops the boot with a clear
    message instead of being silently ignored.
    """
    out = dict(defaults)
    for k in overrides:
        if k not in defaults:
            raise ValueError("%s: unknown key %r" % (where, k))
        v = overrides[k]
        if isinstance(defaults[k], dict):
            if not isinstance(v, dict):
                raise ValueError("%s.%s must be an object" % (where, k))
            v = merge(defaults[k], v, where + "." + k)
        out[k] = v
    return out
