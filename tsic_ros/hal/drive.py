"""Controller side of one joint on the bus: SYNC, collect the replies, send the torque.

One control cycle (SPEC §5)::

    link.send_sync()                 # SYNC with the next rolling counter
    result = link.collect(timeout_s)  # FEEDBACK (+ TORQUE_SENSOR) carrying that counter
    ...                               # control law
    link.send_torque(tau_nm, enable=True)

Inside the loop nothing here raises for what the bus does: unknown ids, wrong lengths,
frames that fail their end-to-end CRC (:mod:`~tsic_ros.hal.e2e`), stale or duplicate
replies, encoder steps no joint makes in one cycle, send and receive failures are counted
and ignored, and a missing reply shows in the result (``missed_cycles`` / ``timed_out``).

The motor encoder travels as a 24-bit register that wraps: the link counts its turns from
the steps between cycles, so ``motor_counts`` is multi-turn. What still raises
is a programming error: a closed transport (TransportError) or a torque that cannot be
encoded (FrameError: NaN or beyond the signal range; saturate before sending).
"""

import time
from typing import Callable, Dict, NamedTuple, Optional, Tuple, Union

from tsic_ros.exceptions import ConfigError, FrameError, TransportError
from tsic_ros.hal import codec, e2e
from tsic_ros.hal.codec import Kind
from tsic_ros.hal.faults import EMCY_FOR_FAULT, DriveState, FaultCode
from tsic_ros.hal.transport import CanTransport, Counters, Frame

_STATES = frozenset(int(state) for state in DriveState)
_FAULTS = frozenset(int(code) for code in FaultCode)
# Every SYNC payload precomputed: the loop's SYNC costs no encoding at all.
_SYNC_DATA = tuple(e2e.protect(codec.SYNC_ID, codec.encode_sync(counter))
                   for counter in range(256))
_MOTOR_SPAN = codec.MOTOR_POS_SPAN
_MOTOR_HALF = codec.MOTOR_POS_SPAN // 2


class CycleResult(NamedTuple):
    """What one :meth:`DriveLink.collect` found for the current counter."""

    counter: int
    """The SYNC counter of this cycle."""
    motor_counts: Optional[int]
    """Motor encoder, counts, multi-turn; None if FEEDBACK did not arrive in time."""
    load_counts: Optional[int]
    """Load encoder, counts; None if FEEDBACK did not arrive in time."""
    sensor_torque_nm: Optional[float]
    """Reference torque sensor, Nm (load side); None if missing or its status is not ok."""
    sensor_status: Optional[int]
    """TORQUE_SENSOR status (0 ok); None if the frame did not arrive."""
    missed_cycles: int
    """Consecutive cycles without FEEDBACK, this one included (0 when it arrived)."""
    timed_out: bool
    """missed_cycles ≥ max_missed_cycles: the drive is to be considered lost."""
    drive_state: Optional[int]
    """Last DRIVE_STATUS state (a DriveState when known; FAULT after an EMCY); None: none yet."""
    fault_code: int
    """Last fault code seen in DRIVE_STATUS or EMCY (0 none)."""
    status_stale: bool
    """No DRIVE_STATUS for more than max_status_age_cycles (False when not supervised)."""
    stale_cycles: int = 0
    """Consecutive cycles, this one included, whose only FEEDBACK carried another counter
    (a drive answering late, or repeating an old SYNC); 0 once a current one came."""

    @property
    def feedback_ok(self) -> bool:
        """True when both encoder readings of this cycle arrived."""
        return self.motor_counts is not None

    @property
    def sensor_ok(self) -> bool:
        """True when a valid torque-sensor reading of this cycle arrived."""
        return self.sensor_torque_nm is not None


class LinkCounters(Counters):
    """Protocol-level counters of a :class:`DriveLink` (bus-level ones: transport)."""

    __slots__ = ('cycles', 'feedback_missed', 'sensor_missed', 'stale', 'duplicate',
                 'foreign', 'status_frames', 'heartbeat_gaps', 'emcy_frames', 'timeouts',
                 'send_failures', 'recv_errors', 'invalid', 'crc_errors', 'implausible')



