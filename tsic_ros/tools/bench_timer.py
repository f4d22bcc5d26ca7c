"""Timer-mode figures of `tsic-bench`: the control loop's lateness beside a bare loop's.

These VMs stall (SPEC §9), so a loop's lateness means something only next to a bare loop's
measured alternately in the same run: blocks of `block_s` run A (floor) B (real) A B … in
one thread, after a warm-up of each.

Both wait through one :class:`~tsic_ros.runtime.pacing.Pacer` (the loop's own timing
rule: sleep to `SPIN_MARGIN_S` before the deadline, spin, skip lost cycles):

- *floor*: the bare Pacer, nothing else;
- *real*: the Pacer, then `ControlLoop.run_cycle` — SYNC, replies, the real
  `JointController` step, the torque command, and the controller's four messages
  published by the controller node's own :class:`~tsic_ros.nodes.sample_publisher.
  SamplePublisher` (its topics and QoS) on a node of the bench. The virtual drive
  (`VirtualDrive` on a `virtual` bus) answers in the same thread, right after each SYNC
  and each command, so its plant step (one period, 10 sub-steps) is inside the cycle and
  no second Python thread competes for the GIL.

Both run in one thread with the control loop's real-time settings (`realtime.apply`:
SCHED_FIFO, mlockall, where the OS allows), as the node's loop thread does.
"""

import os
import threading
import time
from array import array

from tsic_ros.tools.bench_core import ServedLoop, percentile

METHOD = ('runtime.pacing.Pacer (the loop\'s deadline, lateness and skip rule) driving '
          'ControlLoop.run_cycle; drive served in the same thread')


class TimerRig(ServedLoop):
    """A timer-mode :class:`~tsic_ros.tools.bench_core.ServedLoop` at `rate_hz`,
    publishing through `samples` (a :class:`~tsic_ros.nodes.sample_publisher.
    SamplePublisher`) and counting what it published."""

    def __init__(self, rate_hz, samples):
        self.published = 0

        def count_and_publish(sample):
            samples.publish(sample)
            self.published += 1

        super().__init__(1.0 / float(rate_hz), 'timer', count_and_publish)
        samples.ratio = self.loop.controller.params.n
        self.k_total = 0


class _Record:
    def __init__(self):
        self.lateness_s = array('d')
        self.cycle_s = array('d')
        self.cycle_cpu_s = array('d')
        self.missed = 0
        self.skipped = 0

    def summary(self):
        late = self.lateness_s
        if not late:
            return {'p50_us': 0.0, 'p99_us': 0.0, 'p999_us': 0.0, 'missed': 0, 'cycles': 0}
        return {'p50_us': percentile(late, 0.5) * 1e6, 'p99_us': percentile(late, 0.99) * 1e6,
                'p999_us': percentile(late, 0.999) * 1e6, 'missed': self.missed,
                'cycles': len(late)}


def _block(rig, seconds, record, real):
    """One block of `seconds` of deadlines; `record` None for a warm-up."""
    from tsic_ros.runtime.pacing import Pacer

    monotonic, thread_time = time.monotonic, time.thread_time
    pacer = Pacer(rig.config.period_s)
    periods = max(1, int(round(seconds / pacer.period_s)))
    loop, base = rig.loop, rig.k_total
    pacer.start()
    k = 0
    while pacer.next_index < periods:
        k, late = pacer.wait_next()
        if real:
            now, c0 = monotonic(), thread_time()
            loop.run_cycle(base + k)
            if record is not None:
                record.cycle_cpu_s.append(thread_time() - c0)
                record.cycle_s.append(monotonic() - now)
        if record is not None:
            record.lateness_s.append(late)
    if record is not None:
        record.missed += pacer.missed
        record.skipped += pacer.skipped
    if real:
        rig.k_total += k + 1


def _alternate(rig, duration_s, block_s, warmup_s):
    floor, real = _Record(), _Record()
    _block(rig, warmup_s, None, False)
    _block(rig, warmup_s, None, True)
    blocks = max(1, int(round(duration_s / block_s)))
    for _ in range(blocks):
        _block(rig, block_s, floor, False)
        _block(rig, block_s, real, True)
    return floor, real, blocks


