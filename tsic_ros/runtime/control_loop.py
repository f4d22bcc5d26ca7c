"""The controller's real-time loop, without ROS: SYNC, replies, control law, torque.

The loop owns its timing, as python-can's ``BusABC.recv()`` does: :meth:`ControlLoop.run`
paces cycles with absolute deadlines (`timer` mode, through a :class:`~.pacing.Pacer` and
an injectable waiter) or back to back (`free_run`, lockstep with the virtual plant), and
calls :meth:`ControlLoop.run_cycle` for each; a benchmark or a test drives
:meth:`~ControlLoop.run_cycle` itself. ROS callbacks hand it commands (:class:`Hold`,
:class:`Follow`, :class:`Retune`) through a lock-free queue (`collections.deque` appends
and pops are atomic); it hands each cycle's :class:`Sample` to a publish callback and keeps
the statistics the node reports on /diagnostics.
"""

import collections
import contextlib
import dataclasses
import math
import threading
import time
from typing import Callable, NamedTuple

from tsic_ros.control.command import CommandSource
from tsic_ros.control.joint_controller import ControllerState
from tsic_ros.control.limits import JointLimits
from tsic_ros.control.params import ControllerParams
from tsic_ros.exceptions import ConfigError
from tsic_ros.hal.faults import DriveState, describe_fault
from tsic_ros.hal.transport import BusState
from tsic_ros.runtime import realtime
from tsic_ros.runtime.pacing import Pacer, wait_until
from tsic_ros.validation import check_ranges, ranged

__all__ = ['MODES', 'ControlLoop', 'Follow', 'Hold', 'LoopConfig', 'LoopStats', 'ResetFault',
           'Retune', 'Sample']

MODES = ('timer', 'free_run')
# What a loop that faults before the law ever ran (a joint found beyond its hard limits, a
# drive in FAULT at start) publishes with the joint's angles: nothing estimated yet (NaN),
# the torque zero, the fault flagged.
_NOT_STEPPED = ControllerState(*([math.nan] * 13), tau_m_nm=0.0, saturated=False,
                               fault=True, tau_g_nm=math.nan, holding=False)
# Overruns in a row that fault the loop, by default. Longer than any streak a loop that
# does keep its rate shows here: at 1 kHz on this project's shared 2-core VM, busy with
# other work (load 7), the longest streaks measured in 10-15 s were 5-14 (the loop alone,
# the plant in its thread), 16-43 (a busy Python thread beside it) and 9-165 (the
# controller node, its plant and ROS in one process, as test_nodes_virtual runs them).
# 500 is three times the worst: the fault says the loop cannot keep its rate at all, not
# that it was late for a while; a loop that stops is the drive watchdog's to catch.
MAX_OVERRUN_CYCLES_DEFAULT = 500
# The CAN controller's states the loop faults on: error-passive and bus-off. Error-warning
# (an error counter at 96) is a diagnostic only: the node still takes part in the bus as
# before, and CAN's retransmission repairs what caused it.
BUS_FAULT = BusState.ERROR_PASSIVE
_BUS_STATE_NAMES = {state: state.name.lower().replace('_', '-') for state in BusState}
_BUS_STATE_WHY = {
    BusState.ERROR_PASSIVE: 'an error counter reached 128 (a damaged bus, or no node '
                            'acknowledging)',
    BusState.BUS_OFF: 'the controller left the bus (transmit error counter past 255) until '
                      'it is restarted',
}


