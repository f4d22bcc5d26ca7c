"""Real-time practice where the OS allows it: SCHED_FIFO, memory lock, CPU affinity.

Each step is tried on its own; what failed is reported, never raised, so the loop runs
the same on a laptop, a shared VM and a PREEMPT_RT rig.
"""

import ctypes
import ctypes.util
import os

_MCL_CURRENT = 1
_MCL_FUTURE = 2


def fifo(priority):
    """SCHED_FIFO at `priority` for the calling thread; returns what it got, one line."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return f'SCHED_FIFO {priority}'
    except (OSError, AttributeError) as exc:
        return f'SCHED_FIFO refused ({exc.__class__.__name__})'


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
