"""Fast frame codec of the tsic CAN contract (``hw/tsic.dbc``, SPEC §5).

The DBC is the single source of truth; this module is the hand-optimised copy used inside
the control loop (precompiled :class:`struct.Struct`, no per-signal dispatch), and
``test/test_codec.py`` proves it agrees with cantools reading the DBC, frame for frame.

Encoding is separate from sending (moteus style): ``encode_*`` functions return the 8 (or 1)
data bytes, ``decode_*`` functions take the data bytes and return a small NamedTuple whose
fields are the DBC signal names. Arbitration IDs are functions of the node id N (1..31);
SYNC is broadcast and not offset.

Rules shared by all encoders, as in the DBC: a value outside its signal's [min, max] raises
:class:`~tsic_ros.exceptions.FrameError` naming the message and signal (nothing wraps
silently); integer signals take integers only; torques are rounded to the nearest quantum
(Python ``round``, ties to even, the same as cantools). Reserved bits are sent as 0 and
ignored on reception. Decoders raise FrameError when the length (DLC) is wrong.

The last byte of every frame is its ``crc`` signal: encoders leave it 0, and
:mod:`tsic_ros.hal.e2e` seals the packed frame and checks a received one (the endpoints do
both), as AUTOSAR's E2E protection works on a PDU after packing. Decoders ignore it.
"""

import numbers
import operator
import struct
from enum import IntEnum
from types import MappingProxyType
from typing import Callable, Mapping, NamedTuple, Optional, Tuple, Union

from tsic_ros.exceptions import ConfigError, FrameError

Data = Union[bytes, bytearray, memoryview]

NODE_ID_MIN = 1
NODE_ID_MAX = 31

SYNC_ID = 0x080
FEEDBACK_BASE = 0x180
TORQUE_CMD_BASE = 0x200
TORQUE_SENSOR_BASE = 0x280
DRIVE_STATUS_BASE = 0x700
EMCY_BASE = 0x080

SENSOR_TORQUE_SCALE = 1e-5
"""TORQUE_SENSOR ``torque``: Nm per LSB (load side)."""
CMD_TORQUE_SCALE = 1e-6
"""TORQUE_CMD ``torque``: Nm per LSB (motor side)."""

# Physical ranges exactly as written in the DBC (int32 raw range times the scale).
SENSOR_TORQUE_MIN_NM = -21474.83648
SENSOR_TORQUE_MAX_NM = 21474.83647
CMD_TORQUE_MIN_NM = -2147.483648
CMD_TORQUE_MAX_NM = 2147.483647
MOTOR_POS_MIN, MOTOR_POS_MAX = -(1 << 23), (1 << 23) - 1
"""FEEDBACK ``motor_pos``: a 24-bit register that wraps (the link unwraps it, multi-turn)."""
MOTOR_POS_SPAN = MOTOR_POS_MAX - MOTOR_POS_MIN + 1
"""Counts after which the motor register wraps (2²⁴); a step of half of it is ambiguous."""
LOAD_POS_MIN, LOAD_POS_MAX = -(1 << 23), (1 << 23) - 1
DRIVE_STATE_MAX = 2

CONTROL_ENABLE = 0x01
"""TORQUE_CMD ``control`` bit 0: power stage enabled (torque applied)."""
CONTROL_FAULT_RESET = 0x02
"""TORQUE_CMD ``control`` bit 1: request to clear a latched fault."""


class Kind(IntEnum):
    """Which message of the contract a frame is; names are the DBC message names."""

    SYNC = 0
    FEEDBACK = 1
    TORQUE_SENSOR = 2
    TORQUE_CMD = 3
    DRIVE_STATUS = 4
    EMCY = 5


DLC = MappingProxyType({
    Kind.SYNC: 2, Kind.FEEDBACK: 8, Kind.TORQUE_SENSOR: 8,
    Kind.TORQUE_CMD: 8, Kind.DRIVE_STATUS: 8, Kind.EMCY: 8,
})
"""Data length of every message, bytes."""

_BASE = {
    Kind.FEEDBACK: FEEDBACK_BASE, Kind.TORQUE_SENSOR: TORQUE_SENSOR_BASE,
    Kind.TORQUE_CMD: TORQUE_CMD_BASE, Kind.DRIVE_STATUS: DRIVE_STATUS_BASE,
    Kind.EMCY: EMCY_BASE,
}


