"""CAN transport over python-can: open any interface, send and receive raw frames, count.

The transport knows nothing of the contract's messages: it moves (arbitration id, data)
pairs and keeps the bus-level counters that diagnostics report. The protocol endpoints
above it (``drive.DriveLink``, ``device.DeviceEndpoint``) classify frames and add to its
``unknown_id`` / ``bad_dlc`` counters, so one object holds every bus-level count.

It also follows the CAN controller's error state (:class:`BusState`, ISO 11898-1 fault
confinement) from the error frames the interface reports. SocketCAN sends them as frames
with ``CAN_ERR_FLAG`` (linux/can/error.h): the error class in the id, the details in the
data; python-can's socketcan backend asks for all of them (``CAN_RAW_ERR_FILTER`` =
``CAN_ERR_MASK``) unless it is opened with ``ignore_rx_error_frames=True``, and hands them
up as ``can.Message(is_error_frame=True)`` with the class in ``arbitration_id``. The
kernel's ``can_change_state`` reports every change of state: ``CAN_ERR_BUSOFF``; else
``CAN_ERR_CRTL`` with the warning / passive / active flags of the worse direction in
``data[1]``; ``CAN_ERR_RESTARTED`` after a restart from bus-off. The latest report is the
state (:func:`bus_state_of`).

On ``udp_multicast`` it reads and writes python-can's datagrams on the bus's socket itself
and drops its own looped-back frames before decoding them (:mod:`~tsic_ros.hal.udp_wire`),
so that every interface hands up only the other nodes' frames.

Not thread-safe: one transport per thread (on ``virtual`` and ``socketcan`` every open bus
sees every frame the others send, so each endpoint opens its own).
"""

import time
from enum import IntEnum
from typing import Any, Dict, List, NamedTuple, Optional

import can

from tsic_ros.exceptions import TransportError
from tsic_ros.hal import udp_wire

# What python-can and its backends raise on open / read / write; wrapped in TransportError.
_CAN_ERRORS = (can.CanError, OSError, ValueError, TypeError, NotImplementedError,
               ImportError, AttributeError)
# ... and what the udp_multicast wire raises on a datagram that is no frame.
_WIRE_ERRORS = _CAN_ERRORS + udp_wire.DATAGRAM_ERRORS


# linux/can/error.h: the error class, in the id of an error frame ...
CAN_ERR_MASK = 0x1FFFFFFF
CAN_ERR_TX_TIMEOUT = 0x001
CAN_ERR_LOSTARB = 0x002
CAN_ERR_CRTL = 0x004
CAN_ERR_PROT = 0x008
CAN_ERR_TRX = 0x010
CAN_ERR_ACK = 0x020
CAN_ERR_BUSOFF = 0x040
CAN_ERR_BUSERROR = 0x080
CAN_ERR_RESTARTED = 0x100
CAN_ERR_CNT = 0x200
# ... and the controller's state in data[1] of a CAN_ERR_CRTL one.
CAN_ERR_CRTL_RX_OVERFLOW = 0x01
CAN_ERR_CRTL_TX_OVERFLOW = 0x02
CAN_ERR_CRTL_RX_WARNING = 0x04
CAN_ERR_CRTL_TX_WARNING = 0x08
CAN_ERR_CRTL_RX_PASSIVE = 0x10
CAN_ERR_CRTL_TX_PASSIVE = 0x20
CAN_ERR_CRTL_ACTIVE = 0x40
_PASSIVE = CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE
_WARNING = CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING


class BusState(IntEnum):
    """The CAN controller's error state, worst last (ISO 11898-1 fault confinement).

    ERROR_WARNING: an error counter reached 96 (a noisy bus; the node takes part as
    before). ERROR_PASSIVE: one reached 128 (the node may no longer flag the errors it
    sees, and waits before it sends; alone on a bus, no acknowledgement, it stays here).
    BUS_OFF: the transmit counter passed 255; the controller is off the bus until it is
    restarted (``ip link set can0 type can restart`` or ``restart-ms``).
    """

    ERROR_ACTIVE = 0
    ERROR_WARNING = 1
    ERROR_PASSIVE = 2
    BUS_OFF = 3


