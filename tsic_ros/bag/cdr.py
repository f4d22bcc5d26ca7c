"""A struct-based CDR decoder for the two message types that tsic_ros records in bulk.

`geometry_msgs/msg/WrenchStamped` (the torque sensor, the MEDOB estimate) and
`sensor_msgs/msg/JointState` (/joint_states, the labelled controller state and ground truth)
are most of a bag. mcap_ros2 decodes them field by field in pure Python; here a message is
parsed once into a :class:`Layout`: its meaningful bytes (encapsulation kind, frame_id, the
names and every sequence length), where its stamp and float64 values are, and one
:class:`struct.Struct` for all of it. The next message of the topic almost always has the
same layout, so that one ``unpack_from`` and a comparison of its constant bytes read it.
Padding, the NUL after each string and bytes after the message are not compared (no decoder
reads them, and rclpy leaves padding uninitialised).

CDR as ROS 2 uses it (plain CDR, XCDR1): a 4-byte encapsulation header (0x00, kind: 0 big-,
1 little-endian; 2 option bytes), then the fields, each primitive aligned to its size counted
from the end of the header; a string is its uint32 length including the NUL, the bytes and
the NUL; a sequence is its uint32 count, then the elements (no alignment when it is empty).
Anything else is not for this module: for a schema whose definition differs from the
standard one :func:`decoder_for` returns None, for a message with another encapsulation the
decoder raises :class:`NotPlainCdr`, and the caller uses mcap_ros2 instead.

Malformed or truncated data raises :class:`CdrError` (the bag reader adds file and topic).
"""

import re
import struct
from collections import namedtuple
from operator import itemgetter

Time = namedtuple('Time', ['sec', 'nanosec'])
Header = namedtuple('Header', ['stamp', 'frame_id'])
Vector3 = namedtuple('Vector3', ['x', 'y', 'z'])
Wrench = namedtuple('Wrench', ['force', 'torque'])
WrenchStamped = namedtuple('WrenchStamped', ['header', 'wrench'])
JointState = namedtuple('JointState', ['header', 'name', 'position', 'velocity', 'effort'])

KIND_BIG_ENDIAN = 0
KIND_LITTLE_ENDIAN = 1

# Struct items 1 and 2 of every layout are the stamp's sec and nanosec.
STAMP_SEC = 1
STAMP_NANOSEC = 2

# Pieces of a parsed message, in byte order.
_CONSTANT, _PADDING, _STAMP, _VALUES = 'constant', 'padding', 'stamp', 'values'


class CdrError(ValueError):
    """Serialized data that is not a well-formed message of the expected type."""


class NotPlainCdr(CdrError):
    """An encapsulation other than plain CDR: for another decoder, not necessarily wrong."""