def _cycle_costs(rate, samples, cycles):
    """Back-to-back real cycles (no waiting), in the caller's thread: the CPU time of a
    cycle with and without the four messages, and a cProfile of where it goes."""
    from tsic_ros.tools.bench_core import _profiler, _top

    rig = TimerRig(rate, samples)
    loop, cpu = rig.loop, time.thread_time
    k = 0

    def cycles_cpu_us(n):
        nonlocal k
        c0 = cpu()
        for _ in range(n):
            loop.run_cycle(k)
            k += 1
        return (cpu() - c0) * 1e6 / n

    try:
        cycles_cpu_us(50)  # warm-up, and the first feedback primes the controller
        with_publish = cycles_cpu_us(cycles)
        publish, loop.publish = loop.publish, None
        without = cycles_cpu_us(cycles)
        loop.publish = publish
        prof = _profiler()
        prof.enable()
        cycles_cpu_us(cycles)
        prof.disable()
    finally:
        rig.close()
    costs = {'cycle_cpu_us': with_publish, 'cycle_without_publishing_cpu_us': without,
             'publishing_4_messages_cpu_us': with_publish - without, 'cycles': cycles}
    return costs, _top(prof, cycles, n=12)


def timer_figures(rates, duration_s, block_s, warmup_s, realtime_on=True, profile_cycles=0,
                  domain_id=None):
    """Lateness of the real loop and of its floor at each rate.

    :param duration_s: seconds of deadlines per rate for each of the two loops
    :param block_s: length of one A or B block
    :param profile_cycles: also measure and profile this many unpaced cycles (0: no)
    :param domain_id: ROS domain of the publishers (None: the environment's)
    :returns: ({'1000': {p50_us, p99_us, p999_us, missed, cycles, floor: {...}}, ...},
        details)
    """
    import rclpy

    from tsic_ros.nodes.sample_publisher import SamplePublisher
    from tsic_ros.runtime import realtime
    from tsic_ros.runtime.control_loop import LoopConfig
    from tsic_ros.runtime.pacing import SPIN_MARGIN_S

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    node = rclpy.create_node('tsic_bench_timer', context=context)  # never spun
    samples = SamplePublisher(node, 'tsic_joint', 1.0)
    out, details = {}, {'method': METHOD, 'block_s': block_s, 'warmup_s': warmup_s,
                        'duration_s_each': duration_s, 'spin_margin_us': SPIN_MARGIN_S * 1e6}
    box = {}

    def body():
        try:
            cfg = LoopConfig()
            box['realtime'] = realtime.apply(cfg.priority, cfg.cpu) if realtime_on \
                else 'not applied (--no-realtime)'
            for rate in rates:
                rig = TimerRig(rate, samples)
                try:
                    floor, real, blocks = _alternate(rig, duration_s, block_s, warmup_s)
                finally:
                    rig.close()
                box[rate] = (floor, real, blocks, rig)
        except BaseException as exc:  # noqa: BLE001 - re-raised in the caller's thread
            box['error'] = exc

    try:
        thread = threading.Thread(target=body, name='tsic-bench-timer')
        thread.start()
        thread.join()
        if 'error' in box:
            raise box['error']
        details['realtime'] = box['realtime']
        if profile_cycles:  # here, not in the SCHED_FIFO thread: it runs without waiting
            details['cycle_costs'], details['profile_cycle'] = _cycle_costs(
                rates[0], samples, profile_cycles)
        for rate in rates:
            floor, real, blocks, rig = box[rate]
            key = str(int(rate))
            figures = real.summary()
            figures['floor'] = floor.summary()
            out[key] = figures
            cycle_us = [x * 1e6 for x in real.cycle_s] or [0.0]
            cycle_cpu_us = [x * 1e6 for x in real.cycle_cpu_s] or [0.0]
            details[key] = {
                'blocks_each': blocks, 'skipped_periods': real.skipped,
                'floor_skipped_periods': floor.skipped,
                'cycle_work_us': {'p50': percentile(cycle_us, 0.5),
                                  'p99': percentile(cycle_us, 0.99), 'max': max(cycle_us)},
                'cycle_cpu_us': {'p50': percentile(cycle_cpu_us, 0.5),
                                 'p99': percentile(cycle_cpu_us, 0.99)},
                'published_cycles': rig.published,
                'messages_published': rig.published * 4,
                'missed_feedback': rig.loop.stats.missed_feedback,
                'controller_fault': rig.loop.faulted, 'fault_reason': rig.loop.fault_reason,
                'drive_state': getattr(rig.drive.state, 'name', str(rig.drive.state)),
                'publish_path': 'SamplePublisher.publish',
            }
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    return out, details
