"""The benchmark page: runs the bench/ scripts and writes docs/BENCHMARKS.md, each script's
output verbatim with the command, the commit, the machine and the date it was measured on;
then the README's headline table, read from that page. No figure is typed by hand.

    .venv/bin/python bench/report.py               every bench, full (by hand: tens of minutes)
    .venv/bin/python bench/report.py --quick       every bench, short (CI: minutes)
    .venv/bin/python bench/report.py --only faults --only drift [--quick]   these sections only
    .venv/bin/python bench/report.py --readme      the README's table from the page, nothing run

A section not run keeps what the page holds. Each section is a block of the page between
`<!-- bench:NAME {...} -->` and `<!-- /bench:NAME -->`; the JSON in the opening marker is the
run's record (command, mode, commit, dirty, machine, date, wall time, exit code), which
tests/test_docs.py reads. Adding a bench is one entry in BENCHES: its script, its full and
quick arguments, a line on what it measures, and optionally the headline figures it gives.
"""

import argparse
import datetime
import json
import os
import pathlib
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
PAGE = ROOT / "docs" / "BENCHMARKS.md"
README = ROOT / "README.md"
PYTHON = ".venv/bin/python"
# bench/lockstep_speed.py compares this tree's emulator with another tree's: this one, the
# commit before the boards learned their actuators (the reference of issue 9's speed target).
REFERENCE_COMMIT = "32de307"
STILL_TARGET_MS = 500  # bench/faults.py's target: every leg still within 500 ms of a fault
SECTION = re.compile(
    r"<!-- bench:(?P<name>[\w-]+) (?P<meta>\{.*?\}) -->\n(?P<body>.*?)<!-- /bench:(?P=name) -->\n",
    re.S,
)
HEADLINE = re.compile(r"<!-- headline -->\n(?P<body>.*?)<!-- /headline -->\n", re.S)
# The bench scripts that are imported by others and are not benches of their own: none yet.
NOT_BENCHES = {"report"}
# What the figures depend on: a change here outside a commit makes a section "dirty".
MEASURED = (
    "firmware",
    "host_emulator",
    "tools",
    "bench",
    "tests",
    "requirements.txt",
    "requirements-dev.txt",
)
NOT_MEASURED = ":(exclude)bench/report.py"  # this script: it writes the page, measures nothing


class Bench:
    """One bench script: bench/<name>.py run with `full` or `quick` arguments. `about`: what
    it measures, one line for the page. `headline(output)`: [(figure, value)] for the
    README's table, read from the script's output (a figure not found reads "not found")."""

    def __init__(self, name, about, full=(), quick=(), headline=None, needs_base=False, notes=""):
        self.name = name
        self.about = about
        self.notes = notes  # how to read the output, without figures (they are the output's)
        self.full = list(full)
        self.quick = list(quick)
        self.headline = headline
        self.needs_base = needs_base  # --base DIR: a worktree of REFERENCE_COMMIT

    def argv(self, quick, base=None):
        args = list(self.quick if quick else self.full)
        if self.needs_base:
            args = ["--base", base or "BASE"] + args
        return ["bench/%s.py" % self.name] + args


def _find(pattern, text, group=1, flags=re.M):
    m = re.search(pattern, text, flags)
    return m.group(group) if m else None


def _compensation(out):
    ratios = {}  # (attitude source or "", sea) -> ratio
    for line in out.splitlines():
        cols = [c.strip() for c in line.split("|")]
        head = cols[0].split()
        if len(cols) < 5 or head[:2] != ["this", "project"]:
            continue
        att = head[2] if head[2] in ("chip", "own") else ""
        rest = head[3:] if att else head[2:]
        # "sine realistic 72.1 72.1 20": the defaults, the realistic spread at 72.1, 20 ms
        if rest[1:5] == ["realistic", "72.1", "72.1", "20"] and rest[5:] in ([], ["ms"]):
            ratios[(att, rest[0])] = cols[3]
    value = "; ".join(
        "%s%s / %s" % (att + ": " if att else "", ratios[(att, "sine")], ratios[(att, "irregular")])
        for att in ("own", "chip", "")
        if (att, "sine") in ratios and (att, "irregular") in ratios
    )
    rt = re.search(r"^ratio ([\d.-]+) .*latency p50 ([\d.]+) ms p99 ([\d.]+) ms", out, re.M)
    imu = re.search(r"IMU: (.*?), at ([\d.,-]+) m", out)
    rows = [
        (
            "compensation ratio, actuators spread around 72.1 mm/s, 20 ms end to end%s (sine / "
            "irregular sea; own: the controller's own estimate from the raw stream, chip: the "
            "chip's fusion)"
            % (", the IMU at %s m from the centre of rotation" % imu.group(2) if imu else ""),
            value or None,
        )
    ]
    if rt:
        rows.append(
            (
                "latency IMU sample → PWM update, real time over Mosquitto (p50 / p99)",
                "%s ms / %s ms" % (rt.group(2), rt.group(3)),
            )
        )
    return rows