class Layout:
    """Where one message's stamp and float64 values are, and the bytes around them.

    The other bytes are read as a few blocks (struct 's' items) and compared with those of
    the message the layout was made from: first as they are (padding included: one tuple
    comparison), then, if that fails, without their padding bytes (an integer mask per
    block), since a serializer need not clear its padding. :meth:`match_rows`,
    :meth:`column` and :meth:`stamps` do the same for many messages at once with numpy.

    :ivar little_endian: byte order of the message.
    :ivar frame_id: the header's frame_id.
    :ivar names: JointState's name tuple (empty for WrenchStamped).
    :ivar fields: {float64 field: (start, stop)}: the slice of :meth:`match`'s items that
        holds the field's values ('position', 'velocity', 'effort'; 'force', 'torque'), for
        the fields that have values.
    :ivar size: bytes of a message that the layout covers (bytes after them are ignored).
    """

    def __init__(self, little_endian, pieces, frame_id, names=()):
        self.little_endian = little_endian
        self.frame_id = frame_id
        self.names = tuple(names)
        self.fields = {}
        self._offsets = {}  # item index -> byte offset, of the stamp and the values
        fmt = ['<' if little_endian else '>']
        blocks = []  # [item index, byte offset, bytes, mask of the meaningful bytes]
        n_items = offset = 0
        for kind, size, value in pieces:
            if kind in (_CONSTANT, _PADDING):
                data = value if kind == _CONSTANT else bytes(size)
                mask = b'\xff' * size if kind == _CONSTANT else bytes(size)
                if fmt[-1].endswith('s'):  # right after another block: extend it
                    blocks[-1][2] += data
                    blocks[-1][3] += mask
                    fmt[-1] = f'{len(blocks[-1][2])}s'
                else:
                    fmt.append(f'{size}s')
                    blocks.append([n_items, offset, data, mask])
                    n_items += 1
            elif kind == _STAMP:
                fmt.append('iI')
                self._offsets.update({n_items: offset, n_items + 1: offset + 4})
                n_items += 2
            else:  # the float64 values of field `value`
                count = size // 8
                fmt.append(f'{count}d')
                self.fields[value] = (n_items, n_items + count)
                self._offsets.update((n_items + i, offset + 8 * i) for i in range(count))
                n_items += count
            offset += size
        # The first block is the encapsulation header, another one frame_id: at least two
        # blocks, so that itemgetter returns a tuple.
        assert len(blocks) >= 2 and blocks[0][0] == 0
        self._struct = struct.Struct(''.join(fmt))
        self.size = self._struct.size
        self._blocks = itemgetter(*(block[0] for block in blocks))
        self._exact = tuple(block[2] for block in blocks)
        self._masked = []
        # The same per byte, for match_rows: the mask (0xff: must be as here) and the bytes.
        row_mask = bytearray(self.size)
        row_want = bytearray(self.size)
        for index, start, data, mask in blocks:
            masked = bytes(a & b for a, b in zip(data, mask))
            row_mask[start:start + len(mask)] = mask
            row_want[start:start + len(mask)] = masked
            self._masked.append((index, int.from_bytes(mask, 'little'),
                                 int.from_bytes(masked, 'little')))
        self._row_mask = bytes(row_mask)
        self._row_want = bytes(row_want)
        order = '<' if little_endian else '>'
        self._dtypes = (order + 'f8', order + 'i4', order + 'u4')

    def match(self, data):
        """The struct items of `data` if it has this layout, else None."""
        try:
            items = self._struct.unpack_from(data)
        except struct.error:  # shorter than this layout
            return None
        if self._blocks(items) == self._exact:
            return items
        for index, mask, want in self._masked:
            if int.from_bytes(items[index], 'little') & mask != want:
                return None
        self._exact = self._blocks(items)  # the next message likely repeats this padding
        return items

    def values(self, items, field):
        """The float64 values of `field` in `items`, as a tuple."""
        start, stop = self.fields.get(field, (0, 0))
        return items[start:stop]

    # --- many messages at once: rows = (n, size) uint8 array of their first `size` bytes

    def match_rows(self, rows):
        """A bool array: which rows have this layout."""
        import numpy as np
        mask = np.frombuffer(self._row_mask, dtype=np.uint8)
        want = np.frombuffer(self._row_want, dtype=np.uint8)
        return np.all((rows & mask) == want, axis=1)

    def column(self, rows, index):
        """Struct item `index` (a float64 value) of every row, as a float64 array."""
        import numpy as np
        return self._view(rows, self._offsets[index], 8, 0).astype(np.float64, copy=False)

    def stamps(self, rows):
        """The header stamp of every row in ns, as an int64 array (sec * 1e9 + nanosec)."""
        import numpy as np
        sec = self._view(rows, self._offsets[STAMP_SEC], 4, 1).astype(np.int64)
        nanosec = self._view(rows, self._offsets[STAMP_NANOSEC], 4, 2).astype(np.int64)
        return sec * 1_000_000_000 + nanosec

    def _view(self, rows, offset, size, dtype):
        return rows[:, offset:offset + size].copy().view(self._dtypes[dtype]).reshape(-1)