def _check_count(name: str, value: object) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ConfigError(f'{name}: {value!r} is not an integer >= 1')


def _status_valid(status: codec.DriveStatus) -> bool:
    """A DRIVE_STATUS the contract allows: a known state and fault code, and a fault code
    exactly when the state is FAULT (hw/tsic.dbc's value tables)."""
    if status.state not in _STATES or status.fault_code not in _FAULTS:
        return False
    return (status.state == DriveState.FAULT) == (status.fault_code != FaultCode.NONE)


def _emcy_valid(emcy: codec.Emcy) -> bool:
    """An EMCY whose error code and register are the ones its fault code goes with
    (faults.EMCY_FOR_FAULT): 24 bits a random payload must all get right."""
    info = EMCY_FOR_FAULT.get(emcy.fault_code) if emcy.fault_code in _FAULTS else None
    return (info is not None and emcy.error_code == info.error_code
            and emcy.error_register == info.error_register)


def _state(value: int) -> Union[DriveState, int]:
    try:
        return DriveState(value)
    except ValueError:
        return value  # a state this side does not know: kept raw, shown in diagnostics


class DriveLink:
    """The controller's end of the link to the drive (and torque sensor) of node N.

    :param transport: an open :class:`CanTransport`, used by this link only.
    :param node_id: node id N, 1..31.
    :param max_missed_cycles: consecutive cycles without FEEDBACK that make ``timed_out``.
    :param expect_sensor: wait for TORQUE_SENSOR as well as FEEDBACK in :meth:`collect`
        (False on hardware without the reference sensor).
    :param max_status_age_cycles: supervise the heartbeat: ``status_stale`` when no
        DRIVE_STATUS arrived for more than this many cycles (None: not supervised).
        Counted in cycles, not seconds, so it holds in lockstep simulation too.
    :param on_sent: called (no arguments) after every frame this link sends: the drive end
        of an in-process bus (``VirtualDrive.serve_pending``) answers there, in this
        thread, so a lockstep cycle needs no hand-off to another thread. None on a real bus.
    :param max_step_counts: ``(motor, load)``: the largest step of each encoder, counts per
        cycle, that is believed (``EncoderConfig.max_step_counts``); a FEEDBACK beyond it
        counts as ``implausible`` and as a missed reply, and the next step is measured from
        it, so that a real jump (a slipping encoder) is believed one cycle later and left
        to the loop's encoder agreement check. None: not checked.
    :raises ConfigError: for an invalid node id or limits.
    """

    def __init__(self, transport: CanTransport, node_id: int, *, max_missed_cycles: int = 3,
                 expect_sensor: bool = True,
                 max_status_age_cycles: Optional[int] = None,
                 on_sent: Optional[Callable[[], object]] = None,
                 max_step_counts: Optional[Tuple[int, int]] = None) -> None:
        codec.check_node_id(node_id)
        _check_count('max_missed_cycles', max_missed_cycles)
        if max_status_age_cycles is not None:
            _check_count('max_status_age_cycles', max_status_age_cycles)
        if max_step_counts is not None:
            _check_count('max_step_counts[0] (motor)', max_step_counts[0])
            _check_count('max_step_counts[1] (load)', max_step_counts[1])
            if max_step_counts[0] >= _MOTOR_HALF:
                raise ConfigError(
                    f'max_step_counts[0] (motor): {max_step_counts[0]} counts a cycle cannot '
                    f'be told from a wrap of the 24-bit register (< {_MOTOR_HALF})')
        self._max_step = max_step_counts
        self.transport = transport
        self.node_id = node_id
        self.counters = LinkCounters()
        self._max_missed = max_missed_cycles
        self._expect_sensor = bool(expect_sensor)
        self._max_status_age = max_status_age_cycles
        self._on_sent = on_sent
        self._ids = dict(codec.node_table(node_id))  # plain dict: the fastest lookup
        self._cmd_id = codec.torque_cmd_id(node_id)
        self._counter = 0xFF  # so that the first SYNC carries 0
        self._missed = 0
        self._status_age = 0 if max_status_age_cycles is None else max_status_age_cycles + 1
        self.state: Optional[Union[DriveState, int]] = None
        """Last known drive state (None until the first DRIVE_STATUS or EMCY)."""
        self.fault_code = 0
        """Last fault code from DRIVE_STATUS or EMCY (0 none)."""
        self.heartbeat: Optional[int] = None
        """Last DRIVE_STATUS heartbeat counter."""
        self._pending_fault: Optional[int] = None
        self._motor_raw: Optional[int] = None  # last FEEDBACK's register values
        self._load_raw = 0
        self._motor = 0  # multi-turn motor counts of that FEEDBACK
        self._since_feedback = 0  # cycles since that FEEDBACK
        self._stale_cycles = 0
        self.last_emcy: Optional[codec.Emcy] = None
        """Last EMCY frame of this node (``counters.emcy_frames`` counts them)."""

    # --- cycle ----------------------------------------------------------------------------

    @property
    def counter(self) -> int:
        """Counter of the current cycle (the last SYNC sent or followed)."""
        return self._counter

    @property
    def missed_cycles(self) -> int:
        """Consecutive cycles without FEEDBACK."""
        return self._missed

    @property
    def timed_out(self) -> bool:
        """missed_cycles ≥ max_missed_cycles (not latched: clears with the next FEEDBACK)."""
        return self._missed >= self._max_missed

    def send_sync(self) -> bool:
        """Start a cycle: advance the rolling counter and send SYNC.

        :return: False if the frame could not be sent (counted; the cycle will miss).
        :raises TransportError: only if the transport is closed.
        """
        counter = (self._counter + 1) & 0xFF
        self._counter = counter
        return self._send(codec.SYNC_ID, _SYNC_DATA[counter])

    def follow_sync(self, counter: int) -> None:
        """Start a cycle whose SYNC someone else sent (several joints, one SYNC master).

        :param counter: the counter of that SYNC, 0..255.
        :raises FrameError: for a counter out of range.
        """
        if isinstance(counter, bool) or not isinstance(counter, int) or not 0 <= counter <= 255:
            raise FrameError(f'SYNC.counter = {counter!r} is outside [0, 255]')
        self._counter = counter

    def collect(self, timeout_s: float) -> CycleResult:
        """Gather this cycle's replies, waiting at most ``timeout_s`` seconds.

        Returns as soon as FEEDBACK (and TORQUE_SENSOR, if expected) with the current counter
        are in. Replies with another counter are stale (counted, dropped); DRIVE_STATUS and
        EMCY update :attr:`state` / :attr:`fault_code`; everything else is counted, ignored.

        :param timeout_s: s, from now (for example a fraction of the control period).
        :raises TransportError: only if the transport is closed.
        """
        counter = self._counter
        counters = self.counters
        recv = self.transport.recv
        expect_sensor = self._expect_sensor
        feedback = sensor = None
        stale_feedback = False
        deadline = time.monotonic() + timeout_s
        remaining = timeout_s
        while True:
            try:
                frame = recv(remaining)
            except TransportError:
                if self.transport.closed:
                    raise
                counters.recv_errors += 1
                break
            if frame is None:
                break
            reply = self._handle(frame)
            if reply is not None:
                if reply.counter != counter:
                    counters.stale += 1
                    stale_feedback = stale_feedback or type(reply) is codec.Feedback
                elif type(reply) is codec.Feedback:
                    if feedback is None:
                        feedback = reply
                    else:
                        counters.duplicate += 1
                elif sensor is None:
                    sensor = reply
                else:
                    counters.duplicate += 1
                if feedback is not None and (sensor is not None or not expect_sensor):
                    break
            remaining = deadline - time.monotonic()
        return self._finish(counter, feedback, sensor, stale_feedback)

    def poll(self) -> None:
        """Read every frame already received without waiting (between cycles, when idle).

        Keeps drive state, heartbeat and EMCY current while no cycle runs; replies that
        turn up here are late, so they count as stale.

        :raises TransportError: only if the transport is closed.
        """
        while True:
            try:
                frame = self.transport.recv(0.0)
            except TransportError:
                if self.transport.closed:
                    raise
                self.counters.recv_errors += 1
                return
            if frame is None:
                return
            if self._handle(frame) is not None:
                self.counters.stale += 1

    def send_torque(self, torque_nm: float, enable: bool = True,
                    fault_reset: bool = False) -> bool:
        """Send TORQUE_CMD for the current cycle's counter.

        :param torque_nm: motor-side torque command, Nm (saturate it first).
        :param enable: power stage on; False disables the drive (torque ignored by it).
        :param fault_reset: ask the drive to clear a latched fault.
        :return: False if the frame could not be sent (counted).
        :raises FrameError: if the torque cannot be encoded (NaN, beyond ±2147 Nm).
        :raises TransportError: only if the transport is closed.
        """
        data = codec.encode_torque_cmd(self._counter, torque_nm, enable, fault_reset)
        return self._send(self._cmd_id, e2e.protect(self._cmd_id, data))

    def disable(self) -> bool:
        """Send a zero-torque, disabling TORQUE_CMD (deactivate / safe stop)."""
        return self.send_torque(0.0, enable=False)

    def reset_fault(self) -> bool:
        """Send a zero-torque, disabling TORQUE_CMD with the fault_reset bit set."""
        return self.send_torque(0.0, enable=False, fault_reset=True)

    def diagnostics(self) -> Dict[str, object]:
        """Link and transport counters and drive state, flat, for /diagnostics."""
        values: Dict[str, object] = dict(self.counters.as_dict())
        values.update(self.transport.counters.as_dict())
        values.update(
            node_id=self.node_id, counter=self._counter, missed_cycles=self._missed,
            timed_out=self.timed_out, heartbeat=self.heartbeat, fault_code=self.fault_code,
            state=getattr(self.state, 'name', self.state))
        return values

    # --- internals -------------------------------------------------------------------------

    def _send(self, arbitration_id: int, data: bytes) -> bool:
        """Send a sealed frame (e2e.protect)."""
        if self.transport.try_send(arbitration_id, data):
            if self._on_sent is not None:
                self._on_sent()
            return True
        self.counters.send_failures += 1
        return False

    def _handle(self, frame: Frame) -> Optional[Union[codec.Feedback, codec.TorqueSensor]]:
        """Process one frame; return it decoded if it is a FEEDBACK / TORQUE_SENSOR reply."""
        fid = frame.arbitration_id
        kind = self._ids.get(fid)
        data = frame.data
        if kind is not None:
            verdict = e2e.check(fid, data)
            if verdict == e2e.BAD_DLC:
                self.transport.counters.bad_dlc += 1
                return None
            if verdict == e2e.BAD_CRC:
                self.counters.crc_errors += 1  # forged, corrupted or misrouted: not believed
                return None
        try:
            if kind is Kind.FEEDBACK:
                return codec.decode_feedback(data)
            if kind is Kind.TORQUE_SENSOR:
                return codec.decode_torque_sensor(data)
            if kind is Kind.DRIVE_STATUS:
                self._on_status(codec.decode_drive_status(data))
            elif kind is Kind.EMCY:
                self._on_emcy(codec.decode_emcy(data))
            elif kind is None and codec.identify(frame.arbitration_id) is None:
                self.transport.counters.unknown_id += 1
            else:
                # Another node's frame, or a SYNC / TORQUE_CMD of another master.
                self.counters.foreign += 1
        except FrameError:
            self.transport.counters.bad_dlc += 1
        return None

    def _on_status(self, status: codec.DriveStatus) -> None:
        self.counters.status_frames += 1
        if not _status_valid(status):
            # Not in the contract (a forged or corrupted frame): counted, never acted on.
            self.counters.invalid += 1
            return
        in_turn = self.heartbeat is None or status.heartbeat == (self.heartbeat + 1) & 0xFF
        if not in_turn:
            self.counters.heartbeat_gaps += 1
        self.heartbeat = status.heartbeat
        if status.state == DriveState.FAULT and self.state != DriveState.FAULT:
            # A drive enters FAULT with an EMCY; without one, only a second FAULT heartbeat
            # in turn confirms it (a drive that faulted while off the bus): a random frame
            # on this id is a valid FAULT one time in ~110, in turn one time in ~28 000.
            emcy = self.last_emcy
            confirmed = ((emcy is not None and emcy.fault_code == status.fault_code)
                         or (in_turn and self._pending_fault == status.fault_code))
            self._pending_fault = status.fault_code
            if not confirmed:
                self._status_age = 0
                return
        self._pending_fault = None
        self.state = _state(status.state)
        self.fault_code = status.fault_code
        self._status_age = 0

    def _on_emcy(self, emcy: codec.Emcy) -> None:
        self.counters.emcy_frames += 1
        if not _emcy_valid(emcy):
            self.counters.invalid += 1
            return
        self.last_emcy = emcy
        if emcy.error_code != 0:
            # The drive enters FAULT with the EMCY; its DRIVE_STATUS follows and confirms.
            self.state = DriveState.FAULT
            self.fault_code = emcy.fault_code

    def _finish(self, counter: int, feedback: Optional[codec.Feedback],
                sensor: Optional[codec.TorqueSensor], stale_feedback: bool) -> CycleResult:
        counters = self.counters
        counters.cycles += 1
        self._since_feedback += 1
        if feedback is not None and not self._believe(feedback):
            feedback = None
        if feedback is None:
            self._stale_cycles = self._stale_cycles + 1 if stale_feedback else 0
            counters.feedback_missed += 1
            self._missed += 1
            if self._missed == self._max_missed:
                counters.timeouts += 1
            motor = load = None
        else:
            self._missed = self._stale_cycles = 0
            motor, load = self._motor, feedback.load_pos
        if sensor is None:
            if self._expect_sensor:
                counters.sensor_missed += 1
            sensor_torque = sensor_status = None
        else:
            sensor_status = sensor.status
            sensor_torque = sensor.torque if sensor_status == 0 else None
        stale = False
        if self._max_status_age is not None:
            self._status_age += 1
            stale = self._status_age > self._max_status_age
        return CycleResult(counter, motor, load, sensor_torque, sensor_status, self._missed,
                           self._missed >= self._max_missed, self.state, self.fault_code,
                           stale, self._stale_cycles)

    def _believe(self, feedback: codec.Feedback) -> bool:
        """Count the motor's turns; False for a step no joint makes (counted, not believed).

        Each step is measured from the last FEEDBACK received, believed or not, and may be
        as many cycles' worth as have passed since it.
        """
        raw, load = feedback.motor_pos, feedback.load_pos
        last = self._motor_raw
        if last is None:
            self._motor_raw, self._load_raw, self._motor = raw, load, raw
            self._since_feedback = 0
            return True
        step = (raw - last + _MOTOR_HALF) % _MOTOR_SPAN - _MOTOR_HALF  # the shortest way
        load_step = load - self._load_raw
        cycles = self._since_feedback
        self._motor_raw, self._load_raw = raw, load
        self._motor += step
        self._since_feedback = 0
        limits = self._max_step
        if limits is not None and (abs(step) > limits[0] * cycles
                                   or abs(load_step) > limits[1] * cycles):
            self.counters.implausible += 1
            return False
        return True
