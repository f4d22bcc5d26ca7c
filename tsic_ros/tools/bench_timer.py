"""Timer-mode figures of `tsic-bench`: the control loop's lateness beside a bare loop's
(:func:`timer_figures`, issue 5), and the loop thread's own work per cycle
(:func:`loop_busy_figures`, `loop_busy_us`, issue 10).

Lateness
--------

These VMs stall (SPEC §9), so a loop's lateness means something only next to a bare loop's
measured alternately in the same run: blocks of `block_s` run A (floor) B (real) A B … in
one thread, after a warm-up of each.

Both wait through one :class:`~tsic_ros.runtime.pacing.Pacer` (the loop's own timing
rule: sleep to `SPIN_MARGIN_S` before the deadline, spin, skip lost cycles):

- *floor*: the bare Pacer, nothing else;
- *real*: the Pacer, then `ControlLoop.run_cycle` — SYNC, replies, the real
  `JointController` step, the torque command, and the controller's four messages handed
  to the controller node's own :class:`~tsic_ros.nodes.sample_publisher.SamplePublisher`
  (its topics and QoS) on a node of the bench, threaded as the node runs it in `timer`
  mode: the loop puts each sample into the mailbox and the publisher thread publishes
  it. The virtual drive (`VirtualDrive` on a `virtual` bus) answers in the loop's
  thread, right after each SYNC and each command, so its plant step (one period, 10
  sub-steps) is inside the cycle.

Both run in one thread with the control loop's real-time settings
(`LoopConfig.realtime_settings`: SCHED_FIFO, mlockall, the CPU latency request, where the
OS allows), as the node's loop thread does; the publisher thread runs SCHED_FIFO below
the loop (`sample_publisher.publisher_priority`), as in the node.

Loop busy time
--------------

`loop_busy_us` is the loop thread's CPU time (`time.thread_time`) around each
`ControlLoop.run_cycle` in timer mode, every topic at the loop rate through the threaded
SamplePublisher: what the loop itself spends per cycle, not the time it waits. Here the
drive answers from a thread of its own (:class:`DriveThreadRig`), so that its plant step
is not loop work; the recorder (`tsic-recorder`, a process of its own) records the
controller's topics meanwhile, and its bag shows whether every torque-sensor sample
arrived.
"""

import os
import shutil
import signal
import struct
import subprocess
import tempfile
import threading
import time
from array import array

from tsic_ros.tools.bench_core import ServedLoop, percentile

__all__ = ['BUSY_METHOD', 'METHOD', 'DriveThreadRig', 'TimerRig', 'loop_busy_figures',
           'timer_figures']

METHOD = ('runtime.pacing.Pacer (the loop\'s deadline, lateness and skip rule) driving '
          'ControlLoop.run_cycle; drive served in the same thread; samples through the '
          'threaded SamplePublisher (mailbox, publisher thread)')
BUSY_METHOD = ('time.thread_time around ControlLoop.run_cycle in the loop thread (timer '
               'mode, Pacer deadlines, real-time settings), the drive served from a thread '
               'of its own, every topic at the loop rate through the threaded '
               'SamplePublisher, tsic-recorder recording in a process of its own')
# Loop time of cycle 0 at the i-th rate of loop_busy_figures: (i + 1)·this, s, so that the
# recorder's bag tells the rates apart by their stamps.
_BUSY_T0_STEP_S = 100_000.0


class TimerRig(ServedLoop):
    """A timer-mode :class:`~tsic_ros.tools.bench_core.ServedLoop` at `rate_hz`,
    publishing through `samples` (a :class:`~tsic_ros.nodes.sample_publisher.
    SamplePublisher`) and counting what it published."""

    def __init__(self, rate_hz, samples):
        self.published = 0
        self.samples = samples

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


