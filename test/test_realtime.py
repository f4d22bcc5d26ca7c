"""Real-time practice (runtime.realtime): each step reports what it got, none raises."""

import gc
import os
import struct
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



def read_latency_us(path=realtime.CPU_LATENCY_DEVICE):
    """The CPU latency the kernel holds now, µs (what a read of the device gives)."""
    with open(path, 'rb') as f:
        return struct.unpack('=i', f.read(4))[0]


def opened(path):
    """How many of this process's descriptors have `path` open."""
    fds = '/proc/self/fd'
    return sum(os.path.realpath(os.path.join(fds, fd)) == str(path) for fd in os.listdir(fds))


def test_a_cpu_latency_request_writes_its_latency_and_holds_the_file_until_closed(tmp_path):
    device = tmp_path / 'cpu_dma_latency'
    device.write_bytes(b'')
    request = realtime.CpuLatencyRequest(25, path=str(device))
    assert request.held and request.status == 'CPU wake-up latency held at 25 us'
    assert read_latency_us(device) == 25
    assert opened(device) == 1  # the kernel holds a request while its file is open
    request.close()
    request.close()  # idempotent
    assert not request.held and opened(device) == 0


def test_a_cpu_latency_request_that_cannot_open_the_device_says_so_and_holds_nothing(
        tmp_path):
    missing = tmp_path / 'no_such_device'
    with realtime.CpuLatencyRequest(0, path=str(missing)) as request:
        assert not request.held
        assert request.status.startswith('CPU latency request refused (')
        assert str(missing) in request.status
    assert not missing.exists()


def test_the_loop_threads_settings_hold_the_kernels_cpu_latency_while_the_block_runs():
    default = read_latency_us()

    def body():
        with realtime.loop_thread(10, cpu_latency_us=0) as status:
            during = read_latency_us()
        return status, during, os.sched_getscheduler(0)

    status, during, policy = in_a_thread(body)
    assert status.startswith(('SCHED_FIFO 10, ', 'SCHED_FIFO refused ('))
    if status.endswith('CPU wake-up latency held at 0 us'):
        assert during == 0
    else:  # where the OS refuses it (not root), it says so and nothing changed
        assert 'CPU latency request refused (' in status and during == default
    assert read_latency_us() == default  # dropped at the end of the block
    if status.startswith('SCHED_FIFO 10'):
        assert policy == os.SCHED_FIFO


def test_without_a_cpu_latency_the_loop_threads_settings_request_none():
    default = read_latency_us()

    def body():
        with realtime.loop_thread(10, cpu_latency_us=-1) as status:
            return status, read_latency_us()

    status, during = in_a_thread(body)
    assert 'CPU' not in status and during == default
    with realtime.cpu_latency(-1) as nothing:
        assert nothing is None and read_latency_us() == default