# --- arbitration ids -----------------------------------------------------------------------

def check_node_id(node_id: int) -> int:
    """Return ``node_id`` if it is a valid node id (int 1..31).

    :raises ConfigError: otherwise.
    """
    if (not isinstance(node_id, int) or isinstance(node_id, bool)
            or not NODE_ID_MIN <= node_id <= NODE_ID_MAX):
        raise ConfigError(
            f'node_id: {node_id!r} is not an integer in {NODE_ID_MIN}..{NODE_ID_MAX}')
    return node_id


def frame_id(kind: Kind, node_id: int) -> int:
    """Arbitration id (11 bit) of message ``kind`` for node ``node_id`` (SYNC: 0x080).

    :raises ConfigError: for an invalid node id.
    """
    check_node_id(node_id)
    return SYNC_ID if kind is Kind.SYNC else _BASE[kind] + node_id


def feedback_id(node_id: int) -> int:
    """FEEDBACK id, 0x180 + N."""
    return frame_id(Kind.FEEDBACK, node_id)


def torque_sensor_id(node_id: int) -> int:
    """TORQUE_SENSOR id, 0x280 + N."""
    return frame_id(Kind.TORQUE_SENSOR, node_id)


def torque_cmd_id(node_id: int) -> int:
    """TORQUE_CMD id, 0x200 + N."""
    return frame_id(Kind.TORQUE_CMD, node_id)


def drive_status_id(node_id: int) -> int:
    """DRIVE_STATUS (heartbeat) id, 0x700 + N."""
    return frame_id(Kind.DRIVE_STATUS, node_id)


def emcy_id(node_id: int) -> int:
    """EMCY id, 0x080 + N."""
    return frame_id(Kind.EMCY, node_id)


_NODE_TABLES = {
    node: MappingProxyType({frame_id(kind, node): kind for kind in Kind})
    for node in range(NODE_ID_MIN, NODE_ID_MAX + 1)
}
_ALL_IDS = {SYNC_ID: (Kind.SYNC, 0)}
for _node, _table in _NODE_TABLES.items():
    _ALL_IDS.update({fid: (kind, _node) for fid, kind in _table.items() if kind is not Kind.SYNC})


def node_table(node_id: int) -> Mapping[int, Kind]:
    """Read-only map arbitration id → :class:`Kind` of the frames of one node (and SYNC).

    :raises ConfigError: for an invalid node id.
    """
    return _NODE_TABLES[check_node_id(node_id)]


def classify(arbitration_id: int, node_id: int) -> Optional[Kind]:
    """Which message ``arbitration_id`` is for node ``node_id``, or None if it is not one.

    Frames of other nodes are None here; use :func:`identify` to tell them from noise.

    :raises ConfigError: for an invalid node id.
    """
    return node_table(node_id).get(arbitration_id)


def identify(arbitration_id: int) -> Optional[Tuple[Kind, int]]:
    """``(kind, node_id)`` of any frame of the contract (node 0 for SYNC), else None."""
    return _ALL_IDS.get(arbitration_id)


# --- decoded messages (fields = DBC signal names) ------------------------------------------

class Sync(NamedTuple):
    """SYNC: ``counter`` 0..255."""

    counter: int


class Feedback(NamedTuple):
    """FEEDBACK: ``counter`` answered, ``motor_pos`` and ``load_pos`` in encoder counts."""

    counter: int
    motor_pos: int
    load_pos: int


class TorqueSensor(NamedTuple):
    """TORQUE_SENSOR: ``counter`` answered, ``status`` (0 ok), ``torque`` in Nm (load)."""

    counter: int
    status: int
    torque: float


class TorqueCmd(NamedTuple):
    """TORQUE_CMD: ``counter`` of its SYNC, ``control`` bits, ``torque`` in Nm (motor)."""

    counter: int
    control: int
    torque: float

    @property
    def enable(self) -> bool:
        """Control bit 0: power stage enabled."""
        return bool(self.control & CONTROL_ENABLE)

    @property
    def fault_reset(self) -> bool:
        """Control bit 1: request to clear a latched fault."""
        return bool(self.control & CONTROL_FAULT_RESET)


