"""The run, live in Foxglove: the recorder's channels served by foxglove-sdk's WebSocket server.

    python -m tools.rig.recording.live --broker HOST:PORT [--foxglove 127.0.0.1:8765] [--seconds S]

(the same as `record --foxglove` without a file). In Foxglove: Open connection → Foxglove
WebSocket → ws://127.0.0.1:8765, then Layout → Import from file →
tools/rig/recording/stewart-layout.json. The controller (`--foxglove`) and ./demo
(`--foxglove`) serve the same channels from their own process.

The server binds 127.0.0.1 by default; pass 0.0.0.0:8765 to watch from another machine on
the boat's network (it has no authentication: only on a network you trust).
"""

import argparse
import sys
import threading

from tools.rig.recording import record as R
from tools.rig.recording.tap import parse_hostport


def main(argv=None):
    ap = argparse.ArgumentParser(
        prog="python -m tools.rig.recording.live",
        description="Serve a running rig live to Foxglove.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    ap.add_argument(
        "--broker", type=lambda s: parse_hostport(s, 1883), required=True, metavar="HOST:PORT"
    )
    ap.add_argument("--user")
    ap.add_argument("--password")
    ap.add_argument("--prefix", default="stewart")
    ap.add_argument(
        "--foxglove", type=parse_hostport, default=("127.0.0.1", 8765), metavar="HOST:PORT"
    )
    ap.add_argument("--seconds", type=float, help="stop after this long (default: Ctrl-C)")
    args = ap.parse_args(argv)
    rec = R.open_recorder(None, args.foxglove, args.prefix)
    print(
        "live: ws://%s:%d (Foxglove: Open connection -> Foxglove WebSocket); Ctrl-C ends"
        % args.foxglove,
        flush=True,
    )
    try:
        R.record(
            args.broker[0],
            args.broker[1],
            rec,
            args.prefix,
            args.user,
            args.password,
            args.seconds,
            stop=threading.Event(),
        )
    finally:
        rec.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