def bus_state_of(error_class: int, data: bytes) -> Optional[BusState]:
    """The state an error frame reports, None if it reports none (a bus error alone).

    :param error_class: the frame's id (CAN_ERR_* bits; the flags above them are ignored).
    :param data: its payload (``data[1]``: CAN_ERR_CRTL_* bits).
    """
    if error_class & CAN_ERR_BUSOFF:
        return BusState.BUS_OFF  # worst first: a frame that says two things is believed worst
    if error_class & CAN_ERR_CRTL and len(data) > 1:
        flags = data[1]
        if flags & _PASSIVE:
            return BusState.ERROR_PASSIVE
        if flags & _WARNING:
            return BusState.ERROR_WARNING
        if flags & CAN_ERR_CRTL_ACTIVE:
            return BusState.ERROR_ACTIVE
    if error_class & CAN_ERR_RESTARTED:
        return BusState.ERROR_ACTIVE
    return None


def error_frame(error_class: int, crtl: int = 0, tx_errors: Optional[int] = None,
                rx_errors: Optional[int] = None) -> can.Message:
    """An error frame as SocketCAN reports it (a peer bus sends it in tests and rigs).

    :param error_class: CAN_ERR_* bits (the id).
    :param crtl: CAN_ERR_CRTL_* bits (``data[1]``).
    :param tx_errors: the transmit error counter, 0..255 (``data[6]``, with CAN_ERR_CNT).
    :param rx_errors: the receive error counter (``data[7]``).
    """
    data = bytearray(8)
    data[1] = crtl
    if tx_errors is not None or rx_errors is not None:
        error_class |= CAN_ERR_CNT
        data[6], data[7] = tx_errors or 0, rx_errors or 0
    # As python-can's socketcan backend hands them up: the class in an 11-bit id (every
    # CAN_ERR_* class fits in it).
    return can.Message(arbitration_id=error_class, is_error_frame=True,
                       is_extended_id=False, data=data)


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

    def as_dict(self) -> Dict[str, Any]:
        """Snapshot for diagnostics."""
        return {name: getattr(self, name) for name in self.__slots__}

    def __repr__(self) -> str:
        return f'{type(self).__name__}({self.as_dict()})'


class TransportCounters(Counters):
    """Bus-level counters (monotonic since the transport was opened), and the bus state."""

    __slots__ = ('tx', 'rx', 'tx_errors', 'rx_errors', 'error_frames', 'unknown_id',
                 'bad_dlc', 'error_warning', 'error_passive', 'bus_off', 'bus_state',
                 'tx_error_counter', 'rx_error_counter')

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
        """CAN error frames reported by the interface (bus errors, state changes)."""
        self.unknown_id = 0
        """Frames whose id is not in the contract (extended / remote frames included)."""
        self.bad_dlc = 0
        """Frames of a known id with a wrong data length."""
        self.error_warning = 0
        """Times the controller went error-warning (from error-active)."""
        self.error_passive = 0
        """Times it went error-passive (from a better state)."""
        self.bus_off = 0
        """Times it went bus-off."""
        # Not counts: the state now and the controller's error counters last reported.
        self.bus_state = BusState.ERROR_ACTIVE
        """The controller's error state (its name in :meth:`as_dict`)."""
        self.tx_error_counter = 0
        """The controller's transmit error counter, as last reported (CAN_ERR_CNT)."""
        self.rx_error_counter = 0
        """Its receive error counter."""

    def as_dict(self) -> Dict[str, Any]:
        """Snapshot for diagnostics (the bus state by name)."""
        values: Dict[str, Any] = super().as_dict()
        values['bus_state'] = self.bus_state.name
        return values