@dataclasses.dataclass(frozen=True)
class LoopConfig:
    """How the loop runs; each range is checked here and shown in the node's descriptors."""

    mode: str = 'timer'
    rate_hz: float = ranged(1000.0, 1.0, 20000.0)
    reply_timeout_s: float = ranged(0.0, 0.0, 10.0)
    max_missed_cycles: int = ranged(10, 1, 10000)
    # A drive that answers but sends no DRIVE_STATUS has lost its heartbeat (0: not
    # supervised). Counted in cycles, so that it holds in lockstep too.
    heartbeat_timeout_cycles: int = ranged(500, 0, 10000000,
                                           'no DRIVE_STATUS for this many cycles: fault')
    # |(θm/n − θl) − its value at start| beyond this: the encoders disagree (a slipping
    # encoder, a broken coupling, a wrong counts per rev). It must exceed the backlash b
    # plus the largest elastic deflection the torque limit can cause, n·τmax/Ks (0.029 rad
    # on the paper's actuator). 0: not checked.
    max_encoder_disagreement_rad: float = ranged(0.05, 0.0, 100.0,
                                                 'encoders disagreeing beyond this: fault')
    # Timer mode: this many cycles in a row whose work ended after the next deadline (see
    # runtime/pacing.py) mean the loop cannot keep its rate: fault (0: not checked). One
    # stall, however long, is one overrun; a loop that takes longer than its period every
    # cycle overruns in each.
    max_overrun_cycles: int = ranged(MAX_OVERRUN_CYCLES_DEFAULT, 0, 10000000,
                                     'timer mode: cycles in a row past their deadline: '
                                     'fault (0: off)')
    # Timer mode: before the joint is controlled, SYNC every period with the drive
    # disabled until it has answered this many cycles in a row and said its state (a
    # DRIVE_STATUS or EMCY), as a CANopen master waits for a node's boot-up and heartbeat
    # (ros2_canopen): a drive process still warming up (its first frames took 70 ms here)
    # is not a silent drive. Lockstep needs none: the plant answers every SYNC.
    boot_cycles: int = ranged(100, 0, 1000000, 'timer mode: cycles in a row the drive must '
                              'answer, its state known, before the joint is controlled '
                              '(0: start at once)')
    boot_timeout_s: float = ranged(5.0, 0.01, 3600.0, 'timer mode: a drive not up within '
                                   'this long faults the loop (reset_fault retries)')
    publish_every: int = ranged(1, 1, 100000)
    expect_sensor: bool = True
    realtime: bool = True
    priority: int = ranged(80, 1, 99)
    cpu: int = ranged(-1, -1, 1023)
    # Timer mode with `realtime`: while the loop runs, idle CPUs wake within this many µs
    # (realtime.CpuLatencyRequest; 0: they poll rather than halt, what takes a VM's wake-up
    # latency off every SYNC and reply). -1: no request.
    cpu_latency_us: int = ranged(0, -1, 1000000, 'timer mode with realtime: hold the '
                                 "CPUs' wake-up from idle within this many µs while the "
                                 'loop runs (PM QoS; -1: no request)')

    def __post_init__(self):
        if self.mode not in MODES:
            raise ConfigError(f'mode must be one of {MODES}, got {self.mode!r}')
        check_ranges(self)

    @property
    def period_s(self):
        return 1.0 / self.rate_hz

    def realtime_settings(self):
        """What a timer loop of this config holds while it runs: a context manager that
        yields its one-line report (:func:`realtime.loop_thread`, or nothing without
        `realtime`)."""
        if not self.realtime:
            return contextlib.nullcontext('not applied (realtime: false)')
        return realtime.loop_thread(self.priority, self.cpu, self.cpu_latency_us)

    @property
    def timeout_s(self):
        """How long a cycle waits for its replies: the configured value or a default."""
        if self.reply_timeout_s > 0.0:
            return self.reply_timeout_s
        # On a timer the replies must be in well before the next deadline; in lockstep the
        # plant may be slow (an emulated guest), and nothing else waits.
        return 0.6 * self.period_s if self.mode == 'timer' else 1.0


class Sample(NamedTuple):
    """One cycle, as the publishers need it (loop time in s, SI units)."""

    t_s: float
    theta_cmd_rad: float
    omega_cmd_rad_s: float
    theta_m_rad: float
    theta_l_rad: float
    omega_l_rad_s: float
    tau_m_nm: float
    sensor_torque_nm: float
    """NaN when no torque-sensor reading came this cycle."""
    state: ControllerState


# -- what ROS callbacks hand the loop ----------------------------------------------------

class Hold(NamedTuple):
    """Hold a streaming setpoint until the next command; a step from the command in force
    beyond `limits.setpoint_step_max_rad` is joined or rejected (see JointLimits)."""

    position_rad: float
    velocity_rad_s: float = 0.0


class Follow(NamedTuple):
    """Follow a trajectory built in the loop, from the command in force at that cycle.

    `build(t_now_s, current)` gets the loop time and the current (p, v, a) and returns
    anything with `sample(t_s)`; :raises ValueError or ConfigError: to reject it.
    """

    build: Callable


class Retune(NamedTuple):
    """New controller parameters, switched without a bump (see JointController.retune),
    and the collision reflex's and the joint limits' (None: unchanged)."""

    params: ControllerParams
    collision: object = None
    limits: object = None


