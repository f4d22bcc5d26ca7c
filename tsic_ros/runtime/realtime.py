"""Real-time practice where the OS allows it: SCHED_FIFO, memory lock, CPU affinity, and
the CPUs' wake-up latency held low (:class:`CpuLatencyRequest`).

Each step is tried on its own; what failed is reported, never raised, so the loop runs
the same on a laptop, a shared VM and a PREEMPT_RT rig.
"""

import contextlib
import ctypes
import ctypes.util
import gc
import os
import struct

__all__ = ['CPU_LATENCY_DEVICE', 'EXECUTOR_BELOW', 'CpuLatencyRequest', 'apply', 'cpu_latency',
           'executor', 'fifo', 'freeze_heap', 'loop_thread', 'time_shared']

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

# The kernel's PM QoS request for every CPU (Documentation/power/pm_qos_interface.rst):
# a 32-bit wake-up latency in µs, held while the file is open.
CPU_LATENCY_DEVICE = '/dev/cpu_dma_latency'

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


class CpuLatencyRequest:
    """Hold every CPU's wake-up from idle within `latency_us` µs while open, as cyclictest
    does: the kernel's PM QoS request (:data:`CPU_LATENCY_DEVICE`), dropped when the file
    is closed (:meth:`close`, idempotent; also at the process's exit).

    With 0 an idle CPU polls instead of halting. In a VM a halted virtual CPU is woken by
    the hypervisor, which is slow: measured on this project's 2-core KVM guest (cpuidle
    `haltpoll`), 3 000 SCHED_FIFO sleeps of 0.7 ms woke late by p50 59 → 38 µs and p99
    181 → 78 µs with the request, and the bare udp_multicast echo's round trip went from
    p50 240-255 µs to 112-167 µs (p99 375-709 → 226-242 µs). The cost: an idle CPU keeps
    running (power; on a shared host, a core of the host per CPU).

    Opening never raises: :attr:`status` says what it got, one line.

    :param latency_us: the latency to hold, µs (≥ 0)
    :param path: the PM QoS device (a test may point it elsewhere)
    """

    def __init__(self, latency_us=0, path=CPU_LATENCY_DEVICE):
        self.latency_us = int(latency_us)
        self._fd = None
        try:
            fd = os.open(path, os.O_WRONLY)
        except OSError as exc:
            self.status = f'CPU latency request refused ({exc.strerror}: {path})'
            return
        try:
            os.write(fd, struct.pack('=i', self.latency_us))
        except OSError as exc:
            os.close(fd)
            self.status = f'CPU latency request refused ({exc.strerror}: {path})'
            return
        self._fd = fd
        self.status = f'CPU wake-up latency held at {self.latency_us} us'

    @property
    def held(self):
        """True while the request is in force."""
        return self._fd is not None

    def close(self):
        """Drop the request (nothing happens a second time)."""
        fd, self._fd = self._fd, None
        if fd is not None:
            os.close(fd)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def cpu_latency(latency_us):
    """A :class:`CpuLatencyRequest` for `latency_us` ≥ 0; for a negative one a context
    that requests nothing (it yields None)."""
    return CpuLatencyRequest(latency_us) if latency_us >= 0 else contextlib.nullcontext()


@contextlib.contextmanager
def loop_thread(priority, cpu=-1, cpu_latency_us=-1):
    """A real-time loop's settings for the block: :func:`apply` to the calling thread and
    :func:`cpu_latency` (`cpu_latency_us`) held until the block ends.

    :yields: the one-line report of both
    """
    status = apply(priority, cpu)
    with cpu_latency(cpu_latency_us) as latency:
        yield status if latency is None else f'{status}, {latency.status}'