def _loop_settings(realtime_on):
    """The node's loop thread's real-time settings (its defaults, `realtime` as the bench
    was asked) for the block: a context manager that yields the one-line report."""
    from tsic_ros.runtime.control_loop import LoopConfig

    return LoopConfig(realtime=bool(realtime_on)).realtime_settings()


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
        # The publisher thread's tail belongs to this block, not to the next floor block.
        rig.samples.flush(1.0)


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
    cycle with and without the four messages published inline (what the publisher thread
    spends per sample), and a cProfile of where it goes. `samples` must be inline here:
    unpaced, the loop would outrun the publisher thread and fill its mailbox."""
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

    from tsic_ros.nodes.sample_publisher import SamplePublisher, publisher_priority
    from tsic_ros.runtime.control_loop import LoopConfig
    from tsic_ros.runtime.pacing import SPIN_MARGIN_S

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    node = rclpy.create_node('tsic_bench_timer', context=context)  # never spun
    samples = SamplePublisher(node, 'tsic_joint', 1.0)
    # As the node starts it: from a time-shared thread, SCHED_FIFO below the loop when
    # the loop has its real-time settings.
    samples.start(publisher_priority(LoopConfig().priority) if realtime_on else None)
    out, details = {}, {'method': METHOD, 'block_s': block_s, 'warmup_s': warmup_s,
                        'duration_s_each': duration_s, 'spin_margin_us': SPIN_MARGIN_S * 1e6}
    box = {}

    def body():
        try:
            with _loop_settings(realtime_on) as box['realtime']:
                for rate in rates:
                    rig = TimerRig(rate, samples)
                    before = samples.diagnostics()
                    try:
                        floor, real, blocks = _alternate(rig, duration_s, block_s, warmup_s)
                    finally:
                        rig.close()
                    samples.flush(5.0)
                    box[rate] = (floor, real, blocks, rig, before, samples.diagnostics())
        except BaseException as exc:  # noqa: BLE001 - re-raised in the caller's thread
            box['error'] = exc

    try:
        thread = threading.Thread(target=body, name='tsic-bench-timer')
        thread.start()
        thread.join()
        if 'error' in box:
            raise box['error']
        details['realtime'] = box['realtime']
        details['publisher_realtime'] = samples.realtime_status
        samples.stop()  # inline from here on
        if profile_cycles:  # here, not in the SCHED_FIFO thread: it runs without waiting
            details['cycle_costs'], details['profile_cycle'] = _cycle_costs(
                rates[0], samples, profile_cycles)
        for rate in rates:
            floor, real, blocks, rig, before, after = box[rate]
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
                'publish_path': 'SamplePublisher.publish, threaded (mailbox, publisher thread)',
                'samples_dropped': after['samples_dropped'] - before['samples_dropped'],
                'mailbox_high_water': after['mailbox_high_water'],
            }
    finally:
        samples.destroy()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    return out, details


# -- loop busy time (issue 10) ------------------------------------------------------------

class DriveThreadRig(ServedLoop):
    """A timer-mode :class:`~tsic_ros.tools.bench_core.ServedLoop` whose drive answers
    from a thread of its own (`VirtualDrive.serve_one` on the same virtual channel), so
    that its plant step is not loop-thread work.

    :param rate_hz: loop rate, Hz
    :param samples: the :class:`~tsic_ros.nodes.sample_publisher.SamplePublisher` the
        loop publishes through (its timebase is set to this loop's)
    :param t0_s: loop time of cycle 0, s (the stamp of its messages)
    :param drive_priority: SCHED_FIFO priority of the drive thread (None: none); a drive
        is hardware that answers within microseconds whatever the host's load, which a
        time-shared thread on a loaded VM does not
    """

    def __init__(self, rate_hz, samples, t0_s=0.0, drive_priority=None):
        super().__init__(1.0 / float(rate_hz), 'timer', samples.publish, inline_drive=False)
        self.samples = samples
        self.loop.t0_s = float(t0_s)
        samples.set_timebase(t0_s, self.config.period_s)
        samples.ratio = self.loop.controller.params.n
        self.drive_realtime = 'not applied'
        self._priority = drive_priority
        self._stop = threading.Event()
        ready = threading.Event()
        self._thread = threading.Thread(target=self._serve, args=(ready,), daemon=True,
                                        name='tsic-bench-drive')
        self._thread.start()
        ready.wait(10.0)

    @property
    def drive_thread_ident(self):
        return self._thread.ident

    def _serve(self, ready):
        from tsic_ros.runtime import realtime

        if self._priority is not None:
            self.drive_realtime = realtime.apply(self._priority)
        ready.set()
        serve, stop = self.drive.serve_one, self._stop
        while not stop.is_set():
            serve(0.05)

    def close(self):
        self._stop.set()
        self._thread.join(5.0)  # before the bus closes under its recv
        super().close()


def _calibration_cpu_ns(n=200_000):
    """Thread CPU ns per iteration of bench_core's calibration loop (`x = x*0.999 + 1.0`):
    how fast this host runs Python now, to compare runs and machines."""
    x = 1.0
    c0 = time.thread_time_ns()
    for _ in range(n):
        x = x * 0.999 + 1.0
    return (time.thread_time_ns() - c0) / n


def _thread_cpu_s(ident):
    """CPU time of the thread `ident` so far, s (NaN if it is gone)."""
    try:
        return time.clock_gettime(time.pthread_getcpuclockid(ident))
    except (OSError, TypeError, OverflowError):
        return float('nan')


def _dist_us(values_s):
    us = [x * 1e6 for x in values_s] or [0.0]
    return {'p50': percentile(us, 0.5), 'p90': percentile(us, 0.9),
            'p99': percentile(us, 0.99), 'p999': percentile(us, 0.999), 'max': max(us)}


def _busy_run(rig, warmup_s, duration_s, empty_periods, profile_cycles, out):
    """In the loop thread: warm-up, the measured window, empty brackets (the clock's own
    cost), an optional profiled window; results into `out`."""
    from tsic_ros.runtime.pacing import Pacer
    from tsic_ros.tools.bench_core import _profiler, _top

    monotonic, thread_time = time.monotonic, time.thread_time
    loop, samples_box = rig.loop, rig.samples.mailbox
    period = rig.config.period_s
    warm = int(round(warmup_s / period))
    end = warm + max(1, int(round(duration_s / period)))
    busy, wall, late_s = array('d'), array('d'), array('d')
    pacer = Pacer(period)
    pacer.start()
    run_cycle = loop.run_cycle
    while pacer.next_index < warm:
        k, _ = pacer.wait_next()
        run_cycle(k)
    stats = loop.stats
    start = {'missed_feedback': stats.missed_feedback, 'missed': pacer.missed,
             'skipped': pacer.skipped, 'put': samples_box.put_count,
             'dropped': samples_box.dropped,
             'drive_cpu_s': _thread_cpu_s(rig.drive_thread_ident), 'wall_s': monotonic()}
    while pacer.next_index < end:
        k, late = pacer.wait_next()
        t0 = monotonic()
        c0 = thread_time()
        run_cycle(k)
        c1 = thread_time()
        wall.append(monotonic() - t0)
        busy.append(c1 - c0)
        late_s.append(late)
    out['window'] = {'start': start, 'wall_s': monotonic() - start['wall_s'],
                     'missed_feedback': stats.missed_feedback - start['missed_feedback'],
                     'missed': pacer.missed - start['missed'],
                     'skipped': pacer.skipped - start['skipped'],
                     'put': samples_box.put_count - start['put'],
                     'dropped': samples_box.dropped - start['dropped'],
                     'drive_cpu_s': _thread_cpu_s(rig.drive_thread_ident)
                     - start['drive_cpu_s']}
    out['busy'], out['wall'], out['late'] = busy, wall, late_s
    # The cost of the two clock reads themselves, in the same paced rhythm (cold caches
    # after the sleep, as before a cycle): part of every `busy` figure.
    empty = array('d')
    for _ in range(empty_periods):
        pacer.wait_next()
        c0 = thread_time()
        c1 = thread_time()
        empty.append(c1 - c0)
    out['empty'] = empty
    out['parts'] = _parts_us()
    if profile_cycles:
        prof = _profiler()
        done = 0
        while done < profile_cycles:  # cycles run, not periods: a late one skips some
            k, _ = pacer.wait_next()
            prof.enable()
            run_cycle(k)
            prof.disable()
            done += 1
        out['profile'] = _top(prof, profile_cycles, n=15)


def _parts_us(n=2000):
    """CPU µs per call of the pieces of a cycle that are not the control law, measured
    apart in the calling thread, back to back (warm caches, unlike a paced cycle): a
    python-can `virtual` send to one peer (it deep-copies the message into the peer's
    queue), a receive of a frame already queued, a receive that finds nothing, and the
    loop's hand-off (Mailbox.put)."""
    from tsic_ros.hal.transport import CanTransport
    from tsic_ros.runtime.mailbox import Mailbox

    cpu = time.thread_time
    channel = f'tsic_bench_parts_{os.getpid()}_{time.monotonic_ns()}'
    a, b = CanTransport('virtual', channel), CanTransport('virtual', channel)
    data = bytes(8)
    try:
        c0 = cpu()
        for _ in range(n):
            a.try_send(0x181, data)
        send = (cpu() - c0) / n
        c0 = cpu()
        for _ in range(n):
            b.recv(0.0)
        recv = (cpu() - c0) / n
        c0 = cpu()
        for _ in range(n):
            b.recv(0.0)
        empty = (cpu() - c0) / n
    finally:
        a.close()
        b.close()
    box = Mailbox(n + 1)
    item = (0.0,) * 9
    c0 = cpu()
    for _ in range(n):
        box.put(item)
    put = (cpu() - c0) / n
    return {'virtual_send_us': send * 1e6, 'virtual_recv_queued_us': recv * 1e6,
            'virtual_recv_empty_us': empty * 1e6, 'mailbox_put_us': put * 1e6,
            'calls_each': n}


def _start_recorder(workdir, env):
    from tsic_ros.tools.bench_io import executable

    bag = os.path.join(workdir, 'loop_busy_bag')
    log = open(os.path.join(workdir, 'loop_busy_recorder.log'), 'wb')
    proc = subprocess.Popen(executable('tsic-recorder') + ['--ros-args', '-p', f'bag:={bag}'],
                            env=env, stdout=log, stderr=subprocess.STDOUT)
    return proc, log, bag


def _stop_recorder(proc, log):
    proc.send_signal(signal.SIGINT)
    try:
        code = proc.wait(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        code = proc.wait()
    log.close()
    return code


def _recorded_sensor_stamps(bag):
    """{rate index: [stamp ns, ...]} of the torque-sensor messages in the bag."""
    from tsic_ros import topics
    from tsic_ros.bag.reader import BagReader

    out = {}
    for msg in BagReader(bag).messages(topics=[topics.TORQUE_SENSOR], raw=True):
        data = msg.message
        sec, nsec = struct.unpack_from('<iI' if data[1] else '>iI', data, 4)
        out.setdefault(int(sec // _BUSY_T0_STEP_S) - 1, []).append(sec * 1_000_000_000 + nsec)
    return out


def loop_busy_figures(rates=(1000, 2000), duration_s=10.0, realtime_on=True, domain_id=None,
                      warmup_s=1.0, record=True, profile_cycles=0, workdir=None):
    """`loop_busy_us`: the loop thread's CPU time per cycle at each rate (issue 10).

    Timer mode, every topic at the loop rate through the threaded SamplePublisher on a
    node of the bench (never spun), the drive answering from a thread of its own
    (:class:`DriveThreadRig`; SCHED_FIFO one below the loop's when `realtime_on`), the
    loop in a thread with the loop's real-time settings; with `record`, `tsic-recorder`
    records the controller's topics in a process of its own and its bag is checked for
    every torque-sensor sample published.

    :param rates: loop rates, Hz
    :param duration_s: measured seconds per rate (after `warmup_s` s of warm-up)
    :param realtime_on: apply the loop's real-time settings (SCHED_FIFO, mlockall)
    :param domain_id: ROS domain of the bench's node and the recorder (None: the
        environment's)
    :param record: run the recorder and count its torque-sensor messages
    :param profile_cycles: also profile this many paced cycles in the loop thread (cProfile
        on thread CPU time; its times are inflated: read them as shares)
    :param workdir: folder for the recorder's bag and log (None: a temporary one, removed)
    :returns: ({'1000': {median_us, p99_us, cycles, dropped}, ...}, details): per rate the
        figure's distribution (`loop_busy_us`), the clock reads' own share
        (`clock_overhead_us`), the parts measured apart (`parts_cpu_us`), the cycle's wall
        time and lateness, missed deadlines and feedback, the mailbox's counters, the
        publisher thread's CPU per sample and the drive thread's per cycle, and with
        `record` what the recorder got of the torque-sensor samples published
        (`recorder`: published, recorded, lost, duplicates); `calibration_cpu_ns` at the
        start and the end tells how fast the host ran Python meanwhile
    """
    import rclpy

    from tsic_ros import topics
    from tsic_ros.nodes import publisher_thread, sample_publisher
    from tsic_ros.runtime.control_loop import LoopConfig

    cfg = LoopConfig()
    env = dict(os.environ)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if domain_id is not None:
        env['ROS_DOMAIN_ID'] = str(domain_id)
    own_dir = workdir is None
    workdir = tempfile.mkdtemp(prefix='tsic_loop_busy_') if own_dir else workdir
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    node = rclpy.create_node('tsic_bench_loop_busy', context=context)  # never spun
    samples = sample_publisher.SamplePublisher(node, 'tsic_joint', 1.0)
    recorder = None
    figures = {}
    details = {'method': BUSY_METHOD, 'duration_s_each': duration_s, 'warmup_s': warmup_s,
               'target': 'median <= 30 us', 'publisher': {
                   'poll_s': publisher_thread.POLL_S, 'burst_s': publisher_thread.BURST_S,
                   'mailbox_capacity': samples.mailbox.capacity}}
    calibration = [_calibration_cpu_ns()]
    try:
        if record:
            recorder, log, bag = _start_recorder(workdir, env)
            deadline = time.monotonic() + 60.0
            while node.count_subscribers(topics.TORQUE_SENSOR) < 1:
                if time.monotonic() > deadline or recorder.poll() is not None:
                    raise RuntimeError('the recorder did not subscribe in time')
                time.sleep(0.05)
            time.sleep(0.5)  # let the other topics match too
        # As the node starts it: from a time-shared thread, SCHED_FIFO below the loop.
        samples.start(sample_publisher.publisher_priority(cfg.priority) if realtime_on
                      else None)
        published_sensor = {}
        for index, rate in enumerate(rates):
            key = str(int(rate))
            rig = DriveThreadRig(rate, samples, (index + 1) * _BUSY_T0_STEP_S,
                                 cfg.priority - 1 if realtime_on else None)
            sensor_before = samples.messages[topics.TORQUE_SENSOR]
            box = {}

            def body():
                try:
                    with _loop_settings(realtime_on) as box['realtime']:
                        _busy_run(rig, warmup_s, duration_s, min(2000, int(rate)),
                                  profile_cycles if index == 0 else 0, box)
                except BaseException as exc:  # noqa: BLE001 - re-raised below
                    box['error'] = exc

            try:
                pub_cpu0 = _thread_cpu_s(samples.thread_ident)
                published0 = samples.published_samples
                thread = threading.Thread(target=body, name='tsic-bench-loop')
                thread.start()
                thread.join()
                samples.flush(10.0)
                pub_cpu = _thread_cpu_s(samples.thread_ident) - pub_cpu0
                published = samples.published_samples - published0
            finally:
                rig.close()
            if 'error' in box:
                raise box['error']
            published_sensor[index] = samples.messages[topics.TORQUE_SENSOR] - sensor_before
            window = box['window']
            busy = box['busy']
            empty_us = percentile([x * 1e6 for x in box['empty']], 0.5) if box['empty'] \
                else 0.0
            dist = _dist_us(busy)
            figures[key] = {'median_us': dist['p50'], 'p99_us': dist['p99'],
                            'cycles': len(busy), 'dropped': window['dropped']}
            details[key] = {
                'loop_busy_us': dist, 'clock_overhead_us': empty_us,
                'median_net_of_clock_us': dist['p50'] - empty_us,
                'parts_cpu_us': box['parts'],
                'cycle_wall_us': _dist_us(box['wall']), 'lateness_us': _dist_us(box['late']),
                'missed_deadlines': window['missed'], 'skipped_periods': window['skipped'],
                'missed_feedback': window['missed_feedback'],
                'samples_put': window['put'], 'samples_dropped': window['dropped'],
                'mailbox_high_water': samples.mailbox.high_water,
                'publisher_cpu_us_per_sample': pub_cpu * 1e6 / published if published
                else 0.0,
                'publisher_samples': published,
                'drive_cpu_us_per_cycle': window['drive_cpu_s'] * 1e6 / max(1, len(busy)),
                'loop_realtime': box['realtime'], 'drive_realtime': rig.drive_realtime,
                'controller_fault': rig.loop.faulted, 'fault_reason': rig.loop.fault_reason,
                'drive_state': getattr(rig.drive.state, 'name', str(rig.drive.state)),
            }
            if 'profile' in box:
                details[f'profile_{key}'] = box['profile']
        details['publisher']['realtime'] = samples.realtime_status
        samples.stop()
        calibration.append(_calibration_cpu_ns())
        details['calibration_cpu_ns'] = {'start': calibration[0], 'end': calibration[1]}
        if recorder is not None:
            time.sleep(1.0)  # the last messages on their way to the bag
            code = _stop_recorder(recorder, log)
            recorder = None
            stamps = _recorded_sensor_stamps(bag)
            for index, rate in enumerate(rates):
                got = stamps.get(index, [])
                sent = published_sensor[index]
                details[str(int(rate))]['recorder'] = {
                    'sensor_published': sent, 'sensor_recorded': len(got),
                    'sensor_lost': sent - len(set(got)),
                    'duplicates': len(got) - len(set(got))}
            details['recorder_exit_code'] = code
    finally:
        if recorder is not None:
            _stop_recorder(recorder, log)
        samples.destroy()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        if own_dir:
            shutil.rmtree(workdir, ignore_errors=True)
    return figures, details

