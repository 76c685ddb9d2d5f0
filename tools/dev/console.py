"""The demo's console, quiet by default: the controller's status line (once a second: its
status_s), state changes, errors and the summary pass; the controller's "leg speed budget" line,
logged on every change of what the boards learned (several times a second while they learn),
passes only when some leg's budget has moved by more than BUDGET_STEP_MM_S since the last one
shown, and then at most every BUDGET_EVERY_S (a change held back is shown when it is due, with
the next line, or at the end: `flush`). verbose: every line."""

import re
import time

BUDGET_STEP_MM_S = 1.0  # a leg's budget, out or in, moved by more than this since last shown
BUDGET_EVERY_S = 5.0  # and not sooner than this after the last one shown
# tools/rig/controller/sequencer.py's log line: "... leg speed budget (out/in mm/s) 72.0/57.3 ..."
_BUDGET = re.compile(r"leg speed budget \(out/in mm/s\) ((?:[\d.]+/[\d.]+ ?)+)")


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
