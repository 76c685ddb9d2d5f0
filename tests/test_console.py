"""The demo's quiet console (tools/dev/console.py): the controller's speed-budget line, logged on
every change of what the boards learned, shows only when a leg's budget moved by more than the
stated step, at most every few seconds; every other line passes; --verbose shows all."""

from tools.dev.console import BUDGET_EVERY_S, BUDGET_STEP_MM_S, Console, budget_of

LINE = "controller: leg speed budget (out/in mm/s) %s (6 of 6 legs learned)"


def budget_line(out, in_=57.0, legs=6):
    return LINE % " ".join("%.1f/%.1f" % (out, in_) for _ in range(legs))


class Clock:
    t = 0.0

    def __call__(self):
        return self.t


def console(verbose=False):
    shown, clock = [], Clock()
    return Console(lambda p, line: shown.append(line), verbose=verbose, now=clock), shown, clock


def test_the_budget_line_is_read_from_the_controllers_log():
    assert budget_of(budget_line(72.0, 57.3, legs=2)) == [(72.0, 57.3), (72.0, 57.3)]
    assert budget_of("controller | DRIVE 3.0s boat r +1.00") is None


def test_small_or_frequent_changes_of_the_budget_are_not_shown():
    c, shown, clock = console()
    c("controller", budget_line(72.0))
    for k in range(30):  # three times a second, moving by a tenth of the step each
        clock.t += 0.33
        c("controller", budget_line(72.0 + (k % 2) * BUDGET_STEP_MM_S / 10))
    assert shown == [budget_line(72.0)]
    clock.t += 0.1
    c("controller", budget_line(72.0 + 2 * BUDGET_STEP_MM_S))  # moved, but too soon? no: 10 s on
    assert shown[-1] == budget_line(72.0 + 2 * BUDGET_STEP_MM_S)


def test_a_change_held_back_is_shown_when_due_and_at_the_end():
    c, shown, clock = console()
    c("controller", budget_line(72.0))
    clock.t += 1.0
    big = budget_line(72.0 - 3 * BUDGET_STEP_MM_S)
    c("controller", big)  # moved, but 1 s after the last one shown
    assert shown == [budget_line(72.0)]
    clock.t += BUDGET_EVERY_S
    c("controller", "DRIVE status line")  # the next line once it is due brings it out
    assert shown[-2:] == [big, "DRIVE status line"]
    clock.t += 1.0
    last = budget_line(72.0)
    c("controller", last)
    c.flush()
    assert shown[-1] == last


def test_every_other_line_passes_and_verbose_shows_everything():
    c, shown, clock = console()
    for line in ("motor1 | 1200 state IDLE -> DRIVE", "controller -> DRIVE", "ERROR: x"):
        c("x", line)
    assert len(shown) == 3
    v, shown, clock = console(verbose=True)
    for _ in range(5):
        v("controller", budget_line(72.0))
    assert len(shown) == 5
