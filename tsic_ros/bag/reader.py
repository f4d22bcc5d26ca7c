"""Streaming reader of rosbag2 bags with MCAP storage, and of single .mcap files.

Reads what :mod:`tsic_ros.bag.writer` writes and what `ros2 bag record -s mcap`
writes (also with `--compression-mode file`, `.mcap.zstd`), one message at a time, in file
order. The records are split here with struct, a message in one call; the mcap library
reads the Schema and Channel records and the summary (its streaming reader builds an object
per message and per message-index entry, which took longer than decoding). Files without a
summary and files cut short by a crash are read up to the last complete chunk, then
reading stops cleanly and the file is listed in :attr:`BagReader.truncated`.

Decoding (`decoder=`): 'fast' (default) reads WrenchStamped and JointState with
:mod:`tsic_ros.bag.cdr` (struct-based, one layout per topic) and every other type, or
a schema that is not the standard definition, with mcap_ros2's decoder from the schema
stored in the file; 'mcap_ros2' uses mcap_ros2 for every type (no ROS environment needed),
'rclpy' the generated message classes; `raw=True` gives the serialized bytes.

Bad inputs raise :class:`~tsic_ros.exceptions.BagError` with a one-line message that names
the file. Times are integers in nanoseconds.
"""

import io
import math
import os
import re
import struct
from array import array
from collections import namedtuple

import yaml
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError, RecordLengthLimitExceeded
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, Schema

from tsic_ros.bag import cdr
from tsic_ros.exceptions import BagError

MCAP_MAGIC = b'\x89MCAP0\r\n'
ZSTD_MAGIC = b'\x28\xb5\x2f\xfd'

BagMessage = namedtuple('BagMessage', ['topic', 'log_time_ns', 'message'])
BagMessage.__doc__ = 'One message: topic name, log (receive) time in ns, decoded or raw msg.'

_SPLIT_INDEX = re.compile(r'_(\d+)\.mcap(?:\.zstd)?$')

# A record inside a chunk: opcode, content length; a Message record's content starts with
# channel id, sequence, log time, publish time (22 bytes), then the serialized message.
_RECORD = struct.Struct('<BQ')
_RECORD_HEAD = struct.Struct('<BQH')  # and a Message record's channel id
_MESSAGE_HEAD = 22
# From 8 bytes before a Message record's content: its length and log time.
_MESSAGE_AT = struct.Struct('<Q6xQ')
# Chunk: message start and end time, uncompressed size and CRC, compression's length.
_CHUNK = struct.Struct('<QQQII')
_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK, _OP_FOOTER = (int(op) for op in (
    Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE, Opcode.CHUNK, Opcode.FOOTER))
DECODERS = ('fast', 'mcap_ros2', 'rclpy')


def _decode_errors():
    """Exception types that a cut-off chunk or record raises inside the mcap library."""
    errors = [McapError, struct.error, EOFError, ValueError, MemoryError]
    try:
        import zstandard
        errors.append(zstandard.ZstdError)
    except ImportError:
        pass
    try:
        import lz4.frame  # noqa: F401 - lz4 raises RuntimeError on corrupt frames
        errors.append(RuntimeError)
    except ImportError:
        pass
    return tuple(errors)


_ERRORS = _decode_errors()


def _sort_key(name):
    match = _SPLIT_INDEX.search(name)
    return (int(match.group(1)) if match else -1, name)


class _RclpyDecoders:
    """Decode with the generated message classes (rclpy.serialization)."""

    def __init__(self):
        import importlib

        from rclpy.serialization import deserialize_message
        self._import = importlib.import_module
        self._deserialize = deserialize_message

    def decoder_for(self, schema, message_encoding):
        package, _, name = schema.name.split('/')
        cls = getattr(self._import(f'{package}.msg'), name)
        deserialize = self._deserialize
        return lambda data: deserialize(data, cls)


class _McapRos2Decoders:
    """Decode with mcap_ros2's dynamic decoder from the schema text."""

    def decoder_for(self, schema, message_encoding):
        from mcap_ros2.decoder import DecoderFactory
        # A new factory per type: factories cache by schema id, and ids restart in each file.
        decoder = DecoderFactory().decoder_for('cdr', schema)
        if decoder is None:
            raise BagError(f'no ros2msg schema for {schema.name!r}')
        return decoder


