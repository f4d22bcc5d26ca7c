"""Streaming reader of rosbag2 bags with MCAP storage, and of single .mcap files.

Reads what :mod:`tsic_ros.analysis.bag_writer` writes and what `ros2 bag record -s mcap`
writes (also with `--compression-mode file`, `.mcap.zstd`), one message at a time, in file
order, with the mcap library's non-seeking reader: files without a summary and files cut
short by a crash are read up to the last complete chunk, then reading stops cleanly and the
file is listed in :attr:`BagReader.truncated`.

Messages are decoded with mcap_ros2's CDR decoder from the schema stored in the file; it
needs no ROS environment and is the faster on this project's mix of topics (measured, CPU
time: WrenchStamped 42k/s vs 21k/s with rclpy's deserialize_message, JointState 24k/s vs
30k/s; a 60 s, 300k-message run loads in 12.5 s vs 16.1 s). `decoder='rclpy'` gives the
generated message classes instead, `raw=True` the serialized bytes (~80k msgs/s).

Bad inputs raise :class:`~tsic_ros.exceptions.BagError` with a one-line message that names
the file. Times are integers in nanoseconds.
"""

import math
import os
import re
import struct
from collections import namedtuple

import yaml
from mcap.exceptions import McapError, RecordLengthLimitExceeded
from mcap.reader import NonSeekingReader, SeekingReader

from tsic_ros.exceptions import BagError

MCAP_MAGIC = b'\x89MCAP0\r\n'
ZSTD_MAGIC = b'\x28\xb5\x2f\xfd'

BagMessage = namedtuple('BagMessage', ['topic', 'log_time_ns', 'message'])
BagMessage.__doc__ = 'One message: topic name, log (receive) time in ns, decoded or raw msg.'

_SPLIT_INDEX = re.compile(r'_(\d+)\.mcap(?:\.zstd)?$')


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

    def decoder_for(self, schema):
        package, _, name = schema.name.split('/')
        cls = getattr(self._import(f'{package}.msg'), name)
        deserialize = self._deserialize
        return lambda data: deserialize(data, cls)


class _McapRos2Decoders:
    """Decode with mcap_ros2's dynamic decoder from the schema text."""

    def __init__(self):
        from mcap_ros2.decoder import DecoderFactory
        self._factory_class = DecoderFactory

    def decoder_for(self, schema):
        # A new factory per type: factories cache by schema id, and ids restart in each file.
        decoder = self._factory_class().decoder_for('cdr', schema)
        if decoder is None:
            raise BagError(f'no ros2msg schema for {schema.name!r}')
        return decoder


class BagReader:
    """A rosbag2 bag directory or a single .mcap file, read as a stream.

    :param path: bag directory (with or without metadata.yaml) or .mcap / .mcap.zstd file.
    :param decoder: 'mcap_ros2' (default) or 'rclpy'.
    """

    def __init__(self, path, decoder='mcap_ros2'):
        self.path = os.fspath(path)
        if decoder not in ('mcap_ros2', 'rclpy'):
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
        wanted = None if topics is None else frozenset(topics)
        self.counts = {}
        self.types = {}
        self.truncated = []
        factory = None
        if not raw:
            factory = _RclpyDecoders() if self._decoder_name == 'rclpy' else _McapRos2Decoders()
        decoders_by_type = {}
        counts = self.counts
        for file in self.files:
            raw_file, stream = self._open_stream(file)
            size = os.fstat(raw_file.fileno()).st_size
            # No record is longer than its file: a longer length field is where a cut-off
            # file ends (or corruption), not a record to allocate memory for.
            limit = None if stream is not raw_file else size
            # per channel id (ids are per file): (topic, decoder or None, wanted)
            channel_info = {}
            try:
                iterator = NonSeekingReader(stream, record_size_limit=limit).iter_messages(
                    log_time_order=False)
                while True:
                    try:
                        schema, channel, record = next(iterator)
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
                    info = channel_info.get(record.channel_id)
                    if info is None:
                        topic = channel.topic
                        type_name = schema.name if schema is not None else ''
                        self.types.setdefault(topic, type_name)
                        use = wanted is None or topic in wanted
                        decode = None
                        if use and not raw:
                            if schema is None:
                                raise BagError(f'{file}: topic {topic} has no schema')
                            decode = decoders_by_type.get(type_name)
                            if decode is None:
                                decode = self._decoder(factory, schema, file)
                                decoders_by_type[type_name] = decode
                        info = (topic, decode, use)
                        channel_info[record.channel_id] = info
                    topic, decode, use = info
                    counts[topic] = counts.get(topic, 0) + 1
                    if not use:
                        continue
                    if decode is None:
                        yield BagMessage(topic, record.log_time, record.data)
                    else:
                        try:
                            message = decode(record.data)
                        except Exception as err:  # a decoder error names no file: add it
                            raise BagError(f'{file}: cannot decode a {topic} message '
                                           f'({err.__class__.__name__})') from None
                        yield BagMessage(topic, record.log_time, message)
            finally:
                raw_file.close()

    @staticmethod
    def _decoder(factory, schema, file):
        try:
            return factory.decoder_for(schema)
        except BagError:
            raise
        except Exception as err:  # unknown type, unparsable schema: say which
            raise BagError(f'{file}: cannot decode type {schema.name!r} '
                           f'({err.__class__.__name__}: {err})') from None

    def __iter__(self):
        return self.messages()


