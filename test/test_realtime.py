"""Real-time practice (runtime.realtime): each step reports what it got, none raises."""

import gc
import os
import threading

from tsic_ros.runtime import realtime


def in_a_thread(body):
    """Run `body` in a thread of its own (scheduling is per thread: pytest's stays as it
    is) and return what it returned."""
    out = []
    thread = threading.Thread(target=lambda: out.append(body()))
    thread.start()
    thread.join()
    return out[0]


def test_executor_readies_the_thread_and_freezes_the_heap_and_time_shared_undoes_it():
    def body():
        status = realtime.executor(10)
        during = os.sched_getscheduler(0), gc.get_freeze_count()
        back = realtime.time_shared()
        return status, during, back, os.sched_getscheduler(0)

    try:
        status, (policy, frozen), back, policy_after = in_a_thread(body)
    finally:
        gc.unfreeze()
    assert status.endswith(', heap frozen')
    assert frozen > 0
    if status.startswith('SCHED_FIFO 10'):
        assert policy == os.SCHED_FIFO
    else:  # where the OS refuses it, it says so and the thread runs on as it was
        assert status.startswith('SCHED_FIFO refused (') and policy == os.SCHED_OTHER
    assert back == 'time-shared' and policy_after == os.SCHED_OTHER

