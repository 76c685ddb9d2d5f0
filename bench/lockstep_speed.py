"""How fast the whole-platform lockstep emulator runs, this tree against another, side by side
(figures printed, not asserted).

    .venv/bin/python bench/lockstep_speed.py [--base DIR] [--seconds 5]

Each tree runs the same scenario in its own process, both at the same time, `--rounds`
times: boot, home, park, drive, `--seconds` of compensation on the sine sea
(host_emulator.platform.Platform, board.json 72.1 mm/s, 10 ms hops, seed 3; each tree's own
default actuators). Prints virtual seconds per CPU second of the process (the machine is
shared: wall time would measure the neighbours) for each, the best of the rounds, and the
ratio.
"""

import argparse
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent
CODE = """
import contextlib, io, sys, time
sys.path.insert(0, ".")
from host_emulator import sea
from host_emulator.platform import Platform
try:
    from tools.rig.controller import PlatformController
except ImportError:  # a tree from before tools/rig/
    from tools.controller import PlatformController
t = time.process_time()
with contextlib.redirect_stdout(io.StringIO()):
    p = Platform(sea.SineSea(), lambda pub, now: PlatformController(pub, now, {}),
                 v_max_mm_s=72.1, hop_ms=10, seed=3)
    p.start()
    p.measure(%g)
print(p.ls.clock.now_us() / 1e6 / (time.process_time() - t))
"""


def start(tree, seconds):
    return subprocess.Popen(
        [sys.executable, "-c", CODE % seconds],
        cwd=tree,
        text=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )


def result(proc):
    out, err = proc.communicate()
    if proc.returncode:
        raise RuntimeError(err)
    return float(out.split()[-1])


def speeds(base, seconds):
    """Both trees at once (the same neighbours on the machine for both)."""
    a = start(base, seconds)
    b = start(ROOT, seconds)
    return result(a), result(b)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True, help="the other tree (e.g. a git worktree)")
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args(argv)
    rows = []
    for _ in range(args.rounds):
        rows.append(speeds(args.base, args.seconds))
    base = max(r[0] for r in rows)
    new = max(r[1] for r in rows)
    print(
        "# .venv/bin/python bench/lockstep_speed.py --base %s --seconds %g --rounds %d"
        % (args.base, args.seconds, args.rounds)
    )
    for k, (b, n) in enumerate(rows):
        print("round %d: base %.1f×, this tree %.1f× (virtual s per CPU s)" % (k + 1, b, n))
    print(
        "lockstep platform, whole run with %g s of compensation: base %.1f×, this tree "
        "%.1f× (best of %d each): ratio %.2f" % (args.seconds, base, new, args.rounds, new / base)
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