class _FastDecoders(_McapRos2Decoders):
    """:mod:`cdr`'s decoder where it applies (one per topic: it keeps the topic's layout),
    mcap_ros2's elsewhere."""

    def decoder_for(self, schema, message_encoding):
        fast = cdr.decoder_for(schema.name, schema.encoding, schema.data, message_encoding)
        if fast is None:
            return super().decoder_for(schema, message_encoding)
        other = _lazy(lambda: super(_FastDecoders, self).decoder_for(schema, message_encoding))

        def decode(data):
            try:
                return fast.decode(data)
            except cdr.NotPlainCdr:
                return other(data)
        return decode


def _lazy(make):
    """A decode function made by make() at its first call (most are never called)."""
    decode = None

    def call(data):
        nonlocal decode
        if decode is None:
            decode = make()
        return decode(data)
    return call


class BagReader:
    """A rosbag2 bag directory or a single .mcap file, read as a stream.

    :param path: bag directory (with or without metadata.yaml) or .mcap / .mcap.zstd file.
    :param decoder: 'fast' (default), 'mcap_ros2' or 'rclpy' (see the module doc).
    """

    def __init__(self, path, decoder='fast'):
        self.path = os.fspath(path)
        if decoder not in DECODERS:
            raise BagError(f'unknown decoder {decoder!r}')
        self._decoder_name = decoder
        self.metadata = None
        self.files = self._find_files()
        for file in self.files:
            self._check_magic(file)
        self.counts = {}
        self.types = {}
        self.truncated = []

    # --- discovery -------------------------------------------------------------------------

    def _find_files(self):
        path = self.path
        if not os.path.exists(path):
            raise BagError(f'{path}: no such file or directory')
        if os.path.isfile(path):
            return [path]
        if not os.path.isdir(path):
            raise BagError(f'{path}: not a file or directory')
        files = []
        meta_path = os.path.join(path, 'metadata.yaml')
        if os.path.isfile(meta_path):
            try:
                with open(meta_path, encoding='utf-8') as f:
                    info = yaml.safe_load(f)['rosbag2_bagfile_information']
                relative = list(info.get('relative_file_paths') or [])
                self.metadata = info
            except (OSError, yaml.YAMLError, KeyError, TypeError) as err:
                raise BagError(f'{meta_path}: not rosbag2 metadata ({err.__class__.__name__})') \
                    from None
            if info.get('storage_identifier', 'mcap') != 'mcap':
                raise BagError(f'{meta_path}: storage {info.get("storage_identifier")!r} '
                               'is not mcap')
            for name in relative:
                # Old rosbag2 versions prefix the bag directory's name; the file is beside us.
                candidate = os.path.join(path, name)
                if not os.path.isfile(candidate):
                    candidate = os.path.join(path, os.path.basename(name))
                if os.path.isfile(candidate):
                    files.append(candidate)
        if not files:
            names = sorted((n for n in os.listdir(path)
                            if n.endswith('.mcap') or n.endswith('.mcap.zstd')), key=_sort_key)
            files = [os.path.join(path, n) for n in names]
        if not files:
            raise BagError(f'{path}: no .mcap file in the bag directory')
        return files

    @staticmethod
    def _check_magic(file):
        try:
            with open(file, 'rb') as f:
                head = f.read(8)
        except OSError as err:
            raise BagError(f'{file}: cannot read ({err.strerror})') from None
        if not head:
            raise BagError(f'{file}: empty file, not an MCAP file')
        if head != MCAP_MAGIC and not head.startswith(ZSTD_MAGIC):
            raise BagError(f'{file}: not an MCAP file')

    def topics(self):
        """{topic: type} from the files' summaries or metadata.yaml without reading messages.

        Returns None when neither tells (a crash-truncated bag without metadata.yaml).
        """
        result = {}
        for file in self.files:
            summary = None
            if not file.endswith('.zstd'):
                try:
                    with open(file, 'rb') as f:
                        summary = SeekingReader(f).get_summary()
                except _ERRORS + (OSError,):
                    summary = None
            if summary is None:
                result = None
                break
            for channel in summary.channels.values():
                schema = summary.schemas.get(channel.schema_id)
                result[channel.topic] = schema.name if schema else ''
        if result is not None:
            return result
        if self.metadata is not None:
            return {t['topic_metadata']['name']: t['topic_metadata']['type']
                    for t in self.metadata.get('topics_with_message_count') or []}
        return None

    # --- streaming -------------------------------------------------------------------------

    def _open_stream(self, file):
        raw = open(file, 'rb')
        if raw.read(4) == ZSTD_MAGIC:
            import zstandard
            raw.seek(0)
            return raw, zstandard.ZstdDecompressor().stream_reader(raw, read_across_frames=True)
        raw.seek(0)
        return raw, raw

    def messages(self, topics=None, raw=False):
        """Yield :class:`BagMessage` (topic, log_time_ns, message) in file order.

        :param topics: iterable of topic names to yield (None = all); messages of the other
            topics are still counted in :attr:`counts`.
        :param raw: yield the serialized bytes instead of decoded messages.
        """
        factory = None
        if not raw:
            factory = {'rclpy': _RclpyDecoders, 'mcap_ros2': _McapRos2Decoders,
                       'fast': _FastDecoders}[self._decoder_name]()
        decoders = {}  # (topic, type): decoder, across files

        def prepare(topic, schema, channel, file):
            if factory is None:
                return topic, None, file
            key = (topic, schema.name if schema is not None else '')
            decode = decoders.get(key)
            if decode is None:
                decode = decoders[key] = self.decoder(factory, schema, channel, file)
            return topic, decode, file

        for (topic, decode, file), log_time, data in self.serialized(topics, prepare):
            if decode is None:
                yield BagMessage(topic, log_time, data)
                continue
            try:
                message = decode(data)
            except Exception as err:  # a decoder error names no file: add it
                raise _decode_error(file, topic, err) from None
            yield BagMessage(topic, log_time, message)

    def serialized(self, topics, prepare):
        """Yield (info, log_time_ns, data) of the messages of `topics` (None = all) in file
        order; info is what prepare(topic, schema, channel, file) returned for the channel.
        """
        for block, batches in self.batches(topics, prepare):
            if len(batches) == 1:
                info, starts = batches[0]
                in_order = ((start, info) for start in starts)
            else:  # interleaved channels: back to file order
                in_order = sorted((start, info) for info, starts in batches for start in starts)
            for start, info in in_order:
                length, log_time = _MESSAGE_AT.unpack_from(block, start - 8)
                yield info, log_time, block[start + _MESSAGE_HEAD:start + length]

    def batches(self, topics, prepare):
        """Yield (block, [(info, starts), ...]) per block of records of the files.

        A block is the uncompressed records of a chunk (or one record outside chunks); per
        channel of `topics` (None = all) with messages in it: info = prepare(topic, schema,
        channel, file) (called once per channel and file) and the offsets in the block where
        its Message records' contents start, in file order. Every message is counted in
        :attr:`counts`; :attr:`types` gets each topic's type.
        """
        wanted = None if topics is None else frozenset(topics)
        self.counts = counts = {}
        self.types = {}
        self.truncated = []
        for file in self.files:
            raw_file, stream = self._open_stream(file)
            size = os.fstat(raw_file.fileno()).st_size
            # No record is longer than its file: a longer length field is where a cut-off
            # file ends (or corruption), not a record to allocate memory for.
            limit = None if stream is not raw_file else size
            schemas, channels = {}, {}
            seen = {}  # channel id (ids are per file) -> (topic, wanted, info)
            try:
                blocks = _record_blocks(stream, limit, file)
                while True:
                    try:
                        block = next(blocks)
                    except StopIteration:
                        break
                    except _ERRORS as err:
                        if raw_file.tell() >= size or isinstance(err, RecordLengthLimitExceeded):
                            # The file ends inside a record: a recording cut short.
                            self.truncated.append(file)
                            break
                        raise BagError(f'{file}: corrupt MCAP data near byte '
                                       f'{raw_file.tell()} ({err.__class__.__name__})') \
                            from None
                    # The records of the block, mostly messages: one struct call each.
                    starts_by_id = {}
                    end = len(block)
                    pos = 0
                    while pos < end:
                        if pos + _RECORD_HEAD.size <= end:
                            opcode, length, channel_id = _RECORD_HEAD.unpack_from(block, pos)
                        elif pos + _RECORD.size <= end:  # too short for a message
                            opcode, length = _RECORD.unpack_from(block, pos)
                        else:
                            raise self._corrupt_block(file, raw_file)
                        start = pos + _RECORD.size
                        pos = start + length
                        if opcode == _OP_MESSAGE and length >= _MESSAGE_HEAD and pos <= end:
                            try:
                                starts_by_id[channel_id].append(start)
                            except KeyError:  # the channel's first message in the block
                                if channel_id not in seen:
                                    self._first_message(channel_id, schemas, channels, seen,
                                                        wanted, prepare, file)
                                starts_by_id[channel_id] = [start]
                        elif pos > end or opcode == _OP_MESSAGE:
                            raise self._corrupt_block(file, raw_file)
                        elif opcode == _OP_SCHEMA or opcode == _OP_CHANNEL:
                            try:
                                content = ReadDataStream(io.BytesIO(block[start:pos]))
                                if opcode == _OP_SCHEMA:
                                    record = Schema.read(content)
                                    schemas[record.id] = record
                                else:
                                    record = Channel.read(content)
                                    channels[record.id] = record
                            except _ERRORS:
                                raise self._corrupt_block(file, raw_file) from None
                    batches = []
                    for channel_id, starts in starts_by_id.items():
                        topic, use, info = seen[channel_id]
                        counts[topic] += len(starts)
                        if use:
                            batches.append((info, starts))
                    if batches:
                        yield block, batches
            finally:
                raw_file.close()

    def _first_message(self, channel_id, schemas, channels, seen, wanted, prepare, file):
        """Note a channel's (topic, wanted, info) in `seen` at its first message in `file`."""
        channel = channels.get(channel_id)
        if channel is None:
            raise BagError(f'{file}: a message on channel {channel_id}, which the file does '
                           'not define')
        topic = channel.topic
        schema = None
        if channel.schema_id != 0:
            schema = schemas.get(channel.schema_id)
            if schema is None:
                raise BagError(f'{file}: topic {topic} names schema {channel.schema_id}, '
                               'which the file does not define')
        self.types.setdefault(topic, schema.name if schema is not None else '')
        self.counts.setdefault(topic, 0)
        use = wanted is None or topic in wanted
        info = prepare(topic, schema, channel, file) if use else None
        seen[channel_id] = (topic, use, info)

    @staticmethod
    def _corrupt_block(file, raw_file):
        return BagError(f'{file}: corrupt MCAP record before byte {raw_file.tell()}')

    @staticmethod
    def decoder(factory, schema, channel, file):
        """The decode function of `factory` for a channel; BagError if there is none."""
        if schema is None:
            raise BagError(f'{file}: topic {channel.topic} has no schema')
        try:
            return factory.decoder_for(schema, channel.message_encoding)
        except BagError:
            raise
        except Exception as err:  # unknown type, unparsable schema: say which
            raise BagError(f'{file}: cannot decode type {schema.name!r} '
                           f'({err.__class__.__name__}: {err})') from None

    def __iter__(self):
        return self.messages()


