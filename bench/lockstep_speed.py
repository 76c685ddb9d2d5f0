"""How fast the whole-platform lockstep emulator runs, this tree against another, side by side
(figures printed, not asserted).

    .venv/bin/python bench/lockstep_speed.py [--base DIR] [--seconds 5]

Each tree runs the same scenario in its own process, one after the other, twice: boot, home,
park, drive, `--seconds` of compensation on the sine sea (host_emulator.platform.Platform,
72.1 mm/s, 10 ms hops, seed 3). Prints virtual seconds per wall second for each, and the ratio.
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
from tools.controller import PlatformController
t = time.perf_counter()
with contextlib.redirect_stdout(io.StringIO()):
    p = Platform(sea.SineSea(), lambda pub, now: PlatformController(pub, now, {}),
                 v_max_mm_s=72.1, hop_ms=10, seed=3)
    p.start()
    p.measure(%g)
print(p.ls.clock.now_us() / 1e6 / (time.perf_counter() - t))
"""


def speed(tree, seconds):
    out = subprocess.run([sys.executable, "-c", CODE % seconds], cwd=tree, check=True,
                         capture_output=True, text=True).stdout
    return float(out.split()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True, help="the other tree (e.g. a git worktree)")
    ap.add_argument("--seconds", type=float, default=5.0)
    args = ap.parse_args(argv)
    rows = []
    for _ in range(2):
        rows.append((speed(args.base, args.seconds), speed(ROOT, args.seconds)))
    base = max(r[0] for r in rows)
    new = max(r[1] for r in rows)
    print("lockstep platform, %g s of compensation: base %.1f× real time, this tree %.1f×, "
          "ratio %.2f (best of 2 each)" % (args.seconds, base, new, new / base))
    return 0


if __name__ == "__main__":
    sys.exit(main())
