"""The integer PID against eq. 4.1 worked out by hand: y = Kp·e + Ki·Ta·Σe + (Kd/Ta)·Δe."""

import pytest
from hypothesis import given, settings, strategies as st

from host_emulator import runtime

with runtime.installed():  # the firmware needs the emulated `micropython` at import
    from common.pid import PID


def test_p_only():
    pid = PID(y_max=1000, ta_ms=10, p=2.5)
    assert [pid.update(e) for e in (0, 4, -4, 100)] == [0, 10, -10, 250]


def test_integral_accumulates_ki_ta_per_step():
    # Ki = 50 /s, Ta = 10 ms: Ki·Ta = 0.5 per step; e = 4 -> +2 per step
    pid = PID(y_max=1000, ta_ms=10, i=50.0, i_clamp=1000)
    assert [pid.update(4) for _ in range(4)] == [2, 4, 6, 8]


def test_integral_clamped_by_i_clamp_with_antiwindup():
    pid = PID(y_max=1000, ta_ms=10, i=50.0, i_clamp=5)
    assert [pid.update(4) for _ in range(5)] == [2, 4, 5, 5, 5]
    # it unwinds at once: the clamp is on the stored integral, not only on the output
    assert pid.update(-4) == 3


def test_without_antiwindup_the_integral_is_bounded_by_the_output_range_only():
    pid = PID(y_max=100, ta_ms=10, i=50.0, i_clamp=5, antiwindup=False)
    for _ in range(500):
        pid.update(4)
    assert pid.y == 100
    assert pid.integral() == pytest.approx(100, abs=0.01)


def test_derivative_on_error_change():
    # Kd = 0.02 s, Ta = 10 ms: Kd/Ta = 2 per unit change of e
    pid = PID(y_max=1000, ta_ms=10, d=0.02)
    assert [pid.update(e) for e in (0, 5, 5, 2)] == [0, 10, 0, -6]


def test_full_equation_by_hand():
    # Kp 3, Ki 20 /s, Kd 0.05 s, Ta 10 ms: y = 3e + 0.2Σe + 5Δe
    pid = PID(y_max=10000, ta_ms=10, p=3.0, i=20.0, d=0.05, i_clamp=10000)
    errors = [10, 20, 20, -5]
    expected = []
    s = prev = 0
    for e in errors:
        s += e
        expected.append(round(3 * e + 0.2 * s + 5 * (e - prev)))
        prev = e
    assert [pid.update(e) for e in errors] == expected == [82, 116, 70, -131]


def test_output_clamp_and_dead_band():
    pid = PID(y_max=50, ta_ms=10, p=10.0, dead_band=2)
    assert [pid.update(e) for e in (2, -2, 3, 100, -100)] == [0, 0, 30, 50, -50]


def test_reset_forgets_integral_and_last_error():
    pid = PID(y_max=1000, ta_ms=10, i=50.0, d=0.02, i_clamp=100)
    pid.update(10)
    pid.reset()
    assert pid.update(0) == 0


@settings(max_examples=200, deadline=None)
@given(
    p=st.floats(0, 50),
    i=st.floats(0, 200),
    d=st.floats(0, 1) | st.just(0.0),
    errors=st.lists(st.integers(-400000, 400000), min_size=1, max_size=30),
)
def test_stays_small_int_and_close_to_the_float_equation(p, i, d, errors):
    y_max = 1120
    pid = PID(y_max=y_max, ta_ms=10, p=p, i=i, d=d, i_clamp=y_max)
    i_term = prev = 0.0
    abs_sum = 0
    for e in errors:
        y = pid.update(e)
        assert isinstance(y, int) and -y_max <= y <= y_max
        # no intermediate ever leaves the 31-bit small-int range of a 32-bit port
        assert abs(pid._acc) < 2**30
        i_term = max(-y_max, min(y_max, i_term + i * 0.01 * e))
        exact = max(-y_max, min(y_max, p * e + i_term + d / 0.01 * (e - prev)))
        abs_sum += abs(e)
        # each gain is quantised to 2**-q of the output unit (q = 27 - bits(y_max) = 16 here)
        tol = 1 + (abs(e) + abs_sum + abs(e - prev)) / 2**16
        # P and D inputs are clamped where their terms pass 2**28 / 2**q = 4096 output units
        clamped = abs(p * e) > 4096 or abs(d / 0.01 * (e - prev)) > 4096
        prev = e
        if not clamped:
            assert abs(y - exact) <= tol