def _read_exact(stream, size):
    data = stream.read(size)
    while len(data) < size:  # a decompressing stream may return less than asked for
        more = stream.read(size - len(data))
        if not more:
            raise EOFError(f'{size} bytes wanted, {len(data)} left')
        data += more
    return data


def _record_blocks(stream, limit, file):
    """Yield bytes that hold whole MCAP records: the uncompressed records of each chunk, and
    each Schema, Channel and Message record outside chunks; the other records are skipped.

    Raises EOFError where the stream ends inside a record, RecordLengthLimitExceeded for a
    record longer than `limit` bytes.
    """
    if _read_exact(stream, len(MCAP_MAGIC)) != MCAP_MAGIC:
        raise McapError('no MCAP magic at the start')
    while True:
        head = _read_exact(stream, 9)
        opcode, length = _RECORD.unpack(head)
        if limit is not None and length > limit:
            raise RecordLengthLimitExceeded(opcode, length, limit)
        content = _read_exact(stream, length)
        if opcode == _OP_CHUNK:
            yield _chunk_records(content, file)
        elif opcode in (_OP_MESSAGE, _OP_SCHEMA, _OP_CHANNEL):
            yield head + content
        elif opcode == _OP_FOOTER:
            _read_exact(stream, len(MCAP_MAGIC))
            return


