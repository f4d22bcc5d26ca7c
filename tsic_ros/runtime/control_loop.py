"""The controller's real-time loop, without ROS: SYNC, replies, control law, torque.

It runs in its own thread with absolute deadlines (`timer` mode) or back to back
(`free_run`, lockstep with the virtual plant). ROS callbacks hand it commands through a
lock-free queue (`collections.deque` appends and pops are atomic); it hands samples to a
publish callback and keeps the statistics the node reports on /diagnostics.
"""

import collections
import dataclasses
import math
import threading
import time

from tsic_ros.control.command import CommandSource
from tsic_ros.exceptions import ConfigError
from tsic_ros.hal.faults import DriveState, describe_fault
from tsic_ros.runtime import realtime

MODES = ('timer', 'free_run')
# Sleep until this much before a deadline, then spin: time.sleep overshoots by 60–90 µs.
SPIN_MARGIN_S = 300e-6


@dataclasses.dataclass(frozen=True)
class LoopConfig:
    """How the loop runs."""

    mode: str = 'timer'
    rate_hz: float = 1000.0
    reply_timeout_s: float = 0.0
    max_missed_cycles: int = 10
    publish_every: int = 1
    expect_sensor: bool = True
    realtime: bool = True
    priority: int = 80
    cpu: int = -1

    def __post_init__(self):
        if self.mode not in MODES:
            raise ConfigError(f'mode must be one of {MODES}, got {self.mode!r}')
        if not 1.0 <= self.rate_hz <= 20000.0:
            raise ConfigError(f'rate_hz must be in [1, 20000], got {self.rate_hz!r}')
        if not 0.0 <= self.reply_timeout_s <= 10.0:
            raise ConfigError(f'reply_timeout_s must be in [0, 10], got {self.reply_timeout_s}')
        if not 1 <= self.max_missed_cycles <= 10000:
            raise ConfigError(f'max_missed_cycles must be in [1, 10000], '
                              f'got {self.max_missed_cycles}')
        if not 1 <= self.publish_every <= 100000:
            raise ConfigError(f'publish_every must be >= 1, got {self.publish_every}')
        if not 1 <= self.priority <= 99:
            raise ConfigError(f'priority must be in [1, 99], got {self.priority}')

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


@dataclasses.dataclass
class Sample:
    """One cycle, as the publishers need it (loop time in s, SI units)."""

    t_s: float
    theta_cmd_rad: float
    omega_cmd_rad_s: float
    theta_m_rad: float
    theta_l_rad: float
    omega_l_rad_s: float
    tau_m_nm: float
    sensor_torque_nm: float
    state: object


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
    :param publish: called with a :class:`Sample` every `publish_every` cycles
    :param t0_s: loop time at the first cycle (the ROS clock at activation), s
    :param log: callable(level, text) for the node's logger
    """

    def __init__(self, link, controller, encoder_m, encoder_l, config, publish=None,
                 t0_s=0.0, log=None):
        self.link = link
        self.controller = controller
        self.encoder_m = encoder_m
        self.encoder_l = encoder_l
        self.config = config
        self.stats = LoopStats()
        self.fault_reason = ''
        self.realtime_status = 'not applied'
        self._publish = publish
        self._t0 = t0_s
        self._log = log or (lambda level, text: None)
        self._inbox = collections.deque()
        self._stop = threading.Event()
        self._thread = None
        self._command = None
        self._tau = 0.0
        self._fault = False

    # -- handoff from ROS callbacks ----------------------------------------------------

    def submit(self, item):
        """Hand a command to the loop: ('hold', p, v) or ('trajectory', builder).

        `builder(t_now_s, current)` returns the trajectory; it runs in the loop so that
        the trajectory starts from the command in force at that very cycle.
        """
        self._inbox.append(item)

    def retune(self, params):
        """Hand new controller parameters to the loop (bumpless, see `retune`)."""
        self._inbox.append(('retune', params))

    # -- lifecycle ---------------------------------------------------------------------

    @property
    def faulted(self):
        return self._fault

    @property
    def running(self):
        return self._thread is not None and self._thread.is_alive()

    def start(self):
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name='tsic-control-loop',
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

    def _run(self):
        cfg = self.config
        if cfg.realtime and cfg.mode == 'timer':
            self.realtime_status = realtime.apply(cfg.priority, cfg.cpu)
        elif cfg.mode == 'free_run':
            self.realtime_status = 'not applied (free_run has no deadlines)'
        period = cfg.period_s
        self.stats.started_wall_s = start = time.monotonic()
        k = 0
        try:
            while not self._stop.is_set():
                if cfg.mode == 'timer':
                    deadline = start + k * period
                    _wait_until(deadline)
                    late = time.monotonic() - deadline
                    self.stats.lateness_s.append(late)
                    if late > period:
                        self.stats.missed_deadlines += 1
                        # Skip the cycles already lost rather than run them back to back.
                        k += int(late // period)
                self._cycle(self._t0 + k * period)
                k += 1
                self.stats.cycles += 1
        except Exception as exc:  # noqa: BLE001 - the loop must leave the drive safe
            self._enter_fault(f'control loop error: {exc!r}')
            self._log('error', self.fault_reason)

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
            self._command = CommandSource(theta_l)
        p_cmd, v_cmd, a_cmd = self._command.sample(t_s)
        tau = self.controller.step(theta_m, theta_l, p_cmd, v_cmd, a_cmd)
        if self.controller.fault:
            self._enter_fault('controller produced a non-finite torque')
            link.send_torque(0.0, enable=False)
            return
        self._tau = tau
        link.send_torque(tau, enable=True)
        if self._publish is not None and self.stats.cycles % self.config.publish_every == 0:
            state = self.controller.snapshot()
            sensor = result.sensor_torque_nm
            self._publish(Sample(
                t_s=t_s, theta_cmd_rad=p_cmd, omega_cmd_rad_s=v_cmd, theta_m_rad=theta_m,
                theta_l_rad=theta_l, omega_l_rad_s=state.omega_l_rad_s, tau_m_nm=tau,
                sensor_torque_nm=math.nan if sensor is None else sensor, state=state))

    def _drain_inbox(self, t_s):
        inbox = self._inbox
        while inbox:
            item = inbox.popleft()
            kind = item[0]
            try:
                if kind == 'retune':
                    self.controller.retune(item[1])
                elif self._command is None:
                    # No feedback yet: nothing to start from; keep it for the next cycle.
                    inbox.appendleft(item)
                    return
                elif kind == 'hold':
                    self._command.hold(item[1], item[2])
                else:
                    self._command.follow(item[1](t_s, self._command.last))
            except (ValueError, ConfigError) as exc:
                self.stats.rejected_commands += 1
                self._log('warn', f'command rejected: {exc}')

    def _enter_fault(self, reason):
        if not self._fault:
            self._fault = True
            self.fault_reason = reason
            self._log('error', f'FAULT: {reason}; torque set to zero, drive disabled')
        self._tau = 0.0


def _wait_until(deadline):
    remaining = deadline - time.monotonic()
    if remaining > SPIN_MARGIN_S:
        time.sleep(remaining - SPIN_MARGIN_S)
    while time.monotonic() < deadline:
        pass
