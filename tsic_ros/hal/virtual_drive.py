"""The virtual drive: the plant behind the CAN contract, answering SYNC in lockstep.

No ROS here: `VirtualDrive.serve_one()` handles one frame event, so the plant node, the
in-process tests and the benchmarks share one implementation of the drive's behaviour.

It behaves as a real drive does (issue 11 item 4): a command watchdog counted in SYNCs,
and optionally on the wall clock for a bus gone quiet (torque off and a latched
COMMAND_TIMEOUT fault with its EMCY), a heartbeat (DRIVE_STATUS every
`heartbeat_every` periods and on every state change), and faults injected on demand
(:class:`InjectConfig`), so that every fault the controller must detect can be produced
over the bus.
"""

import dataclasses
import random
import time

from tsic_ros.exceptions import ConfigError
from tsic_ros.hal import codec
from tsic_ros.hal.codec import Kind
from tsic_ros.hal.device import DeviceEndpoint
from tsic_ros.hal.faults import DriveState, FaultCode
from tsic_ros.hal.transport import Counters
from tsic_ros.plant.actuator import Actuator
from tsic_ros.validation import check_ranges, ranged

__all__ = ['INJECT_MODES', 'DriveConfig', 'InjectConfig', 'InjectCounters', 'VirtualDrive']

INJECT_MODES = ('none', 'encoder_slip', 'emcy', 'silent', 'garbage', 'stale')



def _require_int(instance, names):
    """:raises ConfigError: naming the first of `names` that is not an int (bool is not)."""
    for name in names:
        value = getattr(instance, name)
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f'{name} must be an integer, got {value!r}')


def _motor_register(value):
    """`value` as the drive's 24-bit motor position register holds it: wrapped (counts)."""
    return (value - codec.MOTOR_POS_MIN) % codec.MOTOR_POS_SPAN + codec.MOTOR_POS_MIN


@dataclasses.dataclass(frozen=True)
class DriveConfig:
    """The drive's own limits and supervision (the `drive.*` parameters)."""

    tau_m_max_nm: float = ranged(0.64, 0.0, 1000.0, 'torque limit of the drive (motor side)')
    command_timeout_cycles: int = ranged(
        50, 1, 10_000_000, 'watchdog: periods (SYNCs) without a torque command while enabled '
        'before torque off and a COMMAND_TIMEOUT fault')
    heartbeat_every: int = ranged(100, 1, 10_000_000, 'DRIVE_STATUS every N periods')
    # With the SYNC master gone (the controller killed) no SYNC counts the periods: the
    # watchdog then runs on the wall clock, never shorter than command_timeout_cycles
    # periods, so that a slow rate cannot trip it. Off by default: tools that pause a
    # loop with the drive enabled (bench_timer's empty brackets) would see it trip.
    command_timeout_s: float = ranged(
        0.0, 0.0, 60.0, 'watchdog on the wall clock when the bus is quiet: no command for '
        'this long (at least command_timeout_cycles periods) while enabled; 0: off')

    def __post_init__(self):
        if not self.tau_m_max_nm > 0.0:
            raise ConfigError(f'tau_m_max_nm must be > 0, got {self.tau_m_max_nm!r}')
        _require_int(self, ('command_timeout_cycles', 'heartbeat_every'))
        check_ranges(self)