def _chunk_records(content, file):
    """The uncompressed records of a Chunk record's content."""
    compression_length = _CHUNK.unpack_from(content)[-1]
    offset = _CHUNK.size + compression_length
    compression = content[_CHUNK.size:offset].decode('utf-8')
    records_length, = struct.unpack_from('<Q', content, offset)
    offset += 8
    if offset + records_length > len(content):
        raise McapError('chunk records run past the chunk')
    records = memoryview(content)[offset:offset + records_length]
    if compression == 'zstd':
        import zstandard
        uncompressed_size = _CHUNK.unpack_from(content)[2]
        return zstandard.decompress(records, uncompressed_size)
    if compression == 'lz4':
        import lz4.frame
        return lz4.frame.decompress(records)
    if compression == '':
        return bytes(records)
    raise BagError(f'{file}: unsupported chunk compression {compression!r}')


def _decode_error(file, topic, err):
    # cdr's messages are one line and say what is wrong; other decoders' may not be.
    detail = f': {err}' if isinstance(err, cdr.CdrError) else ''
    return BagError(f'{file}: cannot decode a {topic} message ({err.__class__.__name__}{detail})')


def read_messages(path, topics=None, raw=False, decoder='fast'):
    """Yield (topic, log_time_ns, message) of a bag directory or .mcap file (see BagReader)."""
    return BagReader(path, decoder=decoder).messages(topics=topics, raw=raw)


