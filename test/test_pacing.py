"""runtime/pacing.py: deadlines, missed deadlines and overruns, on an injected clock."""

from tsic_ros.runtime.pacing import Pacer, SteppedClock

PERIOD_S = 1e-3


def _run(costs_periods):
    """Run one cycle per cost (in periods); the (k, overran) of each, and the pacer."""
    clock = SteppedClock(5.0)
    pacer = Pacer(PERIOD_S, clock.wait_until, clock)
    pacer.start()
    seen = []
    for cost in costs_periods:
        k, _ = pacer.wait_next()
        clock.now_s += cost * PERIOD_S
        seen.append((k, pacer.end_cycle()))
    return seen, pacer


def test_cycles_within_their_period_keep_every_deadline():
    seen, pacer = _run([0.5] * 10)
    assert seen == [(k, False) for k in range(10)]
    assert (pacer.overruns, pacer.overrun_streak, pacer.missed, pacer.skipped) == (0, 0, 0, 0)


def test_work_longer_than_the_period_overruns_every_cycle_though_few_deadlines_are_missed():
    seen, pacer = _run([1.2] * 50)
    assert all(overran for _, overran in seen)
    assert pacer.overruns == pacer.overrun_streak == pacer.longest_overrun_streak == 50
    assert 8 <= pacer.missed <= 12  # the skip rule sees one cycle in five


def test_one_stall_is_one_overrun_and_the_streak_ends_after_it():
    seen, pacer = _run([0.2] * 5 + [40.5] + [0.2] * 5)
    assert [overran for _, overran in seen] == [False] * 5 + [True] + [False] * 5
    assert seen[6][0] == 45  # the 39 periods lost are skipped, not run back to back
    assert (pacer.overruns, pacer.overrun_streak, pacer.longest_overrun_streak) == (1, 0, 1)
    assert pacer.missed == 1


def test_the_streak_counts_overruns_in_a_row_and_the_longest_is_kept():
    seen, pacer = _run([2.5] * 3 + [0.05] * 3 + [2.5] * 6 + [0.05] * 3)
    assert pacer.longest_overrun_streak in (6, 7)  # a cheap cycle right after may overrun
    assert pacer.overrun_streak == 0
    assert [overran for _, overran in seen][:3] == [True] * 3
    assert not seen[-1][1]


def test_start_restarts_the_deadlines_and_the_streak_not_the_counts():
    clock = SteppedClock(5.0)
    pacer = Pacer(PERIOD_S, clock.wait_until, clock)
    pacer.start()
    pacer.wait_next()
    clock.now_s += 3 * PERIOD_S
    assert pacer.end_cycle() and pacer.overrun_streak == 1
    pacer.start()
    assert pacer.next_index == 0 and pacer.overrun_streak == 0 and pacer.overruns == 1
    assert pacer.started_s == clock.now_s