class DriveStatus(NamedTuple):
    """DRIVE_STATUS: ``state`` (see faults.DriveState), ``fault_code``, ``heartbeat``."""

    state: int
    fault_code: int
    heartbeat: int


class Emcy(NamedTuple):
    """EMCY: CANopen ``error_code``, ``error_register`` bits, drive ``fault_code``."""

    error_code: int
    error_register: int
    fault_code: int


# --- layouts -------------------------------------------------------------------------------
# Little-endian; 'x' pad bytes are the reserved bits (packed as 0, skipped on unpacking).
# struct has no 24-bit integer, so motor_pos and load_pos travel as their low 16 bits ('H')
# and their signed high byte ('b'): struct's own range checks then reject exactly what
# int24 cannot hold. The last pad byte of every layout is the crc (e2e fills it).
_SYNC = struct.Struct('<Bx')
_FEEDBACK = struct.Struct('<BHbHbx')
_TORQUE_SENSOR = struct.Struct('<BBi2x')
_TORQUE_CMD = struct.Struct('<BBi2x')
_DRIVE_STATUS = struct.Struct('<BBB5x')
_EMCY = struct.Struct('<HBB4x')

_SYNC_PACK, _SYNC_UNPACK = _SYNC.pack, _SYNC.unpack
_FEEDBACK_PACK, _FEEDBACK_UNPACK = _FEEDBACK.pack, _FEEDBACK.unpack
_SENSOR_PACK, _SENSOR_UNPACK = _TORQUE_SENSOR.pack, _TORQUE_SENSOR.unpack
_CMD_PACK, _CMD_UNPACK = _TORQUE_CMD.pack, _TORQUE_CMD.unpack
_STATUS_PACK, _STATUS_UNPACK = _DRIVE_STATUS.pack, _DRIVE_STATUS.unpack
_EMCY_PACK, _EMCY_UNPACK = _EMCY.pack, _EMCY.unpack

_ENCODE_ERRORS = (struct.error, TypeError, ValueError, OverflowError)

# (message, signal) → (minimum, maximum, integer-only); used to name the offending signal.
_LIMITS = {
    ('SYNC', 'counter'): (0, 255, True),
    ('FEEDBACK', 'counter'): (0, 255, True),
    ('FEEDBACK', 'motor_pos'): (MOTOR_POS_MIN, MOTOR_POS_MAX, True),
    ('FEEDBACK', 'load_pos'): (LOAD_POS_MIN, LOAD_POS_MAX, True),
    ('TORQUE_SENSOR', 'counter'): (0, 255, True),
    ('TORQUE_SENSOR', 'status'): (0, 255, True),
    ('TORQUE_SENSOR', 'torque'): (SENSOR_TORQUE_MIN_NM, SENSOR_TORQUE_MAX_NM, False),
    ('TORQUE_CMD', 'counter'): (0, 255, True),
    ('TORQUE_CMD', 'torque'): (CMD_TORQUE_MIN_NM, CMD_TORQUE_MAX_NM, False),
    ('DRIVE_STATUS', 'state'): (0, DRIVE_STATE_MAX, True),
    ('DRIVE_STATUS', 'fault_code'): (0, 255, True),
    ('DRIVE_STATUS', 'heartbeat'): (0, 255, True),
    ('EMCY', 'error_code'): (0, 0xFFFF, True),
    ('EMCY', 'error_register'): (0, 255, True),
    ('EMCY', 'fault_code'): (0, 255, True),
}


def _signal_problem(value: object, minimum: float, maximum: float, integer: bool) -> str:
    """Why ``value`` cannot be encoded ('' if it can)."""
    if integer:
        if isinstance(value, bool):
            return ''
        try:
            value = operator.index(value)
        except TypeError:
            return 'is not an integer'
    elif not isinstance(value, numbers.Real):
        return 'is not a number'
    # value != value is NaN without converting to float (math.isnan overflows on an int
    # beyond a float's range, which must be refused by name like any other).
    if not integer and value != value:
        return 'is NaN'
    if not minimum <= value <= maximum:
        return f'is outside [{minimum}, {maximum}]'
    return ''


