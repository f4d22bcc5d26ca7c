"""CAN transport over python-can: open any interface, send and receive raw frames, count.

The transport knows nothing of the contract's messages: it moves (arbitration id, data)
pairs and keeps the bus-level counters that diagnostics report. The protocol endpoints
above it (``drive.DriveLink``, ``device.DeviceEndpoint``) classify frames and add to its
``unknown_id`` / ``bad_dlc`` counters, so one object holds every bus-level count.

Not thread-safe: one transport per thread (on ``virtual`` and ``socketcan`` every open bus
sees every frame the others send, so each endpoint opens its own).
"""

import time
from typing import Any, Dict, List, NamedTuple, Optional

import can

from tsic_ros.exceptions import TransportError

# What python-can and its backends raise on open / read / write; wrapped in TransportError.
_CAN_ERRORS = (can.CanError, OSError, ValueError, TypeError, NotImplementedError,
               ImportError, AttributeError)


class Frame(NamedTuple):
    """One received data frame (classical CAN, 11-bit id)."""

    arbitration_id: int
    data: bytes
    timestamp: float
    """Reception time, s, as python-can stamps it (interface clock; often epoch)."""


class Counters:
    """Integer counters named by ``__slots__``, all zero at start (subclass and list them)."""

    __slots__ = ()

    def __init__(self) -> None:
        for name in self.__slots__:
            setattr(self, name, 0)

    def as_dict(self) -> Dict[str, int]:
        """Snapshot for diagnostics."""
        return {name: getattr(self, name) for name in self.__slots__}

    def __repr__(self) -> str:
        return f'{type(self).__name__}({self.as_dict()})'


class TransportCounters(Counters):
    """Bus-level counters (monotonic since the transport was opened)."""

    __slots__ = ('tx', 'rx', 'tx_errors', 'rx_errors', 'error_frames', 'unknown_id',
                 'bad_dlc')

    def __init__(self) -> None:
        self.tx = 0
        """Frames sent."""
        self.rx = 0
        """Data frames received (11-bit, not remote) and handed up."""
        self.tx_errors = 0
        """Send failures (python-can raised: queue full, bus-off, interface down)."""
        self.rx_errors = 0
        """Receive failures (python-can raised)."""
        self.error_frames = 0
        """CAN error frames reported by the interface (bus errors)."""
        self.unknown_id = 0
        """Frames whose id is not in the contract (extended / remote frames included)."""
        self.bad_dlc = 0
        """Frames of a known id with a wrong data length."""