class _Parser:
    """A cursor over one message that reads it and records its pieces for a Layout."""

    def __init__(self, data):
        if len(data) < 4:
            raise CdrError(f'{len(data)} bytes, shorter than the 4-byte CDR header')
        if data[0] != 0 or data[1] not in (KIND_BIG_ENDIAN, KIND_LITTLE_ENDIAN):
            raise NotPlainCdr(f'encapsulation 0x{bytes(data[:2]).hex()} is not plain CDR')
        self.data = data
        self.little_endian = data[1] == KIND_LITTLE_ENDIAN
        self._order = '<' if self.little_endian else '>'
        self.pieces = [(_CONSTANT, 2, bytes(data[:2])), (_PADDING, 2, None)]
        self.pos = 4

    def _take(self, size, kind, value=None):
        if not size:
            return
        end = self.pos + size
        if end > len(self.data):
            raise CdrError(f'truncated: {len(self.data)} bytes, the message needs {end}')
        if kind == _CONSTANT:
            value = bytes(self.data[self.pos:end])
            last = self.pieces[-1]
            if last[0] == _CONSTANT:  # adjacent meaningful bytes: one piece
                self.pieces[-1] = (_CONSTANT, last[1] + size, last[2] + value)
                self.pos = end
                return
        self.pieces.append((kind, size, value))
        self.pos = end

    def align(self, size):
        pad = -(self.pos - 4) % size
        if pad:
            self._take(pad, _PADDING)

    def uint32(self):
        self.align(4)
        start = self.pos
        self._take(4, _CONSTANT)
        return struct.unpack_from(self._order + 'I', self.data, start)[0]

    def stamp(self):
        self.align(4)
        start = self.pos
        self._take(8, _STAMP)
        return Time(*struct.unpack_from(self._order + 'iI', self.data, start))

    def string(self):
        length = self.uint32()
        start = self.pos
        if length:  # the characters, then the NUL: not read, like padding
            self._take(length - 1, _CONSTANT)
            self._take(1, _PADDING)
        # Serializers differ on an empty string: length 0, or 1 for the NUL alone.
        raw = self.data[start:start + length - 1] if length > 1 else b''
        try:
            return raw.decode('utf-8')
        except UnicodeDecodeError:
            raise CdrError(f'a string at byte {start} is not UTF-8') from None

    def string_sequence(self):
        count = self.uint32()
        if count > len(self.data):  # every string takes 4 bytes at least
            raise CdrError(f'a sequence of {count} strings in {len(self.data)} bytes')
        return [self.string() for _ in range(count)]

    def float64s(self, field, count=None):
        """The place of a float64 sequence (count None: read it) or array named `field`."""
        if count is None:
            count = self.uint32()
        if count:  # (an empty sequence is not aligned)
            self.align(8)
            self._take(8 * count, _VALUES, field)

    def header(self):
        return Header(self.stamp(), self.string())

    def layout(self, frame_id, names=()):
        return Layout(self.little_endian, self.pieces, frame_id, names)


class MessageDecoder:
    """Decodes the messages of one topic, remembering the layout of the last one."""

    type_name = ''

    def __init__(self):
        self.layout = None

    def read(self, data):
        """(layout, struct items) of one serialized message.

        :raises CdrError: malformed or truncated data (NotPlainCdr: another encapsulation).
        """
        layout = self.layout
        if layout is not None:
            items = layout.match(data)
            if items is not None:
                return layout, items
        layout = self._parse(_Parser(data))
        items = layout.match(data)
        if items is None:  # cannot happen: the layout was read from these bytes
            raise CdrError('inconsistent layout')
        self.layout = layout
        return layout, items

    def decode(self, data):
        """The message as namedtuples with the ROS field names (float64[] as tuples)."""
        layout, items = self.read(data)
        return self._message(layout, items)

    __call__ = decode

    @staticmethod
    def _header(layout, items):
        return Header(Time(items[STAMP_SEC], items[STAMP_NANOSEC]), layout.frame_id)

    def _parse(self, parser):
        raise NotImplementedError

    def _message(self, layout, items):
        raise NotImplementedError


class JointStateDecoder(MessageDecoder):
    """sensor_msgs/msg/JointState: header, string[] name, float64[] position, velocity,
    effort."""

    type_name = 'sensor_msgs/msg/JointState'
    FIELDS = ('position', 'velocity', 'effort')

    def _parse(self, parser):
        header = parser.header()
        names = parser.string_sequence()
        for field in self.FIELDS:
            parser.float64s(field)
        return parser.layout(header.frame_id, names)

    def _message(self, layout, items):
        values = layout.values
        return JointState(self._header(layout, items), layout.names, values(items, 'position'),
                          values(items, 'velocity'), values(items, 'effort'))


