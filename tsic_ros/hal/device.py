"""Device side of one node on the bus: what a drive and torque sensor do (virtual plant).

The endpoint turns received frames into events (:class:`~tsic_ros.hal.codec.Sync` and
:class:`~tsic_ros.hal.codec.TorqueCmd`, dispatch on ``type(event)``) and sends the
replies. The drive's behaviour (state machine, command watchdog, physics) belongs to the
caller; this is only the bus end, as robust as the controller's: unknown ids, wrong
lengths, frames that fail their end-to-end CRC (:mod:`~tsic_ros.hal.e2e`), foreign and
stale frames are counted and ignored, and send failures are counted. Every frame sent is
sealed with its CRC.

A TORQUE_CMD whose counter is not that of the last SYNC received is stale and dropped
(counted) — except a command that disables, which always gets through, so that a late
"stop" is never lost.
"""

import time
from typing import Dict, List, Optional, Union

from tsic_ros.exceptions import FrameError, TransportError
from tsic_ros.hal import codec, e2e
from tsic_ros.hal.codec import Kind
from tsic_ros.hal.faults import EMCY_FOR_FAULT, FaultCode
from tsic_ros.hal.transport import CanTransport, Counters, Frame

Event = Union[codec.Sync, codec.TorqueCmd]


class DeviceCounters(Counters):
    """Protocol-level counters of a :class:`DeviceEndpoint` (bus-level ones: transport)."""

    __slots__ = ('syncs', 'commands', 'stale_commands', 'foreign', 'feedback_sent',
                 'sensor_sent', 'status_sent', 'emcy_sent', 'send_failures', 'recv_errors',
                 'crc_errors')