@dataclasses.dataclass(frozen=True)
class InjectConfig:
    """A fault the virtual drive produces on the bus (the `inject.*` parameters).

    `mode`:

    - ``none``: a healthy drive;
    - ``encoder_slip``: the motor encoder slips against the load one, `slip_counts` counts
      per period (the plant itself is untouched); the offset stays after the slipping;
    - ``emcy``: once on entering the mode (or on a new `emcy_code` in it), an EMCY with
      `emcy_code` and the FAULT state, torque off, latched until the controller's reset;
    - ``silent``: the drive neither sends nor hears anything (a cut cable, a bus-off
      transceiver); SYNC still advances the simulation, the last torque stays until the
      drive's own watchdog takes it off (its EMCY unsent); back on the bus it sends its
      DRIVE_STATUS at once;
    - ``garbage``: after its replies, `garbage_per_period` random frames per period;
    - ``stale``: its replies carry the counter of the SYNC before it entered the mode (a
      drive that repeats an old SYNC, or answers one cycle behind for ever), their contents
      real.
    """

    mode: str = dataclasses.field(default='none', metadata={
        'doc': 'injected fault: ' + ' | '.join(INJECT_MODES)})
    emcy_code: int = ranged(
        int(FaultCode.OVERCURRENT), 1, int(max(FaultCode)),
        'fault code of the injected EMCY: ' + ', '.join(
            f'{c.value} {c.name.lower()}' for c in FaultCode if c))
    slip_counts: int = ranged(50, -100_000, 100_000,
                              'motor-encoder counts added per period while slipping')
    garbage_per_period: int = ranged(
        1, 0, 100, 'random frames per period (random ids and lengths, every other one on '
        "this node's reply ids with random payloads)")
    seed: int = ranged(0, 0, 2**31 - 1, 'seed of the garbage, reseeded on entering it')

    def __post_init__(self):
        if self.mode not in INJECT_MODES:
            raise ConfigError(f'mode must be one of {INJECT_MODES}, got {self.mode!r}')
        _require_int(self, ('emcy_code', 'slip_counts', 'garbage_per_period', 'seed'))
        check_ranges(self)


class InjectCounters(Counters):
    """What the injection did, since the drive was made."""

    __slots__ = ('slip_periods', 'emcy_injected', 'silent_periods', 'commands_unheard',
                 'garbage_sent', 'stale_periods')