class WrenchStampedDecoder(MessageDecoder):
    """geometry_msgs/msg/WrenchStamped: header, wrench (force, torque: Vector3 of float64)."""

    type_name = 'geometry_msgs/msg/WrenchStamped'

    def _parse(self, parser):
        header = parser.header()
        parser.float64s('force', 3)
        parser.float64s('torque', 3)
        return parser.layout(header.frame_id)

    def _message(self, layout, items):
        force = Vector3(*layout.values(items, 'force'))
        torque = Vector3(*layout.values(items, 'torque'))
        return WrenchStamped(self._header(layout, items), Wrench(force, torque))


def decode_joint_state(data):
    """One serialized sensor_msgs/msg/JointState as a :data:`JointState` namedtuple."""
    return JointStateDecoder().decode(data)


def decode_wrench_stamped(data):
    """One serialized geometry_msgs/msg/WrenchStamped as a :data:`WrenchStamped`."""
    return WrenchStampedDecoder().decode(data)


# --- which schemas the fast path reads ---------------------------------------------------------

# The standard definitions (type, name per field; types without their package).
_DEFINITIONS = {
    'Time': (('int32', 'sec'), ('uint32', 'nanosec')),
    'Header': (('Time', 'stamp'), ('string', 'frame_id')),
    'Vector3': (('float64', 'x'), ('float64', 'y'), ('float64', 'z')),
    'Wrench': (('Vector3', 'force'), ('Vector3', 'torque')),
    'WrenchStamped': (('Header', 'header'), ('Wrench', 'wrench')),
    'JointState': (('Header', 'header'), ('string[]', 'name'), ('float64[]', 'position'),
                   ('float64[]', 'velocity'), ('float64[]', 'effort')),
}
_DECODERS = {cls.type_name: cls for cls in (JointStateDecoder, WrenchStampedDecoder)}
_SECTION = re.compile(r'^={10,}\s*$', re.MULTILINE)


def _fields(text):
    """(type, name) per field line of one message definition; constants and comments out."""
    fields = []
    for line in text.splitlines():
        line = line.split('#', 1)[0].strip()
        if not line or line.startswith('MSG:'):
            continue
        parts = line.split()
        if len(parts) < 2 or '=' in parts[1] or '=' in parts[0]:
            return None  # a constant or something unexpected: not the standard definition
        fields.append((parts[0].rsplit('/', 1)[-1], parts[1]))
    return tuple(fields)


def schema_matches(type_name, schema_text):
    """Whether a ros2msg schema defines `type_name` (and what it embeds) as the standard does."""
    sections = _SECTION.split(schema_text)
    short = type_name.rsplit('/', 1)[-1]
    if _fields(sections[0]) != _DEFINITIONS.get(short):
        return False
    for section in sections[1:]:
        match = re.search(r'^\s*MSG:\s*(\S+)', section, re.MULTILINE)
        if match is None:
            return False
        name = match.group(1).rsplit('/', 1)[-1]
        if name in _DEFINITIONS and _fields(section) != _DEFINITIONS[name]:
            return False
    return True


def decoder_for(type_name, schema_encoding, schema_data, message_encoding='cdr'):
    """A new :class:`MessageDecoder` for a channel, or None if the fast path does not apply.

    :param type_name: the schema name, 'pkg/msg/Type' (or 'pkg/Type').
    :param schema_encoding: must be 'ros2msg'.
    :param schema_data: the schema text (bytes or str), checked against the standard fields.
    :param message_encoding: the channel's, must be 'cdr'.
    """
    if schema_encoding != 'ros2msg' or message_encoding != 'cdr':
        return None
    parts = type_name.split('/')
    if len(parts) == 2:
        parts.insert(1, 'msg')
    cls = _DECODERS.get('/'.join(parts))
    if cls is None:
        return None
    if isinstance(schema_data, (bytes, bytearray, memoryview)):
        try:
            schema_data = bytes(schema_data).decode('utf-8')
        except UnicodeDecodeError:
            return None
    if not schema_matches(cls.type_name, schema_data):
        return None
    return cls()
