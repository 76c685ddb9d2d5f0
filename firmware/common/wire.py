# Reading what arrives over MQTT: every payload is untrusted. Each check raises ValueError
# with a message fit for the error topic; the caller reports it and keeps its last valid state.
import json


def decode(msg):
    """bytes -> dict, or ValueError."""
    try:
        d = json.loads(msg.decode() if isinstance(msg, (bytes, bytearray)) else msg)
    except ValueError:  # also UnicodeError and CPython's JSONDecodeError
        raise ValueError("payload is not JSON")
    if not isinstance(d, dict):
        raise ValueError("payload is not a JSON object")
    return d


def is_number(x):
    # bool is an int in Python, but true/false is no number on the wire
    return isinstance(x, (int, float)) and not isinstance(x, bool) and x - x == 0  # finite


def number(x, name, lo=None, hi=None):
    if not is_number(x):
        raise ValueError("%s must be a finite number" % name)
    if (lo is not None and x < lo) or (hi is not None and x > hi):
        raise ValueError("%s=%s outside %s..%s" % (name, x, lo, hi))
    return x


def flag(x, name):
    if not isinstance(x, bool):
        raise ValueError("%s must be true or false" % name)
    return x


def only(d, allowed, what):
    for k in d:
        if k not in allowed:
            raise ValueError("%s: unknown field %r" % (what, k))


def numbers(x, name, n):
    if not isinstance(x, list) or len(x) != n:
        raise ValueError("%s must be a list of %d numbers" % (name, n))
    return x