def _encode_error(message: str, **values: object) -> FrameError:
    """The FrameError for a failed encode, naming the first offending signal (slow path)."""
    for signal, value in values.items():
        problem = _signal_problem(value, *_LIMITS[message, signal])
        if problem:
            return FrameError(f'{message}.{signal} = {value!r} {problem}')
    return FrameError(f'{message}: cannot encode {values!r}')


def _dlc_error(message: str, data: object) -> FrameError:
    try:
        length = f'DLC {len(data)}'  # type: ignore[arg-type]
    except TypeError:
        length = f'{type(data).__name__} data'
    return FrameError(f'{message}: {length}, expected {DLC[Kind[message]]}')


# --- encoders ------------------------------------------------------------------------------

def encode_sync(counter: int) -> bytes:
    """SYNC data (2 bytes, crc 0).

    :param counter: rolling cycle counter 0..255.
    :raises FrameError: for a value out of range.
    """
    try:
        return _SYNC_PACK(counter)
    except _ENCODE_ERRORS:
        raise _encode_error('SYNC', counter=counter) from None


def encode_feedback(counter: int, motor_pos: int, load_pos: int) -> bytes:
    """FEEDBACK data (8 bytes, crc 0).

    :param counter: counter of the SYNC answered, 0..255.
    :param motor_pos: motor encoder, counts (int24: the register wraps, the sender wraps it).
    :param load_pos: load encoder, counts (int24).
    :raises FrameError: for a value out of range.
    """
    try:
        return _FEEDBACK_PACK(counter, motor_pos & 0xFFFF, motor_pos >> 16,
                              load_pos & 0xFFFF, load_pos >> 16)
    except _ENCODE_ERRORS:
        raise _encode_error(
            'FEEDBACK', counter=counter, motor_pos=motor_pos, load_pos=load_pos) from None


def encode_torque_sensor(counter: int, status: int, torque: float) -> bytes:
    """TORQUE_SENSOR data (8 bytes, crc 0).

    :param counter: counter of the SYNC answered, 0..255.
    :param status: 0 ok, nonzero fault (see faults.SensorStatus).
    :param torque: measured load-side torque, Nm; rounded to 1e-5 Nm.
    :raises FrameError: for a value out of range.
    """
    try:
        if SENSOR_TORQUE_MIN_NM <= torque <= SENSOR_TORQUE_MAX_NM:
            return _SENSOR_PACK(counter, status, round(torque / SENSOR_TORQUE_SCALE))
    except _ENCODE_ERRORS:
        pass
    raise _encode_error('TORQUE_SENSOR', counter=counter, status=status, torque=torque)


def encode_torque_cmd(counter: int, torque: float, enable: bool,
                      fault_reset: bool = False) -> bytes:
    """TORQUE_CMD data (8 bytes, crc 0).

    :param counter: counter of the SYNC the command belongs to, 0..255.
    :param torque: motor-side torque command, Nm; rounded to 1e-6 Nm.
    :param enable: power stage on (control bit 0).
    :param fault_reset: request to clear a latched fault (control bit 1).
    :raises FrameError: for a value out of range.
    """
    control = (CONTROL_ENABLE if enable else 0) | (CONTROL_FAULT_RESET if fault_reset else 0)
    try:
        if CMD_TORQUE_MIN_NM <= torque <= CMD_TORQUE_MAX_NM:
            return _CMD_PACK(counter, control, round(torque / CMD_TORQUE_SCALE))
    except _ENCODE_ERRORS:
        pass
    raise _encode_error('TORQUE_CMD', counter=counter, torque=torque)


def encode_drive_status(state: int, fault_code: int, heartbeat: int) -> bytes:
    """DRIVE_STATUS data (8 bytes, crc 0).

    :param state: 0 disabled, 1 enabled, 2 fault (see faults.DriveState).
    :param fault_code: drive fault code 0..255 (see faults.FaultCode).
    :param heartbeat: rolling heartbeat counter 0..255.
    :raises FrameError: for a value out of range.
    """
    try:
        if 0 <= state <= DRIVE_STATE_MAX:
            return _STATUS_PACK(state, fault_code, heartbeat)
    except _ENCODE_ERRORS:
        pass
    raise _encode_error(
        'DRIVE_STATUS', state=state, fault_code=fault_code, heartbeat=heartbeat)


