"""The control loop's schedule (robot_agent.control_loop.next_tick): a pure function of the grid."""

from hypothesis import given
from hypothesis import strategies as st

from robot_agent.control_loop import next_tick

P = 0.02


def test_on_time_and_slightly_late_ticks_skip_nothing():
    assert next_tick(0, 0.3 * P, 0.0, P) == (1, 0)
    assert next_tick(0, 1.5 * P, 0.0, P) == (1, 0)  # overran: the next runs at once, late
    assert next_tick(4, 5.99 * P, 0.0, P) == (5, 0)


def test_more_than_a_period_behind_skips_the_missed_deadlines():
    assert next_tick(0, 2.5 * P, 0.0, P) == (2, 1)
    assert next_tick(10, 100.0 + 15.2 * P, 100.0, P) == (15, 4)  # the next deadline 0.2 P past


@given(k=st.integers(0, 10**6), late=st.floats(0.0, 50.0), start=st.floats(0.0, 1e5),
       period=st.floats(1e-3, 0.1))
def test_never_more_than_a_period_behind_and_skips_only_what_it_must(k, late, start, period):
    t1 = start + (k + late) * period  # tick k ended `late` periods after its own deadline
    k2, skipped = next_tick(k, t1, start, period)
    eps = 1e-12 * (abs(t1) + 1.0) + 1e-6 * period  # float rounding of the clock values
    assert k2 == k + 1 + skipped and skipped >= 0
    assert t1 - (start + k2 * period) < period + eps  # the next deadline is at most a period past
    if t1 < start + (k + 2) * period - eps:
        assert skipped == 0  # a tick that overran by less than a period costs no deadline