HUNG_TARGET_MS = 1500  # the hung motor board's own legs: its watchdog (wdt_ms 1.2 s) + lag
TARGET_PROFILES = ("lab", "boat")  # issue 21: the targets hold on these; `bad` as measured


def _fault_rows(out):
    """{profile: [row cells]} of bench/faults.py's tables (each under a '# ... WiFi NAME' line)."""
    tables, profile = {}, None
    for line in out.splitlines():
        m = re.match(r"^# .*WiFi (\w+)", line)
        if m:
            profile = m.group(1)
        elif line.startswith("| "):
            cells = [c.strip() for c in line.split("|")[1:-1]]
            if cells and cells[0] != "fault" and not set(cells[0]) <= set("-"):
                tables.setdefault(profile, []).append(cells)
    return tables


def _late(cells):
    """'name N ms' if this row's legs were not still within their target, else None."""
    still = cells[3]
    if still.isdigit():
        return "%s %s ms" % (cells[0], still) if int(still) > STILL_TARGET_MS else None
    m = re.match(r"^(\d+) / (?:own )?(\d+)$", still)  # a hung board: the others / its own
    if m and (int(m.group(1)) > STILL_TARGET_MS or int(m.group(2)) > HUNG_TARGET_MS):
        return "%s %s ms" % (cells[0], still)
    return None


def _faults(out):
    tables = _fault_rows(out)
    rows = [r for rows in tables.values() for r in rows]
    if not rows:
        return [("fault campaign", None)]
    survived = sum(1 for r in rows if r[7] == "yes")
    out_of_range = sum(int(r[4]) for r in rows if r[4].isdigit())
    judged = [r for p in TARGET_PROFILES for r in tables.get(p, []) if r[3][:1].isdigit()]
    late = [x for x in map(_late, judged) if x]
    return [
        (
            "fault campaign: runs survived; legs past the soft range; legs still within %d ms "
            "(a hung board's own within %.1f s), WiFi %s"
            % (STILL_TARGET_MS, HUNG_TARGET_MS / 1000, " and ".join(TARGET_PROFILES)),
            "%d of %d; %d; %d of %d rows%s"
            % (
                survived,
                len(rows),
                out_of_range,
                len(judged) - len(late),
                len(judged),
                " (not: %s)" % ", ".join(late) if late else "",
            ),
        )
    ]


def _drift(out):
    segs = re.findall(  # minute | holds | ratio plat rms | max err |
        r"^\s*([\d.]+) \|\s+(\d+) \|\s+([\d.-]+)\s+[\d.]+° \|\s+([\d.]+) \|", out, re.M
    )
    if not segs:
        return [("drift", None)]
    ratios = [float(r) for _, _, r, _ in segs]
    wifi = re.search(r"WiFi (\w+)", out)
    aborted = any("! controller" in line for line in out.splitlines())
    return [
        (
            "%s min at sea%s: compensation ratio per segment; gaps held; aborted; "
            "largest |estimate − truth|"
            % (segs[-1][0], " (WiFi %s)" % wifi.group(1) if wifi else ""),
            "%.3f–%.3f; %d; %s; %.2f pulse"
            % (
                min(ratios),
                max(ratios),
                sum(int(h) for _, h, _, _ in segs),
                "yes" if aborted else "no",
                max(float(e) for *_, e in segs),
            ),
        )
    ]


def _heap(out):
    return [("heap bytes allocated per control tick (MicroPython VM)", _tick_bytes(out))]


