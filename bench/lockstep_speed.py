"""How fast the whole-platform lockstep emulator runs, this tree against another, side by side
(figures printed, not asserted).

    .venv/bin/python bench/lockstep_speed.py [--base DIR] [--seconds 5]

Each tree runs the same scenario in its own process, both at the same time, `--rounds`
times: boot, home, park, drive, `--seconds` of compensation on the sine sea
(host_emulator.platform.Platform, board.json 72.1 mm/s, 10 ms hops, seed 3; each tree's own
default actuators). Prints virtual seconds per CPU second of the process (the machine is
shared: wall time would measure the neighbours) for each, the best of the rounds, and the
ratio.

`--instructions`: instead, each tree once under valgrind's callgrind (about 50× slower), the
instructions it executes per virtual second (the run's count less that of a run that stops
after the imports; PYTHONHASHSEED=0). Unlike CPU time on a shared machine, the figure
repeats exactly from run to run.
"""

import argparse
import os
import pathlib
import re
import subprocess
import sys
import tempfile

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
if %g < 0:
    sys.exit(0)  # --instructions: the imports' count
with contextlib.redirect_stdout(io.StringIO()):
    p = Platform(sea.SineSea(), lambda pub, now: PlatformController(pub, now, {}),
                 v_max_mm_s=72.1, hop_ms=10, seed=3)
    p.start()
    p.measure(%g)
print("virtual", repr(p.ls.clock.now_us() / 1e6))
print(p.ls.clock.now_us() / 1e6 / (time.process_time() - t))
"""


def start(tree, seconds):
    return subprocess.Popen(
        [sys.executable, "-c", CODE % (seconds, seconds)],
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


def start_callgrind(tree, seconds, out_file):
    return subprocess.Popen(
        [
            "valgrind",
            "--tool=callgrind",
            "--callgrind-out-file=" + out_file,
            sys.executable,
            "-c",
            CODE % (seconds, seconds),
        ],
        cwd=tree,
        env=dict(os.environ, PYTHONHASHSEED="0"),
        text=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )


def counted(proc):
    """(instructions, stdout) of a finished callgrind run."""
    out, err = proc.communicate()
    if proc.returncode:
        raise RuntimeError(err)
    return int(re.search(r"Collected : (\d+)", err).group(1)), out


def main_instructions(args):
    """Both trees at once: per tree a run that stops after the imports and the whole run;
    the difference over the run's virtual seconds."""
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        procs = [
            (
                start_callgrind(tree, -1.0, os.path.join(tmp, "%d-imports.out" % k)),
                start_callgrind(tree, args.seconds, os.path.join(tmp, "%d-run.out" % k)),
            )
            for k, tree in enumerate((args.base, str(ROOT)))
        ]
        for imports, run in procs:
            n0, _ = counted(imports)
            n1, out = counted(run)
            virtual_s = float(re.search(r"virtual ([0-9.e+-]+)", out).group(1))
            rows.append((n1 - n0) / virtual_s)
    print(
        "# .venv/bin/python bench/lockstep_speed.py --base %s --seconds %g --instructions"
        % (args.base, args.seconds)
    )
    print(
        "lockstep platform, whole run with %g s of compensation, instructions per virtual "
        "second (callgrind): base %.1f M, this tree %.1f M: ratio %.3f"
        % (args.seconds, rows[0] / 1e6, rows[1] / 1e6, rows[0] / rows[1])
    )
    return 0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True, help="the other tree (e.g. a git worktree)")
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument(
        "--instructions", action="store_true", help="count instructions under callgrind instead"
    )
    args = ap.parse_args(argv)
    if args.instructions:
        return main_instructions(args)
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