class VirtualDrive:
    """Drive state machine + actuator on a :class:`~tsic_ros.hal.device.DeviceEndpoint`.

    Each SYNC advances the plant by exactly one period with the torque in force (the last
    enabled command, clamped to the drive's limit), then answers with both encoders and the
    torque sensor, carrying the SYNC's counter (:meth:`serve_latest`: only a SYNC nothing
    came after).

    :param endpoint: the device end of the bus for this node id
    :param actuator: :class:`~tsic_ros.plant.actuator.Actuator`
    :param config: :class:`DriveConfig`
    :param on_period: called with the actuator after every period (ground truth, clock)
    :param inject: :class:`InjectConfig`; assign :attr:`inject` to change it live (read
        once per period, at the SYNC)
    :param step_ahead: run the next period as soon as a command sets its torque, so that
        the SYNC finds it done and is answered at once, as a drive answers with encoders
        latched at the SYNC. The replies are the same, bit for bit: a period run ahead
        is run again from where it started when the SYNC finds another torque in force
        (a later command, a fault, an injection) or another scenario. The actuator is
        then a period ahead between a command and its SYNC: only for a drive whose
        actuator nobody reads between periods but `on_period` (the drive process).
    """

    def __init__(self, endpoint, actuator: Actuator, config: DriveConfig, on_period=None,
                 inject=None, step_ahead=False):
        self.endpoint = endpoint
        self.actuator = actuator
        self.config = config
        self.inject = InjectConfig() if inject is None else inject
        self.injected = InjectCounters()
        self.state = DriveState.DISABLED
        self.fault_code = FaultCode.NONE
        self.periods = 0
        self.late_syncs = 0
        """SYNCs run unanswered by :meth:`serve_latest`: another frame was behind them."""
        self.largest_command_nm = 0.0
        """The largest |torque| a TORQUE_CMD on the bus asked for, N·m, heard or not, before
        the drive's own clamp: what the controller sent (a frame carries no NaN: its torque
        is fixed-point)."""
        self._torque_nm = 0.0
        self._since_command = 0
        self._command_wall_s = time.monotonic()
        self._on_period = on_period
        self._step_ahead = step_ahead
        # The period run ahead: (its torque, its scenario, the actuator's state before).
        self._ahead = None
        # The injection in force this period: a new `inject` takes effect at a SYNC.
        self._active = InjectConfig()
        self._silent = False
        self._slip = 0
        self._rng = random.Random(0)
        self._garbage_k = 0
        self._last_counter = self._stale_counter = 0
        node = endpoint.node_id
        # A babbling drive garbles what it sends. Never SYNC nor its own TORQUE_CMD: where
        # the interface loops a node's frames back to it (udp_multicast), it would hear
        # them and step the plant or take a random command.
        self._garbage_own = tuple((codec.frame_id(kind, node), codec.DLC[kind]) for kind in (
            Kind.FEEDBACK, Kind.TORQUE_SENSOR, Kind.DRIVE_STATUS, Kind.EMCY))
        self._garbage_never = frozenset((codec.SYNC_ID, codec.torque_cmd_id(node)))

    @classmethod
    def for_joint(cls, transport, joint, ts_s, on_period=None, inject=None,
                  step_ahead=False):
        """The drive of `joint` on `transport`, with an actuator of its own.

        :param joint: :class:`~tsic_ros.runtime.sections.JointParameters` (its `plant`,
            `scenario`, `drive` and `can.node_id` are used)
        :param ts_s: one period per SYNC, s
        """
        actuator = Actuator(joint.plant, joint.scenario, ts_s)
        return cls(DeviceEndpoint(transport, joint.can.node_id), actuator, joint.drive,
                   on_period, inject=inject, step_ahead=step_ahead)

    @property
    def slip_offset_counts(self):
        """Counts the motor encoder has slipped so far (added to what it reports)."""
        return self._slip

    def serve_one(self, timeout_s):
        """Wait up to `timeout_s` (s) for one SYNC or TORQUE_CMD and act on it.

        A wait that ends with nothing runs the wall-clock watchdog.

        :returns: the event handled, or None when nothing came.
        """
        event = self._receive(timeout_s)
        if event is None:
            return None
        if type(event) is codec.Sync:
            self._on_sync(event.counter)
        else:
            self._on_command(event)
        return event

    def serve_latest(self, timeout_s):
        """As :meth:`serve_one`, for a drive that may fall behind the bus: a SYNC with a
        controller's frame already behind it is past (the controller has stopped waiting
        for its reply, which would only come stale), so its period is run and counted in
        :attr:`late_syncs`, unanswered, and the drive answers the SYNC it catches up to.

        A real drive answers each SYNC as it arrives; one simulated by a process the host
        stalled would otherwise answer every SYNC it missed, each one late, and stay
        behind for as many periods (the drive process, real time).

        :returns: the last event handled, or None when nothing came.
        """
        event = self._receive(timeout_s)
        if event is None:
            return None
        while type(event) is codec.Sync:
            behind = self.endpoint.recv(0)
            if behind is None:
                self._on_sync(event.counter)
                return event
            self.late_syncs += 1
            self._on_sync(event.counter, reply=False)
            event = behind
        self._on_command(event)
        return event

    def serve_pending(self):
        """Act on every SYNC and TORQUE_CMD already waiting, without waiting for more.

        The drive end of an in-process lockstep: the controller's link calls it after each
        frame it sends (`DriveLink(on_sent=...)`), so both run in one thread.

        :returns: how many frames were handled.
        """
        handled = 0
        while self.serve_one(0) is not None:
            handled += 1
        return handled

    def _on_sync(self, counter, reply=True):
        cfg = self.config
        inject = self.inject
        if inject is not self._active:
            self._enter(inject)
        mode = inject.mode
        if mode == 'stale':
            self.injected.stale_periods += 1
            reply_counter = self._stale_counter
        else:
            reply_counter = self._last_counter = counter
        if self.state == DriveState.ENABLED:
            self._since_command += 1
            if self._since_command > cfg.command_timeout_cycles:
                self._fault(FaultCode.COMMAND_TIMEOUT)
        self._run_period(self._torque_in_force(), keep_start=False)
        act = self.actuator
        self.periods += 1
        if mode == 'silent':
            self.injected.silent_periods += 1
        else:
            if mode == 'encoder_slip':
                self._slip = _motor_register(self._slip + inject.slip_counts)
                self.injected.slip_periods += 1
            ep = self.endpoint
            if reply:
                ep.send_feedback(reply_counter,
                                 _motor_register(act.motor_counts() + self._slip),
                                 act.load_counts())
                ep.send_torque_sensor(reply_counter, act.sensor_torque_nm())
            if self.periods % cfg.heartbeat_every == 0:
                ep.send_status(int(self.state), int(self.fault_code))
            if mode == 'garbage':
                self._send_garbage(inject.garbage_per_period)
        if self._on_period is not None:
            self._on_period(act)

    def _on_command(self, cmd):
        self.largest_command_nm = max(self.largest_command_nm, abs(cmd.torque))
        if self._silent:
            self.injected.commands_unheard += 1
            return
        if cmd.fault_reset and self.state == DriveState.FAULT:
            self.fault_code = FaultCode.NONE
            self._set_state(DriveState.DISABLED)
            self.endpoint.send_fault_emcy(FaultCode.NONE)
        if self.state == DriveState.FAULT:
            return
        self._since_command = 0
        self._command_wall_s = time.monotonic()
        if cmd.enable:
            limit = self.config.tau_m_max_nm
            self._torque_nm = min(max(cmd.torque, -limit), limit)
            self._set_state(DriveState.ENABLED)
        else:
            self._torque_nm = 0.0
            self._set_state(DriveState.DISABLED)
        if self._step_ahead:
            self._run_period(self._torque_in_force(), keep_start=True)

    def _torque_in_force(self):
        """N·m the motor gets over the next period: the command while enabled, else 0."""
        return self._torque_nm if self.state == DriveState.ENABLED else 0.0

    def _run_period(self, torque, keep_start):
        """The next period run with `torque` (N·m): the one run ahead when it had this
        torque and scenario, else run now (from where it started, if one was run ahead).

        :param keep_start: keep its start for another run (a command, see `step_ahead`);
            False at the SYNC, which ends the period
        """
        act = self.actuator
        ahead = self._ahead
        if ahead is not None:
            if ahead[0] == torque and ahead[1] is act.scenario:
                if not keep_start:
                    self._ahead = None
                return
            act.restore(ahead[2])
        self._ahead = (torque, act.scenario, act.state()) if keep_start else None
        act.step(torque)

    def _receive(self, timeout_s):
        """The next SYNC or TORQUE_CMD within `timeout_s` s, or None; a wait that ends
        with nothing runs the wall-clock watchdog."""
        event = self.endpoint.recv(timeout_s)
        if event is None and timeout_s and self.state == DriveState.ENABLED:
            # Only after a real wait: a poll (serve_pending) says nothing about the bus.
            self._check_quiet()
        return event

    def _check_quiet(self):
        """The watchdog when no SYNC counts the periods: fault after the wall-clock time."""
        cfg = self.config
        if cfg.command_timeout_s <= 0.0:
            return
        limit = max(cfg.command_timeout_s, cfg.command_timeout_cycles * self.actuator.ts_s)
        if time.monotonic() - self._command_wall_s > limit:
            self._fault(FaultCode.COMMAND_TIMEOUT)

    def _enter(self, inject):
        """Take up a new injection at the start of a period."""
        old, self._active = self._active, inject
        mode = inject.mode
        was_silent, self._silent = self._silent, mode == 'silent'
        if was_silent and not self._silent:
            # Back on the bus, as a node after a bus-off: say at once what state it is in.
            self.endpoint.send_status(int(self.state), int(self.fault_code))
        if mode == 'emcy' and (old.mode != 'emcy' or old.emcy_code != inject.emcy_code):
            self.injected.emcy_injected += 1
            self._fault(FaultCode(inject.emcy_code))
        if mode == 'stale' and old.mode != 'stale':
            self._stale_counter = self._last_counter
        if mode == 'garbage' and (old.mode != 'garbage' or old.seed != inject.seed):
            self._rng = random.Random(inject.seed)  # the same garbage for the same seed
            self._garbage_k = 0

    def _send_garbage(self, count):
        """`count` random frames through the transport; odd ones on this node's reply ids
        with a payload of the right length, even ones with a random id and length."""
        rng = self._rng
        send = self.endpoint.transport.try_send
        never = self._garbage_never
        for _ in range(count):
            self._garbage_k += 1
            if self._garbage_k & 1:
                arbitration_id, length = rng.choice(self._garbage_own)
            else:
                arbitration_id = rng.randrange(0x800)
                while arbitration_id in never:
                    arbitration_id = rng.randrange(0x800)
                length = rng.randrange(9)
            if send(arbitration_id, rng.randbytes(length)):
                self.injected.garbage_sent += 1

    def _set_state(self, state):
        if state != self.state:
            self.state = state
            if not self._silent:
                self.endpoint.send_status(int(state), int(self.fault_code))

    def _fault(self, code):
        self.fault_code = code
        self._torque_nm = 0.0
        if not self._silent:
            self.endpoint.send_fault_emcy(code)
        self._set_state(DriveState.FAULT)
