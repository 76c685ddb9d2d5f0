"""The recorder's process: tap.ProcessRecorder starts `python -m tools.rig.recording.child`
and pickles into its stdin first (path, foxglove, prefix, max_bytes, max_seconds), then one
tuple per call: ("m", topic, payload, t_ns) a message, ("w", topic, data, t_ns,
publish_t_ns) and ("j", topic, body, t_ns) a derived or controller channel, ("meta", name,
fields) metadata; None (or the end of stdin: the controller gone) closes the files.
"""

import os
import pickle
import signal
import sys

from tools.rig.recording import channels as C
from tools.rig.recording.record import open_recorder

NICE = 10  # below the controller's priority: on a busy host the control path goes first
SPECS = {s.topic: s for s in (C.POLL, C.TRUTH, C.INVALID_SPEC, C.POSE, C.ATTITUDE, C.OWN_ATTITUDE)}


def serve(stream):
    """Record what comes in on `stream` (a binary file) until None or its end."""
    path, foxglove, prefix, max_bytes, max_seconds = pickle.load(stream)
    rec = open_recorder(
        path, foxglove, prefix, threaded=False, max_bytes=max_bytes, max_seconds=max_seconds
    )
    try:
        while True:
            try:
                item = pickle.load(stream)
            except EOFError:
                break
            if item is None:
                break
            kind = item[0]
            if kind == "m":
                rec.message(item[1], item[2], item[3])
            elif kind == "w":
                rec.write(SPECS[item[1]], item[2], item[3], item[4])
            elif kind == "j":
                rec.write_json(SPECS[item[1]], item[2], item[3])
            else:
                rec.set_metadata(item[1], item[2])
    finally:
        rec.close()


def main(argv=None):
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C ends the controller, which closes us
    try:
        os.nice(NICE)
    except (AttributeError, OSError):
        pass
    serve(sys.stdin.buffer)
    return 0


if __name__ == "__main__":
    sys.exit(main())
