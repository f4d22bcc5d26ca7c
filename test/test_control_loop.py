"""runtime/control_loop.py: the loop's lateness figures without a sort (LatenessWindow),
and the real-time settings a timer loop holds while it runs."""

import ctypes
import os
import struct
import threading

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tsic_ros.runtime import realtime
from tsic_ros.runtime.control_loop import LatenessWindow, LoopStats
from tsic_ros.runtime.pacing import SteppedClock
from tsic_ros.tools.loop_rig import LoopRig

LATENESS_S = st.floats(min_value=-1e-3, max_value=0.05, allow_nan=False)


def sorted_figures(window, top_bin_us):
    """What LoopStats gave by sorting the window: (p50, p99, max) µs, binned as the
    window bins (whole µs, 0..top_bin_us)."""
    late = sorted(window)

    def pct(q):
        value = late[min(len(late) - 1, int(q * len(late)))]
        return float(min(top_bin_us, max(0, int(value * 1e6))))

    return pct(0.5), pct(0.99), late[-1] * 1e6


@settings(max_examples=200, deadline=None)
@given(st.lists(LATENESS_S, min_size=1, max_size=300), st.integers(1, 64))
def test_the_figures_are_those_of_the_sorted_window(values, window):
    late = LatenessWindow(window=window, top_bin_us=20_000)
    for k, value in enumerate(values):
        late.add(value)
        kept = values[max(0, k + 1 - window):k + 1]
        p50, p99, peak = sorted_figures(kept, 20_000)
        assert len(late) == len(kept)
        assert late.percentile_us(0.5) == p50
        assert late.percentile_us(0.99) == p99
        assert late.max_us() == peak


def test_an_empty_window_reports_zero():
    late = LatenessWindow()
    assert (late.percentile_us(0.5), late.percentile_us(0.99), late.max_us()) == (0, 0, 0)


def test_lateness_beyond_the_bins_is_in_the_last_and_the_maximum_exact():
    late = LatenessWindow(window=4, top_bin_us=100)
    for value in (1e-5, 2e-5, 0.5):
        late.add(value)
    assert late.percentile_us(0.99) == 100.0
    assert late.max_us() == 0.5e6


def test_the_loop_stats_summary_takes_its_lateness_from_the_window():
    stats = LoopStats(window=8)
    for us in (10.5, 20.5, 30.5, 40.5):
        stats.lateness.add(us * 1e-6)
    summary = stats.summary(1e-3)
    assert summary['lateness_p50_us'] == 30.0  # index 2 of 4, down to its µs
    assert summary['lateness_max_us'] == pytest.approx(40.5)


def _cpu_latency_us():
    with open(realtime.CPU_LATENCY_DEVICE, 'rb') as f:
        return struct.unpack('=i', f.read(4))[0]


@pytest.mark.parametrize('latency_us', [0, -1])
def test_a_real_time_timer_loop_holds_its_cpu_latency_while_it_runs_and_drops_it(latency_us):
    default = _cpu_latency_us()
    clock = SteppedClock(100.0)
    seen = []

    def waiter(deadline_s):  # each cycle's wait: what the kernel holds meanwhile
        seen.append(_cpu_latency_us())
        clock.wait_until(deadline_s)

    rig = LoopRig(loop={'mode': 'timer', 'boot_cycles': 0, 'cpu_latency_us': latency_us},
                  clock=clock, waiter=waiter)
    try:
        # A thread of its own: SCHED_FIFO is per thread, and pytest's stays as it is.
        thread = threading.Thread(target=rig.loop.run, args=(5,))
        thread.start()
        thread.join()
        status = rig.loop.realtime_status
    finally:
        rig.close()
        # The loop locked this process's memory (mlockall): not for the rest of pytest.
        ctypes.CDLL(None).munlockall()
    assert len(seen) == 5 and rig.loop.stats.cycles == 5
    assert status.startswith(('SCHED_FIFO 80, ', 'SCHED_FIFO refused ('))
    if latency_us < 0:
        assert 'CPU' not in status and seen == [default] * 5
    elif status.endswith('CPU wake-up latency held at 0 us'):
        assert seen == [0] * 5
    else:  # where the OS refuses it (not root), the loop says so and runs on
        assert 'CPU latency request refused (' in status and seen == [default] * 5
    assert _cpu_latency_us() == default
    assert os.sched_getscheduler(0) == os.SCHED_OTHER