def read_messages(path, topics=None, raw=False, decoder='mcap_ros2'):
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
    """Scalars of one series, appended per message into array('d') / array('q')."""

    def __init__(self, kind):
        from array import array
        self._array = array
        self.kind = kind
        self.t = array('q')
        self.fields = {}
        self._names = None
        self._appenders = None

    def _field(self, name):
        arr = self.fields.get(name)
        if arr is None:
            # A label first seen mid-run: earlier samples did not have it.
            arr = self._array('d', [math.nan]) * len(self.t)
            self.fields[name] = arr
        return arr

    def add(self, stamp_ns, msg):
        n = len(self.t)
        if self.kind == 'wrench':
            self._field('tau_nm').append(msg.wrench.torque.z)
        elif self.kind == 'joint':
            for name in ('position', 'velocity', 'effort'):
                values = getattr(msg, name)
                self._field(name).append(values[0] if len(values) else math.nan)
        else:
            names = msg.name
            values = msg.position
            if names != self._names:
                self._names = list(names)
                self._appenders = [self._field(k).append for k in self._names]
            if len(values) == len(self._appenders):
                for append, value in zip(self._appenders, values):
                    append(value)
            else:
                for name, value in zip(self._names, values):
                    self._field(name).append(value)
            for arr in self.fields.values():
                if len(arr) <= n:  # a label this message lacks
                    arr.append(math.nan)
        self.t.append(stamp_ns)

    def arrays(self):
        import numpy as np
        t = np.frombuffer(self.t, dtype=np.int64).copy() if len(self.t) else \
            np.empty(0, dtype=np.int64)
        order = np.argsort(t, kind='stable')
        out = {'t_ns': t[order]}
        for name, arr in self.fields.items():
            out[name] = np.asarray(arr, dtype=float)[order]
        return out


def _stamp_ns(msg, log_time_ns):
    stamp = msg.header.stamp
    ns = stamp.sec * 1_000_000_000 + stamp.nanosec
    return ns if ns else log_time_ns


# What the metrics and figures use; /joint_states repeats controller_state's angle, and
# skipping its decoding saves a fifth of the reading time.
DEFAULT_SERIES = ('controller_state', 'ground_truth', 'torque_sensor', 'external_torque')


def load_run(path, require=(TOPIC_CONTROLLER_STATE,), decoder='mcap_ros2',
             series=DEFAULT_SERIES):
    """Read the tsic_ros series of a bag in one streaming pass (only scalars are kept).

    :param require: topics that must have messages, else BagError.
    :param series: names of :data:`SERIES` to keep (the others are only counted).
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
    by_topic = {SERIES[name][0]: (name, _Accumulator(SERIES[name][1])) for name in series}
    log_start = log_end = None
    for topic, log_time, msg in reader.messages(topics=by_topic):
        by_topic[topic][1].add(_stamp_ns(msg, log_time), msg)
        if log_start is None or log_time < log_start:
            log_start = log_time
        if log_end is None or log_time > log_end:
            log_end = log_time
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
    run.log_start_ns = log_start
    run.log_end_ns = log_end
    return run