def _tick_bytes(out):
    for line in out.splitlines():
        if "control_tick" in line or "control tick" in line:
            nums = re.findall(r"(?<![\w.])(\d+(?:\.\d+)?)(?![\w.])", line)
            if nums:
                return nums[0]
    return None


def _motor_step(out):
    settled = _find(r"^firmware defaults\s+72\.1\s+([\d.]+)", out)
    return [
        (
            "50-pulse step at 72.1 mm/s, firmware defaults: settled within a pulse",
            settled and settled + " s",
        )
    ]


def _lockstep(out):
    m = re.search(r"base ([\d.]+)×, this tree ([\d.]+)× .*ratio ([\d.]+)", out)
    return [
        (
            "lockstep emulator speed, this tree against %s (virtual s per CPU s)"
            % REFERENCE_COMMIT,
            "%s× against %s×" % (m.group(2), m.group(1)) if m else None,
        )
    ]


BENCHES = [
    Bench(
        "motor_step",
        "one motor board's 50-pulse step: this firmware against a thesis-like 10 Hz P loop; "
        "actuators that differ from board.json, learned",
        headline=_motor_step,
    ),
    Bench(
        "heap_per_tick",
        "heap bytes per call in the MicroPython VM (the control path allocates nothing)",
        headline=_heap,
    ),
    Bench(
        "imu_board",
        "the IMU board: heap bytes per sample in the VM, publication rate in lockstep",
    ),
    Bench(
        "compensation",
        "the whole platform: thesis-like against this project, seas, actuators, latencies",
        quick=["--quick", "--seconds", "5"],
        notes="Thesis-like: the boards' position loop at 10 Hz, P only, the controller without "
        "prediction and feed-forward. This project: the defaults. `ideal` actuators are as "
        "board.json says; `realistic` ones differ from it and from each other (a seeded "
        "spread around the nominal speed, retracting slower, their own lag, hall duty and "
        "phase); `dflt`: board.json without `v_max_mm_s` (the firmware starts from its default "
        "and learns). The 57.5 mm/s rows are the full-load speed, where the slowest leg "
        "retracts slower than the sea asks and the limiter's lift works.",
        headline=_compensation,
    ),
    Bench(
        "faults",
        "the fault campaign on the whole platform",
        quick=["--after", "1.5"],
        notes="Targets: every leg still within 500 ms of a fault that ends compensation, none past "
        "the soft range, no fault unreported. A controller crash and a motor board's side of "
        "a WiFi partition are noticed by the boards only at their set-point timeout "
        "(`link_timeout_ms`, SPEC §9.3), so their legs are still at that timeout + the "
        "ESCON's lag. A hung motor board (its loop stops with the last duty on its drives) is"
        " stopped only by its own watchdog (`wdt_ms`, 1.2 s): its own legs are judged against"
        " 1.5 s. The targets hold on the `lab` and `boat` WiFi profiles; the `bad` rows are "
        "printed as measured. A motor board reboot and a power loss look alike to the "
        "controller (the stream stops; the will comes 1 s later, or not for 15 s): both are "
        "caught by its heartbeat watch. The columns are explained in the script's docstring; "
        '"/stop": halted by the controller, "/link_timeout" or "/link_lost": halted by the '
        "board itself.",
        headline=_faults,
    ),
    Bench(
        "drift",
        "an hour of compensation: drift, edge faults, learned lags and speeds, a re-home",
        quick=["--minutes", "2", "--every", "1"],
        headline=_drift,
    ),
    Bench(
        "link_delay",
        "the IMU stream's delay to Mosquitto: stand-in and genuine umqtt.simple, "
        "TCP_NODELAY on and off",
        quick=["--seconds", "2", "--rounds", "1"],
    ),
    Bench(
        "recording",
        "the recorder's throughput, the control path with and without recording",
        quick=["--seconds", "3", "--pairs", "1", "--rounds", "1", "--burst", "2000"],
    ),
    Bench(
        "attitude",
        "the attitude the BNO055 model's own fusion gives against the truth, per sea, lever "
        "arm and chip seed",
        quick=["--quick"],
    ),
    Bench(
        "calibration",
        "the platform as built: ratio and static tilt of the plate and of the top IMU's "
        "frame as designed, as built, after calibrate platform, calibrate level, both, with "
        "the trim; recovered against drawn errors, and what cannot be told apart",
        full=["--seconds", "10"],
        quick=["--quick"],
    ),
    Bench(
        "blocking",
        "what a motor board's watchdog must outlast: the firmware's longest blocking calls "
        "(a connect attempt, writing learned.json), in the emulator",
    ),
    Bench(
        "update",
        "firmware updates over the broker: the time for one board and for all four, the bytes "
        "sent, the motor boards' worst loop period while they stage",
        quick=["--quick"],
    ),
    Bench(
        "lockstep_speed",
        "the lockstep emulator's speed, this tree against %s" % REFERENCE_COMMIT,
        quick=["--seconds", "1", "--rounds", "1"],
        headline=_lockstep,
        needs_base=True,
    ),
]