class ResetFault:
    """Ask the loop to leave its fault (`~/reset_fault`); the loop answers in `done`.

    `ok` and `reason` are set before `done` is: refused while the cause persists.
    """

    def __init__(self):
        self.done = threading.Event()
        self.ok = False
        self.reason = ''

    def answer(self, ok, reason):
        self.ok, self.reason = ok, reason
        self.done.set()


class LatenessWindow:
    """The lateness of the last `window` cycles: O(1) a cycle, its percentiles from
    whole-microsecond bins and its maximum from a monotonic queue, without a sort.
    Sorting the window (4096 floats: one C call of ~0.5 ms that holds the GIL throughout)
    for each 1 Hz /diagnostics stalled the loop thread of a 1 kHz rig once a second.

    :param window: cycles kept
    :param top_bin_us: the last bin holds this lateness and more, µs
    """

    def __init__(self, window=4096, top_bin_us=20_000):
        self._bins = collections.deque(maxlen=window)
        self._counts = [0] * (top_bin_us + 1)
        self._max_bin = top_bin_us
        self._added = 0
        # (index, lateness s), the lateness decreasing: the window's largest is first.
        self._peaks = collections.deque()

    def add(self, lateness_s):
        """One cycle's lateness, s (below 0 counts as 0 in the bins)."""
        bins = self._bins
        if len(bins) == bins.maxlen:
            self._counts[bins[0]] -= 1
        b = min(self._max_bin, max(0, int(lateness_s * 1e6)))
        bins.append(b)
        self._counts[b] += 1
        peaks, i = self._peaks, self._added
        while peaks and peaks[-1][1] <= lateness_s:
            peaks.pop()
        peaks.append((i, lateness_s))
        if peaks[0][0] <= i - bins.maxlen:
            peaks.popleft()
        self._added = i + 1

    def __len__(self):
        return len(self._bins)

    def percentile_us(self, q):
        """The q-quantile (0..1) of the window, µs down to its bin (0.0 if empty): the
        value at index int(q·n) of the sorted window, as a sort would give it."""
        n = len(self._bins)
        if not n:
            return 0.0
        rank = min(n - 1, int(q * n))
        seen = 0
        # Interpreted code, not one C call: the GIL can change hands in it.
        for b, count in enumerate(self._counts):
            seen += count
            if seen > rank:
                return float(b)
        return float(self._max_bin)

    def max_us(self):
        """The largest lateness of the window, µs (0.0 if empty)."""
        return self._peaks[0][1] * 1e6 if self._peaks else 0.0


class LoopStats:
    """Lateness of each cycle's start behind its deadline, and the loop's counters."""

    def __init__(self, window=4096):
        self.lateness = LatenessWindow(window)
        self.cycles = 0
        self.missed_deadlines = 0
        self.overruns = 0
        """Timer mode: cycles whose work ended after the next deadline."""
        self.longest_overrun_streak = 0
        self.missed_feedback = 0
        self.longest_missed_run = 0
        """The most cycles in a row without a current FEEDBACK (the loop faults at
        `loop.max_missed_cycles`)."""
        self.rejected_commands = 0
        self.ignored_commands = 0
        """Holds and Follows handed in while faulted (recovery starts from the joint)."""
        self.boot_cycles = 0
        """Timer mode: cycles run before the drive was up (see LoopConfig.boot_cycles)."""
        self.started_wall_s = None

    def summary(self, period_s):
        late = self.lateness
        elapsed = (time.monotonic() - self.started_wall_s) if self.started_wall_s else 0.0
        return {
            'cycles': self.cycles,
            'loop_rate_hz': self.cycles / elapsed if elapsed > 0 else 0.0,
            'lateness_p50_us': late.percentile_us(0.5),
            'lateness_p99_us': late.percentile_us(0.99),
            'lateness_max_us': late.max_us(),
            'deadline_misses': self.missed_deadlines,
            'overruns': self.overruns,
            'longest_overrun_streak': self.longest_overrun_streak,
            'missed_feedback': self.missed_feedback,
            'longest_missed_run': self.longest_missed_run,
            'rejected_commands': self.rejected_commands,
            'ignored_commands': self.ignored_commands,
            'boot_cycles': self.boot_cycles,
        }


