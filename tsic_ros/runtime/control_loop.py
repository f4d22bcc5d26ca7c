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
import dataclasses
import math
import threading
import time
from typing import Callable, NamedTuple

from tsic_ros.control.command import CommandSource
from tsic_ros.control.joint_controller import ControllerState
from tsic_ros.control.params import ControllerParams
from tsic_ros.exceptions import ConfigError
from tsic_ros.hal.faults import DriveState, describe_fault
from tsic_ros.runtime import realtime
from tsic_ros.runtime.pacing import Pacer, wait_until
from tsic_ros.validation import check_ranges, ranged

__all__ = ['MODES', 'ControlLoop', 'Follow', 'Hold', 'LoopConfig', 'LoopStats', 'Retune',
           'Sample']

MODES = ('timer', 'free_run')


@dataclasses.dataclass(frozen=True)
class LoopConfig:
    """How the loop runs; each range is checked here and shown in the node's descriptors."""

    mode: str = 'timer'
    rate_hz: float = ranged(1000.0, 1.0, 20000.0)
    reply_timeout_s: float = ranged(0.0, 0.0, 10.0)
    max_missed_cycles: int = ranged(10, 1, 10000)
    publish_every: int = ranged(1, 1, 100000)
    expect_sensor: bool = True
    realtime: bool = True
    priority: int = ranged(80, 1, 99)
    cpu: int = ranged(-1, -1, 1023)

    def __post_init__(self):
        if self.mode not in MODES:
            raise ConfigError(f'mode must be one of {MODES}, got {self.mode!r}')
        check_ranges(self)

    @property
    def period_s(self):
        return 1.0 / self.rate_hz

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
    """Hold a streaming setpoint until the next command."""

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
    and the collision reflex's (None: unchanged)."""

    params: ControllerParams
    collision: object = None


class LoopStats:
    """Lateness of each cycle's start behind its deadline, and the loop's counters."""

    def __init__(self, window=4096):
        self.lateness_s = collections.deque(maxlen=window)
        self.cycles = 0
        self.missed_deadlines = 0
        self.missed_feedback = 0
        self.rejected_commands = 0
        self.started_wall_s = None

    def summary(self, period_s):
        late = sorted(self.lateness_s)

        def pct(q):
            return late[min(len(late) - 1, int(q * len(late)))] * 1e6 if late else 0.0

        elapsed = (time.monotonic() - self.started_wall_s) if self.started_wall_s else 0.0
        return {
            'cycles': self.cycles,
            'loop_rate_hz': self.cycles / elapsed if elapsed > 0 else 0.0,
            'lateness_p50_us': pct(0.5), 'lateness_p99_us': pct(0.99),
            'lateness_max_us': late[-1] * 1e6 if late else 0.0,
            'deadline_misses': self.missed_deadlines,
            'missed_feedback': self.missed_feedback,
            'rejected_commands': self.rejected_commands,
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
    """

    def __init__(self, link, controller, encoder_m, encoder_l, config, publish=None,
                 t0_s=0.0, log=None, waiter=wait_until):
        self.link = link
        self.controller = controller
        self.encoder_m = encoder_m
        self.encoder_l = encoder_l
        self.config = config
        self.publish = publish
        self.t0_s = t0_s
        self.stats = LoopStats()
        self.fault_reason = ''
        self.realtime_status = 'not applied'
        self._log = log or (lambda level, text: None)
        self._waiter = waiter
        self._inbox = collections.deque()
        self._stop = threading.Event()
        self._thread = None
        self._command = None
        self._tau = 0.0
        self._fault = False
        self._reflex_held = False

    # -- handoff from ROS callbacks ----------------------------------------------------

    def submit(self, command):
        """Hand a :class:`Hold`, :class:`Follow` or :class:`Retune` to the loop.

        It takes effect at the start of the next cycle; a rejected one is counted in
        `stats.rejected_commands` and logged.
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

    def run(self):
        """Run cycles until :meth:`stop`, in the calling thread.

        `timer`: cycle k at deadline start + k·period (real-time settings applied first,
        lateness recorded, lost cycles skipped); `free_run`: back to back. An exception
        in a cycle faults the loop (zero torque, drive disabled) and ends it.
        """
        cfg = self.config
        if cfg.realtime and cfg.mode == 'timer':
            self.realtime_status = realtime.apply(cfg.priority, cfg.cpu)
        elif cfg.mode == 'free_run':
            self.realtime_status = 'not applied (free_run has no deadlines)'
        stats, stop = self.stats, self._stop
        pacer = Pacer(cfg.period_s, self._waiter)
        pacer.start()
        stats.started_wall_s = pacer.started_s
        k = 0
        try:
            while not stop.is_set():
                if cfg.mode == 'timer':
                    k, late = pacer.wait_next()
                    stats.lateness_s.append(late)
                    stats.missed_deadlines = pacer.missed
                self.run_cycle(k)
                k += 1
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
        self._drain_inbox(t_s)
        if self._fault:
            link.send_torque(0.0, enable=False)
            return
        if result.drive_state == DriveState.FAULT:
            self._enter_fault(f'drive fault: {describe_fault(result.fault_code)}')
            link.send_torque(0.0, enable=False)
            return
        if not result.feedback_ok:
            self.stats.missed_feedback += 1
            if result.timed_out:
                self._enter_fault(f'drive silent for {result.missed_cycles} cycles')
                link.send_torque(0.0, enable=False)
            else:
                # One lost reply: hold the last torque, as a drive would between commands.
                link.send_torque(self._tau, enable=True)
            return
        theta_m = self.encoder_m.to_rad(result.motor_counts)
        theta_l = self.encoder_l.to_rad(result.load_counts)
        if self._command is None:
            self.controller.reset(theta_m, theta_l)
            self._command = CommandSource(self.controller.rest_command_rad(theta_m, theta_l))
        p_cmd, v_cmd, a_cmd = self._command.sample(t_s)
        tau = self.controller.step(theta_m, theta_l, p_cmd, v_cmd, a_cmd)
        if self.controller.fault:
            self._enter_fault(self.controller.fault_reason)
            link.send_torque(0.0, enable=False)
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

    def _drain_inbox(self, t_s):
        inbox = self._inbox
        while inbox:
            command = inbox.popleft()
            try:
                if isinstance(command, Retune):
                    self.controller.retune(command.params)
                    if command.collision is not None:
                        self.controller.set_collision(command.collision)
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

    def _follow(self, command, t_s):
        if isinstance(command, Hold):
            self._command.hold(command.position_rad, command.velocity_rad_s)
        else:
            self._command.follow(command.build(t_s, self._command.last))
        self.controller.clear_reflex()
        self._reflex_held = False

    def _enter_fault(self, reason):
        if not self._fault:
            self._fault = True
            self.fault_reason = reason
            self._log('error', f'FAULT: {reason}; torque set to zero, drive disabled')
        self._tau = 0.0
