"""The demo's console, quiet by default. `say` prints a line as "prefix | text". A board's
console lines pass `board_echo` when they tell a state change, an error, a boot or a fault.
The controller's status line (once a second: its status_s), state changes, errors and the
summary pass `Console`; the controller's "leg speed budget" line, logged on every change of
what the boards learned (several times a second while they learn), passes only when some
leg's budget has moved by more than BUDGET_STEP_MM_S since the last one shown, and then at
most every BUDGET_EVERY_S (a change held back is shown when it is due, with the next line, or
at the end: `flush`). verbose: every line."""

import re
import threading
import time

BUDGET_STEP_MM_S = 1.0  # a leg's budget, out or in, moved by more than this since last shown
BUDGET_EVERY_S = 5.0  # and not sooner than this after the last one shown
# tools/rig/controller/sequencer.py's log line: "... leg speed budget (out/in mm/s) 72.0/57.3 ..."
_BUDGET = re.compile(r"leg speed budget \(out/in mm/s\) ((?:[\d.]+/[\d.]+ ?)+)")


_print_lock = threading.Lock()
# Board console lines shown without --verbose: state changes, errors, boots, faults.
_INTERESTING = re.compile(
    r"->|error|fault|boots|reset|refused|lost|traceback|exception|"
    r"configured|timeout|halt|stop|watchdog|connected",
    re.IGNORECASE,
)


def say(prefix, text):
    with _print_lock:
        print("%-10s | %s" % (prefix, text), flush=True)


def board_echo(echo, node, verbose, errors):
    """echo(node, line) for a board's console: every line if verbose, else the interesting
    ones; the firmware's errors are also appended to `errors` as (node, line)."""

    def f(line):
        # the firmware's log lines are "<ms> <tag> <text>" (common/log.py): its errors carry
        # the tag "error" or "fatal"; a "link" line is the link retrying (a broker's hiccup)
        parts = line.split(None, 2)
        tag = parts[1] if len(parts) > 1 and parts[0].isdigit() else None
        if tag in ("error", "fatal") or "Traceback" in line:
            errors.append((node, line))
        if verbose or _INTERESTING.search(line):
            echo(node, line)

    return f


def budget_of(line):
    """The budget a controller log line reports, [(out, in)] mm/s per leg, or None."""
    m = _BUDGET.search(line)
    if not m:
        return None
    return [tuple(float(v) for v in pair.split("/")) for pair in m.group(1).split()]


class Console:
    """echo(prefix, line) for the demo's run, filtered; `say` is the underlying printer."""

    def __init__(self, say, verbose=False, now=time.monotonic):
        self.say = say
        self.verbose = verbose
        self.now = now
        self._shown = None  # the budget last shown: [(out, in)]
        self._shown_at = None
        self._held = None  # (prefix, line) of a change not shown yet

    def __call__(self, prefix, line):
        budget = None if self.verbose else budget_of(line)
        t = self.now()
        if budget is None:
            if self._held is not None and t - self._shown_at >= BUDGET_EVERY_S:
                self.flush()  # a change held back, due now (the status line comes each second)
            self.say(prefix, line)
            return
        if self._shown is None or (self._moved(budget) and t - self._shown_at >= BUDGET_EVERY_S):
            self._show(prefix, line, budget, t)
        elif self._moved(budget):
            self._held = (prefix, line)  # the newest change, shown when it is due
        else:
            self._held = None  # back within the step of what is shown

    def flush(self):
        """Show the budget change held back, if any (at the end of a run)."""
        if self._held is not None:
            prefix, line = self._held
            self._show(prefix, line, budget_of(line), self.now())

    def _moved(self, budget):
        if len(budget) != len(self._shown):
            return True
        return any(
            abs(a - b) > BUDGET_STEP_MM_S
            for new, old in zip(budget, self._shown)
            for a, b in zip(new, old)
        )

    def _show(self, prefix, line, budget, t):
        self.say(prefix, line)
        self._shown, self._shown_at, self._held = budget, t, None