# --- the series of a tsic_ros run -----------------------------------------------------------

TOPIC_JOINT_STATES = '/joint_states'
TOPIC_TORQUE_SENSOR = '/tsic/torque_sensor'
TOPIC_EXTERNAL_TORQUE = '/tsic/external_torque'
TOPIC_CONTROLLER_STATE = '/tsic/controller_state'
TOPIC_GROUND_TRUTH = '/tsic/plant/ground_truth'
TOPIC_DIAGNOSTICS = '/diagnostics'

# series name -> (topic, kind): 'labelled' JointState records values by name, 'wrench'
# keeps torque.z, 'joint' the JointState arrays of the (single) joint.
SERIES = {
    'controller_state': (TOPIC_CONTROLLER_STATE, 'labelled'),
    'ground_truth': (TOPIC_GROUND_TRUTH, 'labelled'),
    'torque_sensor': (TOPIC_TORQUE_SENSOR, 'wrench'),
    'external_torque': (TOPIC_EXTERNAL_TORQUE, 'wrench'),
    'joint_states': (TOPIC_JOINT_STATES, 'joint'),
}


class Run(dict):
    """Series name -> {field: numpy array}, sorted by stamp, plus what the bag said.

    Every series has `t_ns` (int64 header stamp, or the log time where a message has no
    stamp). Attributes: path, counts {topic: messages}, message_count, truncated (files
    cut short), log_start_ns / log_end_ns (receive times).
    """

    path = ''
    counts = None
    message_count = 0
    truncated = ()
    log_start_ns = None
    log_end_ns = None