def encode_emcy(error_code: int, error_register: int, fault_code: int) -> bytes:
    """EMCY data (8 bytes, crc 0).

    :param error_code: CANopen-style error code 0..0xFFFF (see faults.EmcyCode).
    :param error_register: CANopen error register bits 0..255 (see faults.ErrorRegister).
    :param fault_code: drive fault code 0..255 (see faults.FaultCode).
    :raises FrameError: for a value out of range.
    """
    try:
        return _EMCY_PACK(error_code, error_register, fault_code)
    except _ENCODE_ERRORS:
        raise _encode_error('EMCY', error_code=error_code, error_register=error_register,
                            fault_code=fault_code) from None


# --- decoders ------------------------------------------------------------------------------

def decode_sync(data: Data) -> Sync:
    """Decode SYNC data. :raises FrameError: if the length is not 2."""
    try:
        return Sync(*_SYNC_UNPACK(data))
    except (struct.error, TypeError):
        raise _dlc_error('SYNC', data) from None


def decode_feedback(data: Data) -> Feedback:
    """Decode FEEDBACK data (counts). :raises FrameError: if the length is not 8."""
    try:
        counter, motor_low, motor_high, load_low, load_high = _FEEDBACK_UNPACK(data)
    except (struct.error, TypeError):
        raise _dlc_error('FEEDBACK', data) from None
    return Feedback(counter, (motor_high << 16) | motor_low, (load_high << 16) | load_low)


def decode_torque_sensor(data: Data) -> TorqueSensor:
    """Decode TORQUE_SENSOR data (torque in Nm). :raises FrameError: if the length is not 8."""
    try:
        counter, status, raw = _SENSOR_UNPACK(data)
    except (struct.error, TypeError):
        raise _dlc_error('TORQUE_SENSOR', data) from None
    return TorqueSensor(counter, status, raw * SENSOR_TORQUE_SCALE)


def decode_torque_cmd(data: Data) -> TorqueCmd:
    """Decode TORQUE_CMD data (torque in Nm). :raises FrameError: if the length is not 8."""
    try:
        counter, control, raw = _CMD_UNPACK(data)
    except (struct.error, TypeError):
        raise _dlc_error('TORQUE_CMD', data) from None
    return TorqueCmd(counter, control, raw * CMD_TORQUE_SCALE)


def decode_drive_status(data: Data) -> DriveStatus:
    """Decode DRIVE_STATUS data. :raises FrameError: if the length is not 8."""
    try:
        return DriveStatus(*_STATUS_UNPACK(data))
    except (struct.error, TypeError):
        raise _dlc_error('DRIVE_STATUS', data) from None


def decode_emcy(data: Data) -> Emcy:
    """Decode EMCY data. :raises FrameError: if the length is not 8."""
    try:
        return Emcy(*_EMCY_UNPACK(data))
    except (struct.error, TypeError):
        raise _dlc_error('EMCY', data) from None


Message = Union[Sync, Feedback, TorqueSensor, TorqueCmd, DriveStatus, Emcy]

DECODERS: Mapping[Kind, Callable[[Data], Message]] = MappingProxyType({
    Kind.SYNC: decode_sync, Kind.FEEDBACK: decode_feedback,
    Kind.TORQUE_SENSOR: decode_torque_sensor, Kind.TORQUE_CMD: decode_torque_cmd,
    Kind.DRIVE_STATUS: decode_drive_status, Kind.EMCY: decode_emcy,
})
"""Decoder of every message kind."""


def decode_frame(arbitration_id: int, data: Data, node_id: int) -> Message:
    """Decode a frame of node ``node_id`` (or SYNC) by its arbitration id (not for the loop).

    :raises FrameError: for an id that is not one of this node's, or a wrong length.
    :raises ConfigError: for an invalid node id.
    """
    kind = classify(arbitration_id, node_id)
    if kind is None:
        raise FrameError(f'unknown arbitration id 0x{arbitration_id:03X} for node {node_id}')
    return DECODERS[kind](data)