def open_bus(interface: str, channel: Any, **bus_kwargs: Any) -> can.BusABC:
    """A python-can bus, its config files ignored (the same arguments open the same bus
    on every machine).

    :raises TransportError: if it cannot be opened, naming interface, channel and port,
        and what the socket said: python-can's own message ("could not create or configure
        socket") leaves out the OSError it comes from, such as a port in use.
    """
    try:
        return can.Bus(interface=interface, channel=channel, ignore_config=True, **bus_kwargs)
    except _CAN_ERRORS as exc:
        where = f'{interface}:{channel}'
        if 'port' in bus_kwargs:
            where += f' (port {bus_kwargs["port"]})'
        why = str(exc) or exc.__class__.__name__
        cause = exc.__cause__
        if cause is not None and str(cause) not in why:
            why += f' ({cause})'
        raise TransportError(f'cannot open CAN bus {where}: {why}') from exc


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
        self._bus: Optional[can.BusABC] = open_bus(interface, channel, **bus_kwargs)
        self._wire = None
        # udp_multicast: the frames on python-can's socket without python-can, and this
        # transport's own frames dropped (hal.udp_wire). Not where a subclass hooks the
        # backend (the tests' failing buses): that goes through python-can, as before.
        cls = type(self)
        if (interface == 'udp_multicast' and 'can_filters' not in bus_kwargs
                and cls._send_backend is _SEND_BACKEND and cls._recv_backend is _RECV_BACKEND):
            try:
                self._wire = udp_wire.UdpWire(self._bus.fileno(), channel)
            except OSError as exc:
                self.close()
                raise TransportError(f'cannot open CAN bus {self.name}: {exc}') from exc

    @property
    def wire(self) -> Optional['udp_wire.UdpWire']:
        """The lean udp_multicast wire this transport reads and writes on python-can's
        socket (:mod:`~tsic_ros.hal.udp_wire`), or None: python-can's own path (another
        interface, receive filters, or a subclass's backend hooks)."""
        return self._wire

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

    @property
    def bus_state(self) -> BusState:
        """The CAN controller's error state, from the error frames received so far
        (ERROR_ACTIVE until one says otherwise; an interface that reports none, such as
        ``virtual`` or ``udp_multicast``, stays there)."""
        return self.counters.bus_state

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
            wire = self._wire
            if wire is not None and type(arbitration_id) is int \
                    and 0 <= arbitration_id <= 0x7FF and len(data) <= 8:
                wire.send(arbitration_id, data)
            else:  # python-can checks (and refuses) what the wire was not given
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

        Error frames are counted (``error_frames``) and update :attr:`bus_state`;
        extended-id or remote frames are counted as ``unknown_id``; neither is returned,
        and the wait goes on until the deadline.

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
        receive = self._recv_backend if self._wire is None else self._wire.recv
        while True:
            try:
                message = receive(timeout_s)
            except _WIRE_ERRORS as exc:
                self.counters.rx_errors += 1
                raise TransportError(f'CAN bus {self.name}: receive failed: {exc}') from exc
            if message is None:
                return None
            if not (message.is_error_frame or message.is_extended_id
                    or message.is_remote_frame):
                self.counters.rx += 1
                return Frame(message.arbitration_id, bytes(message.data), message.timestamp)
            if message.is_error_frame:
                self._on_error_frame(message)
            else:
                self.counters.unknown_id += 1
            # Rare path: keep waiting for a data frame, but not beyond the caller's deadline.
            if deadline is not None:
                timeout_s = max(0.0, deadline - time.monotonic())

    def _on_error_frame(self, message: can.Message) -> None:
        counters = self.counters
        counters.error_frames += 1
        error_class, data = message.arbitration_id & CAN_ERR_MASK, message.data
        if error_class & CAN_ERR_CNT and len(data) == 8:
            counters.tx_error_counter, counters.rx_error_counter = data[6], data[7]
        state = bus_state_of(error_class, data)
        if state is None or state == counters.bus_state:
            return
        if state > counters.bus_state:  # entries into a worse state are counted
            if state == BusState.ERROR_WARNING:
                counters.error_warning += 1
            elif state == BusState.ERROR_PASSIVE:
                counters.error_passive += 1
            else:
                counters.bus_off += 1
        counters.bus_state = state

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
        wire, self._wire = getattr(self, '_wire', None), None
        if wire is not None:
            wire.close()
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


_SEND_BACKEND = CanTransport._send_backend
_RECV_BACKEND = CanTransport._recv_backend