class ControlLoop:
    """One joint's loop over a :class:`~tsic_ros.hal.drive.DriveLink`.

    :param link: the drive link (SYNC master)
    :param controller: a :class:`~tsic_ros.control.JointController` at this loop's period
    :param encoder_m: motor :class:`~tsic_ros.hal.encoder.Encoder` (counts → rad at motor)
    :param encoder_l: load encoder
    :param config: :class:`LoopConfig`
    :param publish: called with a :class:`Sample` every `publish_every` cycles (may be
        replaced while the loop is not running: the attribute `publish`)
    :param t0_s: loop time of cycle 0 (the ROS clock at activation), s
    :param log: callable(level, text) for the node's logger
    :param waiter: callable(deadline_s) for timer mode (default: sleep, then spin)
    :param clock: callable() → s, the clock of the waiter's deadlines (default
        time.monotonic; a test injects its own with a waiter that advances it)
    :param limits: :class:`~tsic_ros.control.limits.JointLimits` the command is held to
        (default: its defaults; the attribute `limits`, changed live by :class:`Retune`)
    """

    def __init__(self, link, controller, encoder_m, encoder_l, config, publish=None,
                 t0_s=0.0, log=None, waiter=wait_until, limits=None, clock=time.monotonic):
        self.link = link
        self.controller = controller
        self.encoder_m = encoder_m
        self.encoder_l = encoder_l
        self.config = config
        self.publish = publish
        self.t0_s = t0_s
        self.stats = LoopStats()
        self.limits = limits if limits is not None else JointLimits()
        self.setpoint_joins = 0
        """Setpoints joined by a quintic (a step beyond limits.setpoint_step_max_rad)."""
        self.fault_reason = ''
        self.realtime_status = 'not applied'
        self._log = log or (lambda level, text: None)
        self._waiter = waiter
        self._clock = clock
        self._pacer = None
        self._transport = link.transport
        self._inbox = collections.deque()
        self._stop = threading.Event()
        self._thread = None
        self._command = None
        self._tau = 0.0
        self._fault = False
        self._fault_state = None
        self._reflex_held = False
        self._last = None
        self._e0_rad = None
        self._ratio = 1.0
        self._booting = None  # decided by the first run()
        self._ignored_before_fault = 0
        self._boot_answered = 0

    # -- handoff from ROS callbacks ----------------------------------------------------

    def submit(self, command):
        """Hand a :class:`Hold`, :class:`Follow`, :class:`Retune` or :class:`ResetFault` to
        the loop.

        It takes effect at the start of the next cycle; a rejected one is counted in
        `stats.rejected_commands` and logged. While faulted a Hold or Follow is ignored
        (counted in `stats.ignored_commands`, the first of each fault logged): a recovery
        holds where the joint is then.
        """
        self._inbox.append(command)

    # -- lifecycle ---------------------------------------------------------------------

    @property
    def faulted(self):
        return self._fault

    @property
    def running(self):
        return self._thread is not None and self._thread.is_alive()

    @property
    def tau_m_nm(self):
        """The motor torque last commanded, N·m (0 after a fault)."""
        return self._tau

    def start(self):
        """Run :meth:`run` in a thread of its own."""
        self._stop.clear()
        self._thread = threading.Thread(target=self.run, name='tsic-control-loop',
                                        daemon=True)
        self._thread.start()

    def stop(self, timeout_s=5.0):
        """Stop the loop and leave the drive disabled with zero torque."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None
        self.link.disable()

    # -- the loop ----------------------------------------------------------------------

    def cycle_time_s(self, k):
        """Loop time of cycle `k`, s: t0 + k·period (the stamp of its messages)."""
        return self.t0_s + k * self.config.period_s

    def run(self, cycles=None):
        """Run cycles until :meth:`stop` (or `cycles` of them), in the calling thread.

        `timer`: cycle k at deadline start + k·period (real-time settings applied first,
        `loop.cpu_latency_us` held while it runs, lateness recorded, lost cycles skipped,
        `loop.max_overrun_cycles` overruns in a row a fault); `free_run`: back to back. An
        exception in a cycle faults the loop (zero torque, drive disabled) and ends it.
        """
        timer = self.config.mode == 'timer'
        settings = self.config.realtime_settings() if timer else contextlib.nullcontext(
            'not applied (free_run has no deadlines)')
        with settings as self.realtime_status:
            self._run(cycles, timer)

    def _run(self, cycles, timer):
        cfg = self.config
        stats, stop = self.stats, self._stop
        if self._booting is None:  # once a loop: a run() after the boot goes on from it
            self._booting = timer and cfg.boot_cycles > 0
        pacer = Pacer(cfg.period_s, self._waiter, self._clock)
        pacer.start()
        self._pacer = pacer if timer else None
        stats.started_wall_s = time.monotonic()
        max_overruns = cfg.max_overrun_cycles
        k = 0
        ran = 0
        try:
            while not stop.is_set() and (cycles is None or ran < cycles):
                if timer:
                    k, late = pacer.wait_next()
                    stats.lateness.add(late)
                    stats.missed_deadlines = pacer.missed
                self.run_cycle(k)
                k += 1
                ran += 1
                if timer and pacer.end_cycle():
                    stats.overruns = pacer.overruns
                    stats.longest_overrun_streak = pacer.longest_overrun_streak
                    if max_overruns and pacer.overrun_streak >= max_overruns:
                        # The next cycle, late already, sends the zero torque.
                        self._enter_fault(
                            f'loop overrun: {pacer.overrun_streak} cycles in a row ended '
                            f'past their deadline (loop.max_overrun_cycles = '
                            f'{max_overruns}); the loop cannot keep {cfg.rate_hz:g} Hz')
        except Exception as exc:  # noqa: BLE001 - the loop must leave the drive safe
            self._enter_fault(f'control loop error: {exc!r}')
            self._log('error', self.fault_reason)

    def run_cycle(self, k):
        """Run cycle `k` now: SYNC, the replies, commands handed in, the law, the torque.

        Its loop time is :meth:`cycle_time_s` (k). Counted in `stats.cycles`.
        """
        self._cycle(self.t0_s + k * self.config.period_s)
        self.stats.cycles += 1

    def _cycle(self, t_s):
        link = self.link
        link.send_sync()
        result = link.collect(self.config.timeout_s)
        self._last = result
        self._drain_inbox(t_s)
        if self._booting:
            self._boot_step(result)
            return
        if self._fault:
            link.send_torque(0.0, enable=False)
            self._publish_faulted(t_s, result)
            return
        reason = self._fault_of(result)
        if not result.feedback_ok:
            stats = self.stats
            stats.missed_feedback += 1
            if result.missed_cycles > stats.longest_missed_run:
                stats.longest_missed_run = result.missed_cycles
            if reason is None:
                # One lost reply: hold the last torque, as a drive would between commands.
                link.send_torque(self._tau, enable=True)
                return
        if reason is not None:
            self._enter_fault(reason)
            link.send_torque(0.0, enable=False)
            self._publish_faulted(t_s, result)
            return
        theta_m = self.encoder_m.to_rad(result.motor_counts)
        theta_l = self.encoder_l.to_rad(result.load_counts)
        # Before a start: a joint found beyond its hard limits is not commanded at all.
        reason = self._beyond_limits(theta_l)
        if self._command is None:
            self._start_from(theta_m, theta_l)
        if reason is None:
            reason = self._disagreement(theta_m, theta_l)
        if reason is not None:
            self._enter_fault(reason)
            link.send_torque(0.0, enable=False)
            self._publish_faulted(t_s, result)
            return
        p_cmd, v_cmd, a_cmd = self._command.sample(t_s)
        tau = self.controller.step(theta_m, theta_l, p_cmd, v_cmd, a_cmd)
        if self.controller.fault:
            self._enter_fault(self.controller.fault_reason)
            link.send_torque(0.0, enable=False)
            self._publish_faulted(t_s, result)
            return
        self._tau = tau
        link.send_torque(tau, enable=True)
        held = self.controller.reflex_hold_rad
        if held is not None and not self._reflex_held:
            # The collision reflex replaced the command by the position it hit at: so
            # does the loop, so that what it publishes and what follows start from there.
            self._reflex_held = True
            self._command.hold(held)
            self._log('warn', f'collision: |tau_hat| {self.controller.collision.peak_nm:.3g}'
                              f' N·m; holding {held:.4f} rad until a new command')
        publish = self.publish
        if publish is not None and self.stats.cycles % self.config.publish_every == 0:
            state = self.controller.snapshot()
            sensor = result.sensor_torque_nm
            publish(Sample(t_s, p_cmd, v_cmd, theta_m, theta_l, state.omega_l_rad_s, tau,
                           math.nan if sensor is None else sensor, state))

    @property
    def booting(self):
        """True while the loop waits for the drive to come up (timer mode)."""
        return bool(self._booting)

    def _boot_step(self, result):
        """One cycle of the wait for the drive: its torque off; up, or out of time."""
        link, cfg, stats = self.link, self.config, self.stats
        link.send_torque(0.0, enable=False)
        stats.boot_cycles += 1
        self._boot_answered = self._boot_answered + 1 if result.feedback_ok else 0
        if self._boot_answered >= cfg.boot_cycles and link.state is not None:
            self._booting = False
            self._log('info', f'drive up after {stats.boot_cycles} cycles')
        elif stats.boot_cycles >= cfg.boot_timeout_s * cfg.rate_hz:
            self._booting = False
            state = 'its state known' if link.state is not None else 'no DRIVE_STATUS'
            self._enter_fault(
                f'drive did not come up within loop.boot_timeout_s = {cfg.boot_timeout_s:g}'
                f' s: {self._boot_answered} cycles in a row answered of loop.boot_cycles = '
                f'{cfg.boot_cycles}, {state}')

    def _fault_of(self, result):
        """Why this cycle's replies (and the bus they came on) are a fault, the encoders
        aside (None: they are not)."""
        if self._transport.bus_state >= BUS_FAULT:
            # A name of its own: the drive may still answer (error-passive) or fall
            # silent (bus-off), and then the silence is not the drive's.
            return self._bus_fault()
        if result.drive_state == DriveState.FAULT:
            return f'drive fault: {describe_fault(result.fault_code)}'
        if not result.feedback_ok:
            if result.timed_out:
                if result.stale_cycles == result.missed_cycles:
                    return (f'drive answers stale: for {result.missed_cycles} cycles its '
                            f'FEEDBACK carried an older SYNC counter (replies late, or a '
                            f'drive repeating an old SYNC)')
                return f'drive silent for {result.missed_cycles} cycles'
            return None
        # A heartbeat counts once one came: a drive is known by its first DRIVE_STATUS.
        if result.status_stale and self.link.state is not None:
            return (f'drive heartbeat lost: no DRIVE_STATUS for more than '
                    f'{self.config.heartbeat_timeout_cycles} cycles')
        return None

    def _bus_fault(self):
        """The bus fault's reason: the state, the bus, what it means (an error frame's)."""
        transport = self._transport
        state = transport.bus_state
        return (f'CAN {_BUS_STATE_NAMES[state]} on {transport.name}: '
                f'{_BUS_STATE_WHY[state]}, as its error frames report')

    def _beyond_limits(self, theta_l):
        """Why the measured load position is a fault (None: within the hard limits), rad.

        No margin: the hard limits are the line itself; the room for stopping (a command
        clamped at a soft limit carries the joint about v/ωp past it) is what the soft
        limits leave inside them.
        """
        limits = self.limits
        low, high = limits.hard_position_min_rad, limits.hard_position_max_rad
        if low <= theta_l <= high:
            return None
        return (f'load position {theta_l:+.4f} rad beyond the hard limits [{low:g}, {high:g}]'
                ' rad (limits.hard_position_min_rad, limits.hard_position_max_rad)')

    def _disagreement(self, theta_m, theta_l):
        """Why the encoders disagree (None: they do not), angles in rad."""
        limit = self.config.max_encoder_disagreement_rad
        if not limit or self._e0_rad is None:
            return None
        drift = theta_m / self._ratio - theta_l - self._e0_rad
        if abs(drift) > limit:
            return (f'encoders disagree: θm/n − θl moved {drift:+.4f} rad since the start '
                    f'(max_encoder_disagreement_rad = {limit:g}): a slipping encoder, a '
                    'broken coupling or a wrong counts per rev')
        return None

    def _start_from(self, theta_m, theta_l):
        """Start (or restart after a fault reset) from where the joint is: hold there."""
        self.controller.reset(theta_m, theta_l)
        self._command = CommandSource(self.controller.rest_command_rad(theta_m, theta_l),
                                      self.limits)
        self._ratio = self.controller.params.n
        self._e0_rad = theta_m / self._ratio - theta_l

    def _publish_faulted(self, t_s, result):
        """While faulted the joint is still seen: its encoders, torque zero, `fault` set."""
        publish = self.publish
        if (publish is None or not result.feedback_ok or self._fault_state is None
                or self.stats.cycles % self.config.publish_every):
            return
        theta_m = self.encoder_m.to_rad(result.motor_counts)
        theta_l = self.encoder_l.to_rad(result.load_counts)
        sensor = result.sensor_torque_nm
        held = self._command.last if self._command is not None else (theta_l, 0.0, 0.0)
        publish(Sample(t_s, held[0], 0.0, theta_m, theta_l, self._fault_state.omega_l_rad_s,
                       0.0, math.nan if sensor is None else sensor, self._fault_state))

    def _reset_fault(self, request):
        if not self._fault:
            request.answer(True, 'not faulted')
            return
        result = self._last
        reason = None if result is None else self._fault_of(result)
        if result is None or not result.feedback_ok:
            reason = reason or 'no feedback from the drive'
        elif reason is None:
            theta_l = self.encoder_l.to_rad(result.load_counts)
            reason = (self._beyond_limits(theta_l)
                      or self._disagreement(self.encoder_m.to_rad(result.motor_counts),
                                            theta_l))
        pacer = self._pacer
        if reason is None and pacer is not None and pacer.overrun_streak:
            reason = (f'loop overrun: the last {pacer.overrun_streak} cycle(s) ended past '
                      'their deadline')
        if result is not None and result.drive_state == DriveState.FAULT:
            # A real drive leaves FAULT on a fault reset: ask it, the caller asks again.
            self.link.reset_fault()
            reason = f'{reason}; a fault reset was sent to the drive, try again'
        if reason is not None:
            request.answer(False, f'the cause persists: {reason}')
            return
        theta_m = self.encoder_m.to_rad(result.motor_counts)
        theta_l = self.encoder_l.to_rad(result.load_counts)
        self._start_from(theta_m, theta_l)
        self._reflex_held = False
        was = self.fault_reason
        self._fault = False
        self.fault_reason = ''
        self._fault_state = None
        self._log('info', f'fault reset ({was}): holding {theta_l:.4f} rad')
        request.answer(True, f'reset from: {was}')

    def _drain_inbox(self, t_s):
        inbox = self._inbox
        while inbox:
            command = inbox.popleft()
            try:
                if isinstance(command, ResetFault):
                    self._reset_fault(command)
                elif isinstance(command, Retune):
                    self.controller.retune(command.params)
                    if command.collision is not None:
                        self.controller.set_collision(command.collision)
                    if command.limits is not None:
                        self.limits = command.limits
                        if self._command is not None:
                            self._command.limits = command.limits
                elif self._fault:
                    self._ignore(command)
                elif self._command is None:
                    # No feedback yet: nothing to start from; keep it for the next cycle.
                    inbox.appendleft(command)
                    return
                elif not isinstance(command, (Hold, Follow)):
                    raise ValueError(f'unknown command {command!r}')
                else:
                    self._follow(command, t_s)
            except (ValueError, ConfigError) as exc:
                self.stats.rejected_commands += 1
                self._log('warn', f'command rejected: {exc}')

    def _ignore(self, command):
        stats = self.stats
        if stats.ignored_commands == self._ignored_before_fault:
            self._log('warn', f'{type(command).__name__} ignored while faulted '
                              f'({self.fault_reason}): reset the fault first')
        stats.ignored_commands += 1

    def _follow(self, command, t_s):
        if isinstance(command, Hold):
            join = self.limits.setpoint_join(t_s, self._command.last, command.position_rad,
                                             command.velocity_rad_s)
            if join is None:
                self._command.hold(command.position_rad, command.velocity_rad_s)
            else:
                self._command.follow(join)
                self.setpoint_joins += 1
        else:
            self._command.follow(command.build(t_s, self._command.last))
        self.controller.clear_reflex()
        self._reflex_held = False

    def _enter_fault(self, reason):
        if not self._fault:
            self._fault = True
            self.fault_reason = reason
            self._ignored_before_fault = self.stats.ignored_commands
            state = self.controller.snapshot()
            if state is None:
                self._fault_state = _NOT_STEPPED
            else:
                flags = {'fault': True, 'tau_m_nm': 0.0, 'saturated': False}
                self._fault_state = state._replace(
                    **{k: v for k, v in flags.items() if k in state._fields})
            self._log('error', f'FAULT: {reason}; torque set to zero, drive disabled')
        self._tau = 0.0