# --- the record of a run -----------------------------------------------------------------------


def _git(*args):
    return subprocess.run(
        ["git", *args], cwd=ROOT, capture_output=True, text=True, timeout=60
    ).stdout.strip()


def commit():
    """(short commit, dirty): dirty when a tracked file of the measured code differs from it
    (the figures are then the working tree's, not the commit's alone; documents do not
    count)."""
    return _git("rev-parse", "--short=7", "HEAD"), bool(
        _git("status", "--porcelain", "--untracked-files=no", "--", *MEASURED, NOT_MEASURED)
    )


def machine():
    cpu = "unknown CPU"
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return "%d × %s, %s, Python %s, load average %.1f at the start" % (
        os.cpu_count() or 0,
        cpu,
        platform.platform(terse=True),
        platform.python_version(),
        os.getloadavg()[0],
    )


def run(bench, quick, base=None):
    """Run one bench; the page's section for it (text)."""
    argv = bench.argv(quick, base)
    sha, dirty = commit()
    meta = {
        "command": " ".join([PYTHON] + bench.argv(quick)),
        "mode": "quick" if quick and bench.quick != bench.full else "full",
        "commit": sha,
        "dirty": dirty,
        "machine": machine(),
        "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
    }
    print("report: %s" % meta["command"], file=sys.stderr, flush=True)
    t0 = time.monotonic()
    proc = subprocess.run(
        [sys.executable, *argv], cwd=ROOT, capture_output=True, text=True, timeout=4 * 3600
    )
    meta["wall_s"] = round(time.monotonic() - t0)
    meta["exit"] = proc.returncode
    output = proc.stdout
    if proc.returncode:
        output += "\n[exit code %d]\n%s" % (proc.returncode, proc.stderr[-3000:])
    if base:
        output = output.replace(base, "BASE")
    output = output.replace(str(ROOT) + os.sep, "")  # paths as the repository's
    return format_section(bench, meta, output)


def format_section(bench, meta, output):
    lines = [
        "<!-- bench:%s %s -->" % (bench.name, json.dumps(meta, ensure_ascii=False)),
        "## %s" % bench.name,
        "",
        "%s (`bench/%s.py`)." % (bench.about[0].upper() + bench.about[1:], bench.name),
        "",
        *([bench.notes, ""] if bench.notes else []),
        "- command: `%s`%s" % (meta["command"], " (quick mode)" if meta["mode"] == "quick" else ""),
        "- commit: `%s`%s" % (meta["commit"], " with local changes" if meta["dirty"] else ""),
        "- machine: %s" % meta["machine"],
        "- date: %s, %d s of wall time" % (meta["date"], meta["wall_s"]),
        "",
        "```text",
        output.rstrip("\n"),
        "```",
        "<!-- /bench:%s -->" % bench.name,
        "",
    ]
    return "\n".join(lines)


# --- the page ----------------------------------------------------------------------------------


def parse(text):
    """{name: (meta, body)} of the page's sections."""
    return {m["name"]: (json.loads(m["meta"]), m["body"]) for m in SECTION.finditer(text)}


def output_of(body):
    """The bench's output in a section's body (what is inside the text fence)."""
    m = re.search(r"```text\n(.*?)```", body, re.S)
    return m.group(1) if m else ""


