"""Real-time practice where the OS allows it: SCHED_FIFO, memory lock, CPU affinity.

Each step is tried on its own; what failed is reported, never raised, so the loop runs
the same on a laptop, a shared VM and a PREEMPT_RT rig.
"""

import ctypes
import ctypes.util
import gc
import os

__all__ = ['EXECUTOR_BELOW', 'apply', 'executor', 'fifo', 'freeze_heap', 'time_shared']

# The controller's executor (the thread that spins it: parameter services, timers,
# /diagnostics) runs this far below its real-time loop. In real time every thread of the
# process runs SCHED_FIFO: a time-shared one preempted while it holds the GIL holds up the
# real-time thread until the scheduler comes back to it (priority inversion through the
# GIL). Measured on this project's 2-core VM, rig as processes at 1 kHz over
# udp_multicast, 15 s, when the plant's drive still answered from a thread of the plant
# node: with that node's executor time-shared the reply thread stalled 4-18 ms 18 times
# and the controller latched `drive silent`; with it SCHED_FIFO, twice 4-5 ms and no
# fault. (The drive now has a process of its own: runtime.drive_process.)
EXECUTOR_BELOW = 40

_MCL_CURRENT = 1
_MCL_FUTURE = 2


def fifo(priority):
    """SCHED_FIFO at `priority` for the calling thread; returns what it got, one line."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return f'SCHED_FIFO {priority}'
    except (OSError, AttributeError) as exc:
        return f'SCHED_FIFO refused ({exc.__class__.__name__})'


def time_shared():
    """Back to SCHED_OTHER for the calling thread; returns what it got, one line."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        return 'time-shared'
    except (OSError, AttributeError) as exc:
        return f'SCHED_OTHER refused ({exc.__class__.__name__})'


def freeze_heap():
    """Put the heap as it is now out of the collector's sight (`gc.collect`, then
    `gc.freeze`). A full collection scans every object alive with the GIL held, whichever
    thread triggers it: 16-44 ms measured in each node of the rig, long enough to latch
    `drive silent`; after the freeze only what was made since is scanned."""
    gc.collect()
    gc.freeze()


def executor(priority):
    """Ready the calling thread, a node's executor, for a real-time thread beside it:
    SCHED_FIFO at `priority` (see :data:`EXECUTOR_BELOW`), and :func:`freeze_heap`.

    :returns: what it got, one line
    """
    status = fifo(priority)
    freeze_heap()
    return f'{status}, heap frozen'


def apply(priority, cpu=-1):
    """Apply to the calling thread; returns a one-line report for diagnostics."""
    report = [fifo(priority)]
    try:
        libc = ctypes.CDLL(ctypes.util.find_library('c') or 'libc.so.6', use_errno=True)
        if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0:
            report.append('memory locked')
        else:
            report.append(f'mlockall refused (errno {ctypes.get_errno()})')
    except OSError:
        report.append('mlockall unavailable')
    if cpu >= 0:
        try:
            os.sched_setaffinity(0, {cpu})
            report.append(f'pinned to CPU {cpu}')
        except OSError as exc:
            report.append(f'affinity refused ({exc.strerror})')
    return ', '.join(report)
