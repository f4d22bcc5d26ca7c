"""Absolute deadlines at a fixed period: wait, measure the lateness, skip lost cycles.

The timing rule of the controller's loop lives here once; the loop and the benchmark's
bare floor loop both wait through a :class:`Pacer`, so they are late for the same reasons.

Two measures of lateness: a *missed* deadline is a cycle that starts more than a period
late (the periods lost are skipped); an *overrun* is a cycle whose work ends after the
next deadline (:meth:`Pacer.end_cycle`). A loop whose every cycle takes 1.2 periods misses
a deadline only every fifth cycle but overruns in each: the overrun streak is what shows
that it cannot keep its rate, while one stall, however long, is one overrun.
"""

import time

__all__ = ['SPIN_MARGIN_S', 'Pacer', 'SteppedClock', 'wait_until']

# Sleep until this much before a deadline, then spin: time.sleep overshoots by 60–90 µs
# on these machines (SPEC §9).
SPIN_MARGIN_S = 300e-6


def wait_until(deadline_s):
    """Return at `deadline_s` (time.monotonic, s): sleep to SPIN_MARGIN_S before, then spin."""
    remaining = deadline_s - time.monotonic()
    if remaining > SPIN_MARGIN_S:
        time.sleep(remaining - SPIN_MARGIN_S)
    while time.monotonic() < deadline_s:
        pass


class Pacer:
    """Deadlines `start + k·period`; :meth:`wait_next` returns the cycle to run now.

    A cycle that starts more than one period late skips the cycles already lost rather
    than running them back to back (a late loop must not race to catch up).

    :param period_s: the period, s
    :param waiter: callable(deadline_s) that returns at the deadline (default
        :func:`wait_until`; a test or a simulation may inject its own)
    :param clock: callable() → s, the clock of the deadlines (default time.monotonic, the
        clock of :func:`wait_until`; inject it with a waiter of the same clock)
    """

    def __init__(self, period_s, waiter=wait_until, clock=time.monotonic):
        self.period_s = period_s
        self._waiter = waiter
        self._clock = clock
        self._start = None
        self._k = 0
        self.missed = 0
        """Cycles that started more than one period late."""
        self.skipped = 0
        """Periods skipped because of them."""
        self.overruns = 0
        """Cycles that ended after the next deadline (see :meth:`end_cycle`)."""
        self.overrun_streak = 0
        """Overruns in a row, up to the last cycle ended (0: it kept its deadline)."""
        self.longest_overrun_streak = 0

    def start(self, now_s=None):
        """Deadline 0 is `now_s` (default: now); counting restarts (the counters do not)."""
        self._start = self._clock() if now_s is None else now_s
        self._k = 0
        self.overrun_streak = 0

    @property
    def started_s(self):
        """time.monotonic of deadline 0 (None before :meth:`start`)."""
        return self._start

    @property
    def next_index(self):
        """The index of the next deadline :meth:`wait_next` waits for."""
        return self._k

    def wait_next(self):
        """Wait for the next deadline.

        :returns: (k, lateness_s): the index of the cycle to run now and how late it starts
        """
        period = self.period_s
        deadline = self._start + self._k * period
        self._waiter(deadline)
        late = self._clock() - deadline
        if late > period:
            skip = int(late // period)
            self.missed += 1
            self.skipped += skip
            self._k += skip
        k = self._k
        self._k = k + 1
        return k, late

    def end_cycle(self):
        """Say that the cycle :meth:`wait_next` returned has done its work.

        :returns: True if it overran: now is past the next deadline. Counted in
            `overruns`; `overrun_streak` counts them in a row, 0 again after a cycle
            that kept its deadline.
        """
        if self._clock() > self._start + self._k * self.period_s:
            self.overruns += 1
            streak = self.overrun_streak = self.overrun_streak + 1
            if streak > self.longest_overrun_streak:
                self.longest_overrun_streak = streak
            return True
        self.overrun_streak = 0
        return False


class SteppedClock:
    """A clock of simulated time for a :class:`Pacer` (and the loop) without real time:
    its waiter jumps to each deadline, and the caller adds each cycle's cost to `now_s`.

    ``clock = SteppedClock(); Pacer(period_s, clock.wait_until, clock)``

    :param now_s: the time it starts at, s
    """

    def __init__(self, now_s=0.0):
        self.now_s = now_s

    def __call__(self):
        return self.now_s

    def wait_until(self, deadline_s):
        """The waiter: time goes to `deadline_s` at once (never back)."""
        self.now_s = max(self.now_s, deadline_s)