class CanTransport:
    """A python-can bus for raw frames.

    :param interface: python-can interface name (``'socketcan'``, ``'virtual'``, ...).
    :param channel: channel of that interface (``'can0'``, ``'vcan0'``, any virtual name).
    :param send_timeout_s: how long ``send`` may wait for room in the transmit queue, s
        (0: fail at once rather than stall the control loop).
    :param bus_kwargs: passed on to :class:`can.Bus` (``bitrate``, ``can_filters``,
        ``receive_own_messages``, ...). The python-can config files are ignored, so the
        same arguments open the same bus on every machine.
    :raises TransportError: if the bus cannot be opened (message names interface/channel).
    """

    def __init__(self, interface: str, channel: Any, *, send_timeout_s: float = 0.0,
                 **bus_kwargs: Any) -> None:
        self.interface = interface
        self.channel = channel
        self.name = f'{interface}:{channel}'
        self.counters = TransportCounters()
        self._send_timeout_s = send_timeout_s
        try:
            self._bus: Optional[can.BusABC] = can.Bus(
                interface=interface, channel=channel, ignore_config=True, **bus_kwargs)
        except _CAN_ERRORS as exc:
            raise TransportError(f'cannot open CAN bus {self.name}: {exc}') from exc

    # --- backend hooks (overridden by tests to inject failures) ---------------------------

    def _send_backend(self, message: can.Message) -> None:
        self._bus.send(message, timeout=self._send_timeout_s)  # type: ignore[union-attr]

    def _recv_backend(self, timeout_s: Optional[float]) -> Optional[can.Message]:
        return self._bus.recv(timeout_s)  # type: ignore[union-attr]

    # --- public API --------------------------------------------------------------------

    @property
    def closed(self) -> bool:
        """True after :meth:`close`."""
        return self._bus is None

    def send(self, arbitration_id: int, data: bytes) -> None:
        """Send one classical data frame with an 11-bit id.

        :param arbitration_id: 0..0x7FF.
        :param data: 0..8 bytes (from the codec).
        :raises TransportError: if the transport is closed or python-can fails to send
            (counted in ``tx_errors``).
        """
        if self._bus is None:
            raise TransportError(f'CAN bus {self.name} is closed')
        try:
            message = can.Message(arbitration_id=arbitration_id, data=data,
                                  is_extended_id=False, check=True)
            self._send_backend(message)
        except _CAN_ERRORS as exc:
            self.counters.tx_errors += 1
            ident = (f'0x{arbitration_id:03X}' if isinstance(arbitration_id, int)
                     else repr(arbitration_id))
            raise TransportError(f'CAN bus {self.name}: sending id {ident} failed: {exc}') \
                from exc
        self.counters.tx += 1

    def try_send(self, arbitration_id: int, data: bytes) -> bool:
        """:meth:`send` for the control loop: a failure is counted and reported, not raised.

        :return: False if python-can failed to send (counted in ``tx_errors``).
        :raises TransportError: only if the transport is closed.
        """
        try:
            self.send(arbitration_id, data)
        except TransportError:
            if self._bus is None:
                raise
            return False
        return True

    def recv(self, timeout_s: Optional[float] = 0.0) -> Optional[Frame]:
        """Next data frame, waiting at most ``timeout_s`` seconds (0: do not block).

        Error frames are counted (``error_frames``) and extended-id or remote frames counted
        as ``unknown_id``; neither is returned, and the wait goes on until the deadline.

        :param timeout_s: s; 0 (or less) polls, None waits for ever.
        :return: the frame, or None when the time is up.
        :raises TransportError: if the transport is closed or python-can fails to read.
        """
        if self._bus is None:
            raise TransportError(f'CAN bus {self.name} is closed')
        # The deadline is only needed when frames have to be skipped: cheap for a poll.
        deadline = None
        if timeout_s is not None:
            if timeout_s > 0.0:
                deadline = time.monotonic() + timeout_s
            else:
                timeout_s = 0.0  # a late caller's negative remainder means poll
        while True:
            try:
                message = self._recv_backend(timeout_s)
            except _CAN_ERRORS as exc:
                self.counters.rx_errors += 1
                raise TransportError(f'CAN bus {self.name}: receive failed: {exc}') from exc
            if message is None:
                return None
            if not (message.is_error_frame or message.is_extended_id
                    or message.is_remote_frame):
                self.counters.rx += 1
                return Frame(message.arbitration_id, bytes(message.data), message.timestamp)
            if message.is_error_frame:
                self.counters.error_frames += 1
            else:
                self.counters.unknown_id += 1
            # Rare path: keep waiting for a data frame, but not beyond the caller's deadline.
            if deadline is not None:
                timeout_s = max(0.0, deadline - time.monotonic())

    def drain(self, max_frames: int = 64) -> List[Frame]:
        """All frames already received, without blocking (at most ``max_frames``).

        :raises TransportError: as :meth:`recv`.
        """
        frames = []
        recv = self.recv
        for _ in range(max_frames):
            frame = recv(0.0)
            if frame is None:
                break
            frames.append(frame)
        return frames

    def close(self) -> None:
        """Shut the bus down; calling it again does nothing."""
        bus, self._bus = self._bus, None
        if bus is not None:
            try:
                bus.shutdown()
            except _CAN_ERRORS:
                pass  # closing is best effort: the bus is unusable either way

    def __enter__(self) -> 'CanTransport':
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def __repr__(self) -> str:
        state = 'closed' if self.closed else 'open'
        return f'CanTransport({self.name!r}, {state})'