class DeviceEndpoint:
    """The drive's (and torque sensor's) end of the bus for node N.

    :param transport: an open :class:`CanTransport`, used by this endpoint only.
    :param node_id: node id N, 1..31.
    :raises ConfigError: for an invalid node id.
    """

    def __init__(self, transport: CanTransport, node_id: int) -> None:
        codec.check_node_id(node_id)
        self.transport = transport
        self.node_id = node_id
        self.counters = DeviceCounters()
        self.last_sync_counter: Optional[int] = None
        """Counter of the last SYNC received (None before the first)."""
        self._ids = dict(codec.node_table(node_id))
        self._feedback_id = codec.feedback_id(node_id)
        self._sensor_id = codec.torque_sensor_id(node_id)
        self._status_id = codec.drive_status_id(node_id)
        self._emcy_id = codec.emcy_id(node_id)
        self._heartbeat = 0xFF  # so that the first DRIVE_STATUS carries 0

    # --- receiving -------------------------------------------------------------------------

    def recv(self, timeout_s: Optional[float]) -> Optional[Event]:
        """Next SYNC or TORQUE_CMD for this node, waiting at most ``timeout_s`` seconds.

        :param timeout_s: s; 0 polls, None waits for ever.
        :return: the event, or None when the time is up (or on a counted receive failure).
        :raises TransportError: only if the transport is closed.
        """
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        remaining = timeout_s
        while True:
            try:
                frame = self.transport.recv(remaining)
            except TransportError:
                if self.transport.closed:
                    raise
                self.counters.recv_errors += 1
                return None
            if frame is None:
                return None
            event = self._handle(frame)
            if event is not None:
                return event
            if deadline is not None:
                remaining = deadline - time.monotonic()

    def poll(self) -> List[Event]:
        """Every event already received, without waiting.

        :raises TransportError: only if the transport is closed.
        """
        events = []
        while True:
            event = self.recv(0.0)
            if event is None:
                return events
            events.append(event)

    # --- sending ---------------------------------------------------------------------------

    def send_feedback(self, counter: int, motor_counts: int, load_counts: int) -> bool:
        """Answer SYNC ``counter`` with both encoder readings (counts).

        :return: False if the frame could not be sent (counted).
        :raises FrameError: for a value outside its signal's range (int32 / int24 counts).
        :raises TransportError: only if the transport is closed.
        """
        data = codec.encode_feedback(counter, motor_counts, load_counts)
        if self._send(self._feedback_id, data):
            self.counters.feedback_sent += 1
            return True
        return False

    def send_torque_sensor(self, counter: int, torque_nm: float, status: int = 0) -> bool:
        """Answer SYNC ``counter`` with the torque-sensor reading (Nm, load side).

        :param status: 0 ok, nonzero fault (see faults.SensorStatus).
        :return: False if the frame could not be sent (counted).
        :raises FrameError: for a value outside its signal's range.
        :raises TransportError: only if the transport is closed.
        """
        data = codec.encode_torque_sensor(counter, status, torque_nm)
        if self._send(self._sensor_id, data):
            self.counters.sensor_sent += 1
            return True
        return False

    def send_status(self, state: int, fault_code: int = 0) -> bool:
        """Send DRIVE_STATUS (heartbeat): periodically and on every state change.

        The heartbeat counter advances by one per call (sent or not, so gaps show).

        :param state: faults.DriveState.
        :param fault_code: faults.FaultCode, 0 none.
        :return: False if the frame could not be sent (counted).
        :raises FrameError: for a value outside its signal's range.
        :raises TransportError: only if the transport is closed.
        """
        self._heartbeat = (self._heartbeat + 1) & 0xFF
        data = codec.encode_drive_status(state, fault_code, self._heartbeat)
        if self._send(self._status_id, data):
            self.counters.status_sent += 1
            return True
        return False

    def send_emcy(self, error_code: int, error_register: int, fault_code: int) -> bool:
        """Send EMCY with explicit contents (see :meth:`send_fault_emcy` for the table).

        :return: False if the frame could not be sent (counted).
        :raises FrameError: for a value outside its signal's range.
        :raises TransportError: only if the transport is closed.
        """
        data = codec.encode_emcy(error_code, error_register, fault_code)
        if self._send(self._emcy_id, data):
            self.counters.emcy_sent += 1
            return True
        return False

    def send_fault_emcy(self, fault_code: int) -> bool:
        """Send the EMCY that goes with ``fault_code`` (faults.EMCY_FOR_FAULT).

        FaultCode.NONE sends error code 0: the CANopen "error reset" EMCY. A code missing
        from the table is sent as a generic device-hardware error.

        :return: False if the frame could not be sent (counted).
        :raises FrameError: for a fault code outside 0..255.
        :raises TransportError: only if the transport is closed.
        """
        info = EMCY_FOR_FAULT.get(fault_code, EMCY_FOR_FAULT[FaultCode.HARDWARE])
        return self.send_emcy(int(info.error_code), int(info.error_register), fault_code)

    def diagnostics(self) -> Dict[str, object]:
        """Endpoint and transport counters, flat."""
        values: Dict[str, object] = dict(self.counters.as_dict())
        values.update(self.transport.counters.as_dict())
        values.update(node_id=self.node_id, last_sync_counter=self.last_sync_counter)
        return values

    # --- internals -------------------------------------------------------------------------

    def _send(self, arbitration_id: int, data: bytes) -> bool:
        if self.transport.try_send(arbitration_id, e2e.protect(arbitration_id, data)):
            return True
        self.counters.send_failures += 1
        return False

    def _handle(self, frame: Frame) -> Optional[Event]:
        fid = frame.arbitration_id
        kind = self._ids.get(fid)
        data = frame.data
        if kind is Kind.SYNC or kind is Kind.TORQUE_CMD:
            verdict = e2e.check(fid, data)
            if verdict == e2e.BAD_DLC:
                self.transport.counters.bad_dlc += 1
                return None
            if verdict == e2e.BAD_CRC:
                self.counters.crc_errors += 1  # forged, corrupted or misrouted: not obeyed
                return None
        try:
            if kind is Kind.SYNC:
                sync = codec.decode_sync(data)
                self.last_sync_counter = sync.counter
                self.counters.syncs += 1
                return sync
            if kind is Kind.TORQUE_CMD:
                command = codec.decode_torque_cmd(data)
                last = self.last_sync_counter
                if last is not None and command.counter != last and command.enable:
                    self.counters.stale_commands += 1
                    return None
                self.counters.commands += 1
                return command
        except FrameError:
            self.transport.counters.bad_dlc += 1
            return None
        if kind is None and codec.identify(frame.arbitration_id) is None:
            self.transport.counters.unknown_id += 1
        else:
            # Replies of this or other nodes (another device on the bus), other nodes' commands.
            self.counters.foreign += 1
        return None