class _Accumulator:
    """Scalars of one series, appended into array('d') / array('q'): per decoded message
    (:meth:`add`), per message read by cdr (:meth:`add_items`) or per many (:meth:`add_rows`).

    :param fields: names of the fields to keep (None = all).
    """

    def __init__(self, kind, fields=None):
        self.kind = kind
        self.t = array('q')
        self.fields = {}
        self._keep = None if fields is None else frozenset(fields)
        self._names = None
        self._appenders = None
        # The plan for the current cdr layout: (array, append, item index) of the fields it
        # has, (array, append) of those it lacks (NaN).
        self._layout = None
        self._present = self._missing = ()

    def _field(self, name):
        """The array of field `name`, or None if it is not kept."""
        arr = self.fields.get(name)
        if arr is None:
            if self._keep is not None and name not in self._keep:
                return None
            # A label first seen mid-run: earlier samples did not have it.
            arr = array('d', [math.nan]) * len(self.t)
            self.fields[name] = arr
            self._layout = None  # plans made before do not know this field
        return arr

    def add(self, stamp_ns, msg):
        """A decoded message (mcap_ros2, rclpy or cdr namedtuples)."""
        n = len(self.t)
        if self.kind == 'wrench':
            self._append('tau_nm', msg.wrench.torque.z)
        elif self.kind == 'joint':
            for name in ('position', 'velocity', 'effort'):
                values = getattr(msg, name)
                self._append(name, values[0] if len(values) else math.nan)
        else:
            names = msg.name
            values = msg.position
            if names != self._names:
                self._names = list(names)
                self._appenders = [self._field(k) for k in self._names]
            for arr, value in zip(self._appenders, values):
                if arr is not None:
                    arr.append(value)
        for arr in self.fields.values():
            if len(arr) <= n:  # a label this message lacks
                arr.append(math.nan)
        self.t.append(stamp_ns)

    def _append(self, name, value):
        arr = self._field(name)
        if arr is not None:
            arr.append(value)

    def add_items(self, stamp_ns, layout, items):
        """A message read by :mod:`cdr`: its layout and struct items."""
        if layout is not self._layout:
            self._plan(layout)
        for _, append, index in self._present:
            append(items[index])
        for _, append in self._missing:
            append(math.nan)
        self.t.append(stamp_ns)

    def add_rows(self, stamps_ns, layout, rows):
        """Messages of one cdr layout at once: their stamps and (n, size) uint8 rows."""
        import numpy as np
        if layout is not self._layout:
            self._plan(layout)
        # array.frombytes takes a buffer of bytes: the numpy arrays viewed as uint8.
        for arr, _, index in self._present:
            arr.frombytes(layout.column(rows, index).view(np.uint8))
        if self._missing:
            nan = np.full(len(stamps_ns), math.nan)
            for arr, _ in self._missing:
                arr.frombytes(nan.view(np.uint8))
        self.t.frombytes(np.ascontiguousarray(stamps_ns, dtype=np.int64).view(np.uint8))

    def _plan(self, layout):
        fields = layout.fields
        sources = {}  # field name -> item index, None where the layout has no value
        if self.kind == 'wrench':
            sources['tau_nm'] = fields['torque'][0] + 2
        elif self.kind == 'joint':
            for name in ('position', 'velocity', 'effort'):
                sources[name] = fields[name][0] if name in fields else None
        else:
            start, stop = fields.get('position', (0, 0))
            for i, name in enumerate(layout.names):
                sources.setdefault(name, start + i if i < stop - start else None)
        present = []
        for name, index in sources.items():
            arr = self._field(name)
            if arr is not None and index is not None:
                present.append((arr, arr.append, index))
        self._present = tuple(present)
        self._missing = tuple((arr, arr.append) for name, arr in self.fields.items()
                              if sources.get(name) is None)
        self._layout = layout

    def arrays(self):
        import numpy as np
        # Views of the arrays' buffers (no copy); reordered only if stamps go back in time.
        t = np.frombuffer(self.t, dtype=np.int64) if len(self.t) else \
            np.empty(0, dtype=np.int64)
        out = {'t_ns': t}
        for name, arr in self.fields.items():
            out[name] = np.frombuffer(arr, dtype=float) if len(arr) else np.empty(0)
        if t.size > 1 and not np.all(t[1:] >= t[:-1]):
            order = np.argsort(t, kind='stable')
            for name in out:
                out[name] = out[name][order]
        return out


def _stamp_ns(msg, log_time_ns):
    stamp = msg.header.stamp
    ns = stamp.sec * 1_000_000_000 + stamp.nanosec
    return ns if ns else log_time_ns


# Fewer messages of a channel in a block are read one by one.
_MIN_ROWS = 16


def _row_dtype(size):
    """A Message record from 8 bytes before its content, with `size` bytes of message."""
    import numpy as np
    return np.dtype([('length', '<u8'), ('channel_id', '<u2'), ('sequence', '<u4'),
                     ('log_time', '<u8'), ('publish_time', '<u8'), ('data', 'u1', (size,))])


def _read_rows(acc, fast, block, starts):
    """Add the messages at `starts` at once if they all have the decoder's layout.

    :returns: (first, last) log time, or None (nothing added) if a message does not fit.
    """
    import numpy as np
    layout = fast.layout
    if layout is None:
        length, _ = _MESSAGE_AT.unpack_from(block, starts[0] - 8)
        try:
            layout, _ = fast.read(block[starts[0] + _MESSAGE_HEAD:starts[0] + length])
        except cdr.CdrError:
            return None  # reported by _read_each
    dtype = _row_dtype(layout.size)
    joined = b''.join([block[start - 8:start - 8 + dtype.itemsize] for start in starts])
    if len(joined) != dtype.itemsize * len(starts):  # the block ends in the last message
        return None
    table = np.frombuffer(joined, dtype=dtype)
    rows = table['data']
    if not (np.all(table['length'] >= _MESSAGE_HEAD + layout.size)
            and np.all(layout.match_rows(rows))):
        return None
    log_times = table['log_time'].astype(np.int64)
    stamps = layout.stamps(rows)
    acc.add_rows(np.where(stamps != 0, stamps, log_times), layout, rows)
    return int(log_times.min()), int(log_times.max())