def headline_rows(sections):
    """[(figure, value, bench, commit, mode)] from the sections' outputs."""
    rows = []
    for bench in BENCHES:
        if bench.headline is None or bench.name not in sections:
            continue
        meta, body = sections[bench.name]
        for figure, value in bench.headline(output_of(body)):
            rows.append((figure, value or "not found", bench.name, meta["commit"], meta["mode"]))
    return rows


def _cell(text):
    return text.replace("|", "\\|")


def headline_table(rows):
    out = ["| figure | value | bench | commit |", "|---|---|---|---|"]
    for figure, value, name, sha, mode in rows:
        out.append(
            "| %s | %s | [%s](BENCHMARKS.md#%s)%s | `%s` |"
            % (_cell(figure), _cell(value), name, name, " (quick)" if mode == "quick" else "", sha)
        )
    return "\n".join(out) + "\n"


def write_page(sections):
    order = [b.name for b in BENCHES] + sorted(set(sections) - {b.name for b in BENCHES})
    body = "".join(sections[n] for n in order if n in sections)
    parsed = parse(body)
    modes = {}
    for name, (meta, _) in parsed.items():
        modes.setdefault(meta["mode"], []).append(name)
    measured = "; ".join(
        "%s: %s" % (mode, ", ".join(names)) for mode, names in sorted(modes.items())
    )
    text = (
        "# Benchmarks\n\n"
        "Generated by `bench/report.py` (do not edit: run it again). Each section is one "
        "script of `bench/`, its output as printed, with the command, the commit, the machine "
        "and the date it was measured on. The benches print figures and assert nothing (the "
        "tests assert behaviour); on a shared machine the real-time and wall-time figures "
        "carry its load, which each section names. A section marked *quick* ran the script's "
        "short mode (`bench/report.py --quick`); the full set is `bench/report.py` with no "
        "option, one section `bench/report.py --only NAME`. On this page, %s.\n\n"
        % measured
        + "## Headline figures\n\n"
        "The README's table is this one (`bench/report.py --readme` copies it).\n\n"
        "<!-- headline -->\n"
        + headline_table(headline_rows(parsed))
        + "<!-- /headline -->\n\n"
        + body
    )
    PAGE.write_text(text)
    return text


def readme_table(page_text):
    """The headline table as the README shows it: the page's, its links made relative to the
    repository's root."""
    m = HEADLINE.search(page_text)
    if not m:
        raise SystemExit("report: %s has no headline table" % PAGE.relative_to(ROOT))
    return m["body"].replace("](BENCHMARKS.md", "](docs/BENCHMARKS.md")


def fill_readme(page_text):
    text = README.read_text()
    start, end = "<!-- headline -->\n", "<!-- /headline -->\n"
    if start not in text or end not in text:
        print("report: README.md has no headline markers: left alone", file=sys.stderr)
        return
    head, rest = text.split(start, 1)
    _, tail = rest.split(end, 1)
    README.write_text(head + start + readme_table(page_text) + end + tail)


def _sections_of(text):
    return {m["name"]: m.group(0) for m in SECTION.finditer(text)}


def main(argv=None):
    ap = argparse.ArgumentParser(
        prog="bench/report.py",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--quick", action="store_true", help="each bench's short mode (CI)")
    ap.add_argument(
        "--only",
        action="append",
        choices=[b.name for b in BENCHES],
        help="run this bench only (repeatable); the page keeps the other sections",
    )
    ap.add_argument("--readme", action="store_true", help="only copy the headline table")
    ap.add_argument(
        "--base-commit",
        default=REFERENCE_COMMIT,
        help="the tree bench/lockstep_speed.py compares against",
    )
    args = ap.parse_args(argv)
    sections = _sections_of(PAGE.read_text()) if PAGE.exists() else {}
    if not args.readme:
        for bench in BENCHES:
            if args.only and bench.name not in args.only:
                continue
            base = None
            try:
                if bench.needs_base:
                    base = tempfile.mkdtemp(prefix="bench-base-")
                    os.rmdir(base)
                    _git("worktree", "add", "--detach", base, args.base_commit)
                sections[bench.name] = run(bench, args.quick, base)
            finally:
                if base:
                    _git("worktree", "remove", "--force", base)
                    shutil.rmtree(base, ignore_errors=True)
            write_page(sections)  # after each: a long run keeps what it has measured
    text = write_page(sections)
    fill_readme(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
