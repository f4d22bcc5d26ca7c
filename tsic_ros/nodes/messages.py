"""Building the standard messages the nodes publish (SPEC §6: standard packages only)."""

import math
import struct

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState

_STAMP = struct.Struct('<iI')  # builtin_interfaces/Time right after the CDR header
_F64 = struct.Struct('<d')
_CDR_HEADER = 4
_PRIMITIVE_BYTES = {
    'boolean': 1, 'octet': 1, 'char': 1, 'int8': 1, 'uint8': 1, 'int16': 2, 'uint16': 2,
    'int32': 4, 'uint32': 4, 'float': 4, 'int64': 8, 'uint64': 8, 'double': 8,
}


def stamp_parts(t_s):
    """(sec, nanosec) of a time in seconds (≥ 0), rounded to the nanosecond."""
    return divmod(int(round(t_s * 1e9)), 1_000_000_000)


def time_msg(t_s):
    """builtin_interfaces/Time of a time in seconds (≥ 0)."""
    sec, nanosec = stamp_parts(t_s)
    return Time(sec=sec, nanosec=nanosec)


def stamp_s(stamp):
    """Seconds of a builtin_interfaces/Time."""
    return stamp.sec + stamp.nanosec * 1e-9


def labelled(stamp, labels, values):
    msg = JointState()
    msg.header.stamp = stamp
    msg.name = list(labels)
    msg.position = [float(v) for v in values]
    return msg


def wrench_z(stamp, frame_id, torque_z_nm):
    msg = WrenchStamped()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.wrench.torque.z = float(torque_z_nm)
    return msg


def joint_state(stamp, joint, position, velocity, effort):
    msg = JointState()
    msg.header.stamp = stamp
    msg.name = [joint]
    msg.position = [float(position)]
    msg.velocity = [float(velocity)]
    msg.effort = [float(effort)]
    return msg


def diagnostics(stamp, name, hardware_id, level, message, values):
    """A DiagnosticArray with one status; values is {key: anything printable}."""
    status = DiagnosticStatus(level=level, name=name, message=message,
                              hardware_id=hardware_id)
    status.values = [KeyValue(key=str(k), value=_fmt(v)) for k, v in values.items()]
    msg = DiagnosticArray()
    msg.header.stamp = stamp
    msg.status = [status]
    return msg


def _fmt(value):
    if isinstance(value, float):
        return 'nan' if math.isnan(value) else f'{value:.6g}'
    return str(value)


def cdr_length(msg):
    """Bytes of `msg` in plain CDR (XCDR1), its 4-byte encapsulation header included.

    rclpy's `serialize_message` (rmw_fastrtps' `rmw_serialize`) returns a buffer of the
    *estimated* size, which counts 8-byte alignment before an empty float64 sequence that
    the serializer does not write: JointState with empty velocity and effort comes out
    4-12 bytes long of never-written memory, which readers that check the length
    (rosbags: at most 3 bytes of padding) reject. A DDS publish sends the real length.

    Each primitive is aligned to its size counted from the end of the header; a string is
    its uint32 length, the bytes and a NUL; a sequence its uint32 count and then its
    elements (nothing aligned when it is empty); a nested message its fields.
    """
    return _CDR_HEADER + _fields_end(msg, 0)


def _fields_end(msg, pos):
    for name, kind in msg.get_fields_and_field_types().items():
        pos = _field_end(kind, getattr(msg, name), pos)
    return pos


def _field_end(kind, value, pos):
    size = _PRIMITIVE_BYTES.get(kind)
    if size is not None:
        return pos + (-pos % size) + size
    if kind == 'string' or kind.startswith('string<'):
        return pos + (-pos % 4) + 4 + len(value.encode('utf-8')) + 1
    if kind.startswith('sequence<'):
        inner = kind[len('sequence<'):-1].split(',')[0]
        pos += (-pos % 4) + 4
    elif kind.endswith(']'):  # a fixed array: its elements, no count
        inner = kind[:kind.index('[')]
    else:
        return _fields_end(value, pos)
    for element in value:
        pos = _field_end(inner, element, pos)
    return pos


class MessageTemplate:
    """A message serialized once (little-endian CDR) with distinct marker values in place
    of the float64 fields to fill; :meth:`render` writes a stamp and the values into it.

    The bytes are cut to the message's real length (:func:`cdr_length`). Each field is at
    its marker's first occurrence: the serializer leaves padding bytes as it found them,
    so an old marker may turn up again further on. The offsets are then checked by
    rendering other values and decoding them.

    :param build: callable(stamp, values) returning the message (a builder of
        :mod:`tsic_ros.nodes.messages`)
    :param n: how many float64 values `build` takes
    :param base: the markers are base + i/7, i = 1..n (distinct, unlike any real value)
    :raises RuntimeError: if the bytes are not little-endian CDR or the values cannot be
        placed
    """

    def __init__(self, build, n, base):
        markers = [base + (i + 1) / 7.0 for i in range(n)]
        msg = build(time_msg(0.0), markers)
        data = serialize_message(msg)[:cdr_length(msg)]
        if data[1] != 1:
            raise RuntimeError('expected little-endian CDR')
        offsets = [data.find(_F64.pack(value)) for value in markers]
        if offsets and min(offsets) < 4:  # n = 0: a stamp alone (rosgraph_msgs/Clock)
            raise RuntimeError('cannot locate a value in the serialized message')
        self._buffer = bytearray(data)
        self._offsets = offsets
        contiguous = bool(offsets) and all(b - a == 8 for a, b in zip(offsets, offsets[1:]))
        self._block = struct.Struct(f'<{n}d') if contiguous else None
        check = [-(value + 0.5) for value in markers]
        decoded = deserialize_message(self.render(12, 345, check), type(msg))
        if decoded != build(time_msg(12.000000345), check):
            raise RuntimeError('the values did not land in their fields')
        self.type = type(msg)

    @property
    def buffer(self):
        """The bytes as last rendered (a bytearray patched in place)."""
        return self._buffer

    def render(self, sec, nanosec, values):
        """The message's bytes with header.stamp = (sec, nanosec) and `values` (anything
        `float()` takes, as the message builders accept)."""
        buf = self._buffer
        _STAMP.pack_into(buf, 4, sec, nanosec)
        if self._block is not None:
            self._block.pack_into(buf, self._offsets[0], *values)
        else:
            pack = _F64.pack_into
            for at, value in zip(self._offsets, values):
                pack(buf, at, value)
        return bytes(buf)