def _read_each(acc, fast, decode, block, starts, topic, file):
    """Add the messages at `starts` one by one; returns their (first, last) log time."""
    first, last = math.inf, -math.inf
    for start in starts:
        length, log_time = _MESSAGE_AT.unpack_from(block, start - 8)
        data = block[start + _MESSAGE_HEAD:start + length]
        items = None
        if fast is not None:
            try:
                layout, items = fast.read(data)
            except cdr.NotPlainCdr:
                pass  # for the other decoder
            except cdr.CdrError as err:
                raise _decode_error(file, topic, err) from None
        if items is not None:
            stamp = items[cdr.STAMP_SEC] * 1_000_000_000 + items[cdr.STAMP_NANOSEC]
            acc.add_items(stamp or log_time, layout, items)
        else:
            try:
                msg = decode(data)
            except Exception as err:  # a decoder error names no file: add it
                raise _decode_error(file, topic, err) from None
            acc.add(_stamp_ns(msg, log_time), msg)
        first = min(first, log_time)
        last = max(last, log_time)
    return first, last


# What the metrics and figures use; /joint_states repeats controller_state's angle, and
# skipping its decoding saves a fifth of the reading time.
DEFAULT_SERIES = ('controller_state', 'ground_truth', 'torque_sensor', 'external_torque')


def load_run(path, require=(TOPIC_CONTROLLER_STATE,), decoder='fast',
             series=DEFAULT_SERIES, fields=None):
    """Read the tsic_ros series of a bag in one streaming pass (only scalars are kept).

    :param require: topics that must have messages, else BagError.
    :param series: names of :data:`SERIES` to keep (the others are only counted).
    :param fields: {series name: names of the fields to keep}; a series not in it keeps
        every field (default: all). `t_ns` is always kept.
    :returns: :class:`Run`.
    :raises BagError: bad path, not MCAP, corrupt, empty bag, required topics missing.
    """
    reader = BagReader(path, decoder=decoder)
    known = reader.topics()
    if known is not None and known:
        missing = [t for t in require if t not in known]
        if missing:
            raise BagError(f'{path}: bag has no {", ".join(missing)} topic '
                           f'(topics: {", ".join(sorted(known)) or "none"})')
    fields = fields or {}
    by_topic = {SERIES[name][0]: (name, _Accumulator(SERIES[name][1], fields.get(name)))
                for name in series}
    factory = None
    decoders = {}  # (topic, type): (cdr decoder, other decoder), across files

    def other_decoder(schema, channel, file):
        nonlocal factory
        if factory is None:
            factory = _RclpyDecoders() if decoder == 'rclpy' else _McapRos2Decoders()
        return reader.decoder(factory, schema, channel, file)

    def prepare(topic, schema, channel, file):
        key = (topic, schema.name if schema is not None else '')
        found = decoders.get(key)
        if found is None:
            fast = None
            if decoder == 'fast' and schema is not None:
                fast = cdr.decoder_for(schema.name, schema.encoding, schema.data,
                                       channel.message_encoding)
            if fast is None:
                decode = other_decoder(schema, channel, file)
            else:  # the other decoder only for messages that cdr does not read
                decode = _lazy(lambda: other_decoder(schema, channel, file))
            found = decoders[key] = (fast, decode)
        return (by_topic[topic][1],) + found + (topic, file)

    log_start, log_end = math.inf, -math.inf
    for block, batches in reader.batches(by_topic, prepare):
        for (acc, fast, decode, topic, file), starts in batches:
            span = None
            if fast is not None and len(starts) >= _MIN_ROWS:
                span = _read_rows(acc, fast, block, starts)
            if span is None:
                span = _read_each(acc, fast, decode, block, starts, topic, file)
            log_start = min(log_start, span[0])
            log_end = max(log_end, span[1])
    total = sum(reader.counts.values())
    if total == 0:
        raise BagError(f'{path}: empty bag (no messages)')
    missing = [t for t in require if not reader.counts.get(t)]
    if missing:
        raise BagError(f'{path}: no messages on {", ".join(missing)} '
                       f'(topics: {", ".join(sorted(reader.counts))})')
    run = Run()
    for name, acc in by_topic.values():
        if len(acc.t):
            run[name] = acc.arrays()
    run.path = reader.path
    run.counts = dict(reader.counts)
    run.message_count = total
    run.truncated = list(reader.truncated)
    run.log_start_ns = log_start if log_end >= log_start else None
    run.log_end_ns = log_end if log_end >= log_start else None
    return run
