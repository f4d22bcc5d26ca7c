"""rosbag2 bag writer: a bag directory with `metadata.yaml` and MCAP storage files.

The layout is what `ros2 bag record -s mcap` writes on Jazzy (rosbag2 metadata version 9):

- `<bag>/metadata.yaml`: `rosbag2_bagfile_information` with topics and message counts,
  offered QoS profiles, type description hashes, the storage files, times in ns.
- `<bag>/<bag>_<i>.mcap`: profile `ros2`, one `ros2msg` schema per type holding the full
  message definition with its dependencies (rosbag2's concatenated format), channels with
  message encoding `cdr` and metadata `offered_qos_profiles` / `topic_type_hash`, chunked
  and compressed data, a `rosbag2` Metadata record with the serialized bag information, and
  a summary with statistics and indexes.

Messages are stored as the serialized bytes given (no re-encoding). Chunks are closed by
this module (by size and, optionally, age) and the file is flushed to the OS after each one,
and `metadata.yaml` is rewritten after each chunk: a process killed with SIGKILL leaves a
readable bag that lacks at most the chunk in progress.

Times are integers in nanoseconds (since the epoch, or simulated time); sizes in bytes.
"""

import json
import os
import re
import sys
import time

from mcap.writer import CompressionType, IndexType, Writer

from tsic_ros.exceptions import BagError

METADATA_VERSION = 9
STORAGE_ID = 'mcap'
PROFILE = 'ros2'
SCHEMA_ENCODING = 'ros2msg'
MESSAGE_ENCODING = 'cdr'
LIBRARY = 'tsic_ros.bag_writer'
DEFAULT_CHUNK_SIZE = 1024 * 1024
COMPRESSIONS = {
    'zstd': CompressionType.ZSTD,
    'lz4': CompressionType.LZ4,
    'none': CompressionType.NONE,
}
# rosbag2 writes time_point::max() as the start of a bag that has no message yet.
_NO_START = 2 ** 63 - 1
# Bytes a Message record adds to a chunk besides its payload: opcode, length, channel id,
# sequence, log time, publish time.
_MESSAGE_OVERHEAD = 1 + 8 + 2 + 4 + 8 + 8
# rmw's RMW_DURATION_INFINITE as rosbag2 writes it (sec, nsec).
_INFINITE = (9223372036, 854775807)

# The field-type pattern and primitive set of rosbag2_storage_mcap's message definition
# cache, so that the dependency order (and so the schema text) is the same as rosbag2's.
_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_TYPE_NAME = re.compile(r'^([a-zA-Z][a-zA-Z0-9_]*)/((?:msg|srv)/)?([a-zA-Z][a-zA-Z0-9_]*)$')
_PRIMITIVES = frozenset((
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
    'int32', 'uint32', 'int64', 'uint64', 'string'))
_SEPARATOR = '=' * 80 + '\n'


def _share_dir(package):
    """Share directory of an installed ROS package (ament index, else this Python's prefix)."""
    try:
        from ament_index_python.packages import get_package_share_directory
        return get_package_share_directory(package)
    except Exception:  # no ament index (plain environment): the venv prefix is one
        candidate = os.path.join(sys.prefix, 'share', package)
        if os.path.isdir(candidate):
            return candidate
        raise BagError(f'message package {package!r} is not installed') from None


def _split_type(type_name):
    """'pkg/msg/Type' or 'pkg/Type' -> (pkg, 'msg', Type)."""
    match = _TYPE_NAME.match(type_name)
    if match is None:
        raise BagError(f'message type name {type_name!r} is not pkg/msg/Type')
    return match.group(1), (match.group(2) or 'msg/').rstrip('/'), match.group(3)


def _read_msg_file(type_name):
    package, namespace, name = _split_type(type_name)
    path = os.path.join(_share_dir(package), namespace, name + '.msg')
    try:
        with open(path, encoding='utf-8') as f:
            return package, f.read()
    except OSError:
        raise BagError(f'no message definition for {type_name!r} ({path})') from None


def message_definition(type_name):
    """Full `ros2msg` text of a message type, as rosbag2's MCAP storage plugin writes it.

    The type's own `.msg` text, then each dependency once, depth first in sorted order, each
    after a line of 80 '=' and a line 'MSG: pkg/Type'.
    """
    seen = set()

    def append(name, depth):
        if depth <= 0:
            raise BagError(f'message definition of {type_name!r} nests too deeply')
        package, text = _read_msg_file(name)
        deps = set()
        for match in _FIELD_TYPE.finditer(text):
            field_type = match.group(1)
            if field_type in _PRIMITIVES:
                continue
            deps.add(field_type if '/' in field_type else f'{package}/{field_type}')
        parts = [text]
        for dep in sorted(deps):
            if dep not in seen:
                seen.add(dep)
                parts.append('\n' + _SEPARATOR + 'MSG: ' + dep + '\n' + append(dep, depth - 1))
        return ''.join(parts)

    return append(type_name, 50)


def starts_with_header(type_name):
    """True if the type's first field is a std_msgs/Header.

    Its stamp is then the first 8 bytes of the CDR payload (after the 4-byte encapsulation
    header): int32 sec, uint32 nanosec.
    """
    package, text = _read_msg_file(type_name)
    for line in text.splitlines():
        line = line.split('#', 1)[0].strip()
        if line:
            first = line.split()[0]
            return first == 'std_msgs/Header' or (package == 'std_msgs' and first == 'Header')
    return False


def type_description_hash(type_name):
    """RIHS01 type hash of a message type from its installed type description, or ''."""
    try:
        package, namespace, name = _split_type(type_name)
        path = os.path.join(_share_dir(package), namespace, name + '.json')
        with open(path, encoding='utf-8') as f:
            hashes = json.load(f).get('type_hashes', [])
    except (BagError, OSError, ValueError):
        return ''
    full = f'{package}/{namespace}/{name}'
    for entry in hashes:
        if entry.get('type_name') == full:
            return entry.get('hash_string', '')
    return ''


def _duration(ns):
    """(sec, nsec) of a duration in ns the way rmw_time_t holds it; 'infinite' saturates."""
    ns = int(ns)
    if ns >= 2 ** 63 - 1 or ns < 0:
        return _INFINITE
    return ns // 1_000_000_000, ns % 1_000_000_000


def qos_to_dict(qos):
    """A QoS profile (rclpy `QoSProfile` or duck-typed) as rosbag2 v9 records it.

    Enums become rmw's lowercase names ('keep_last', 'reliable', ...), durations (sec, nsec).
    """
    def name(policy):
        raw = getattr(policy, 'name', policy)
        return str(raw).lower()

    def dur(value):
        ns = getattr(value, 'nanoseconds', value)
        sec, nsec = _duration(ns)
        return {'sec': sec, 'nsec': nsec}

    return {
        'history': name(qos.history),
        'depth': int(qos.depth),
        'reliability': name(qos.reliability),
        'durability': name(qos.durability),
        'deadline': dur(qos.deadline),
        'lifespan': dur(qos.lifespan),
        'liveliness': name(qos.liveliness),
        'liveliness_lease_duration': dur(qos.liveliness_lease_duration),
        'avoid_ros_namespace_conventions': bool(qos.avoid_ros_namespace_conventions),
    }


# --- a small YAML emitter in yaml-cpp's block style (what rosbag2 writes) -------------------

_PLAIN = re.compile(r'^[A-Za-z_/][A-Za-z0-9_/.\-]*$')
_RESERVED = frozenset(('true', 'false', 'yes', 'no', 'on', 'off', 'null', 'y', 'n', '~'))


def _scalar(value):
    if value is None:
        return '~'
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, (int, float)):
        return repr(value)
    text = str(value)
    if _PLAIN.match(text) and text.lower() not in _RESERVED:
        return text
    return json.dumps(text)  # a JSON string is a valid YAML double-quoted scalar


def _emit(value, indent, lines):
    pad = ' ' * indent
    if isinstance(value, dict):
        for key, item in value.items():
            if isinstance(item, (dict, list)) and item:
                lines.append(f'{pad}{key}:')
                _emit(item, indent + 2, lines)
            elif isinstance(item, list):
                lines.append(f'{pad}{key}: []')
            elif isinstance(item, dict):
                lines.append(f'{pad}{key}: {{}}')
            else:
                lines.append(f'{pad}{key}: {_scalar(item)}')
    elif isinstance(value, list):
        for item in value:
            if isinstance(item, (dict, list)) and item:
                sub = []
                _emit(item, indent + 2, sub)
                # The first line of the item goes after the dash.
                sub[0] = f'{pad}- ' + sub[0][indent + 2:]
                lines.extend(sub)
            else:
                lines.append(f'{pad}- {_scalar(item) if not isinstance(item, list) else "[]"}')


def to_yaml(value, indent=0):
    """Block-style YAML text of nested dicts/lists/scalars, without a trailing newline."""
    if isinstance(value, list) and not value:
        return '[]'
    lines = []
    _emit(value, indent, lines)
    return '\n'.join(lines)


def qos_profiles_yaml(profiles):
    """The `offered_qos_profiles` channel metadata string (rosbag2's YAML::Dump of the list)."""
    return to_yaml([dict(p) for p in profiles])


class _Topic:
    """Per-topic state: metadata as recorded, and the channel id in the current file."""

    __slots__ = ('name', 'type', 'serialization_format', 'qos', 'type_hash', 'definition',
                 'count', 'channel_id')

    def __init__(self, name, msg_type, serialization_format, qos, type_hash, definition):
        self.name = name
        self.type = msg_type
        self.serialization_format = serialization_format
        self.qos = qos
        self.type_hash = type_hash
        self.definition = definition
        self.count = 0
        self.channel_id = 0


class _FileInfo:
    __slots__ = ('path', 'start', 'end', 'count')

    def __init__(self, path):
        self.path = path
        self.start = _NO_START
        self.end = 0
        self.count = 0


class BagWriter:
    """Write a rosbag2 bag directory with MCAP storage.

    :param path: bag directory to create (must not exist, or be an empty directory).
    :param compression: chunk compression, 'zstd', 'lz4' or 'none'.
    :param chunk_size: uncompressed chunk size in bytes at which a chunk is closed.
    :param chunk_max_duration_s: also close a chunk this many wall-clock seconds after its
        first message (0 = off); bounds what a crash can lose on a slow recording.
    :param max_bag_size_bytes: start a new storage file when this size would be exceeded
        (0 = no split by size).
    :param max_bag_duration_s: start a new storage file when its messages span this many
        seconds of log time (0 = no split by duration).
    :param ros_distro: recorded in the metadata (default: $ROS_DISTRO or 'jazzy').
    :param custom_data: str -> str pairs recorded in the metadata.
    """

    def __init__(self, path, *, compression='zstd', chunk_size=DEFAULT_CHUNK_SIZE,
                 chunk_max_duration_s=0.0, max_bag_size_bytes=0, max_bag_duration_s=0.0,
                 ros_distro=None, custom_data=None):
        if compression not in COMPRESSIONS:
            raise BagError(f'compression {compression!r} is not one of {sorted(COMPRESSIONS)}')
        if chunk_size <= 0 or max_bag_size_bytes < 0 or max_bag_duration_s < 0 \
                or chunk_max_duration_s < 0:
            raise BagError('chunk size must be > 0 and split limits >= 0')
        self._path = os.path.abspath(os.fspath(path))
        self._name = os.path.basename(self._path.rstrip(os.sep)) or 'bag'
        if os.path.exists(self._path) and (not os.path.isdir(self._path)
                                           or os.listdir(self._path)):
            raise BagError(f'{self._path}: bag path exists already')
        try:
            os.makedirs(self._path, exist_ok=True)
        except OSError as err:
            raise BagError(f'{self._path}: cannot create bag directory ({err.strerror})') \
                from None
        self._compression = COMPRESSIONS[compression]
        self._chunk_size = int(chunk_size)
        self._chunk_max_age = float(chunk_max_duration_s)
        self._max_size = int(max_bag_size_bytes)
        self._max_duration_ns = int(max_bag_duration_s * 1e9)
        self._splits = bool(self._max_size or self._max_duration_ns)
        self._ros_distro = ros_distro or os.environ.get('ROS_DISTRO', 'jazzy')
        self._custom_data = dict(custom_data or {})
        self._topics = {}
        self._schema_ids = {}
        self._files = []
        self._start = _NO_START
        self._end = 0
        self._count = 0
        self._closed = False
        self._stream = None
        self._mcap = None
        self._pending = 0
        self._flushed_bytes = 0
        self._chunk_started = 0.0
        self._open_file()

    # --- public ----------------------------------------------------------------------------

    @property
    def path(self):
        """Absolute path of the bag directory."""
        return self._path

    @property
    def files(self):
        """Storage file names (relative to the bag directory), in order."""
        return [f.path for f in self._files]

    @property
    def message_count(self):
        """Messages written so far, all topics."""
        return self._count

    @property
    def topic_counts(self):
        """Messages written so far per topic name."""
        return {t.name: t.count for t in self._topics.values()}

    def has_topic(self, name):
        """True if the topic has been added."""
        return name in self._topics

    def add_topic(self, name, msg_type, *, offered_qos_profiles=(), type_hash=None,
                  serialization_format=MESSAGE_ENCODING, definition=None):
        """Add a topic: its schema and channel go into the current (and every later) file.

        :param name: topic name, e.g. '/tsic/torque_sensor'.
        :param msg_type: 'pkg/msg/Type'.
        :param offered_qos_profiles: the publishers' QoS, as dicts (see :func:`qos_to_dict`)
            or QoS profile objects.
        :param type_hash: RIHS01 hash; default from the installed type description.
        :param definition: full `ros2msg` text; default built from the installed .msg files.
        """
        if self._closed:
            raise BagError(f'{self._path}: bag is closed')
        if name in self._topics:
            return
        profiles = [p if isinstance(p, dict) else qos_to_dict(p) for p in offered_qos_profiles]
        if definition is None:
            definition = message_definition(msg_type)
        if type_hash is None:
            type_hash = type_description_hash(msg_type)
        topic = _Topic(name, msg_type, serialization_format, profiles, type_hash, definition)
        self._topics[name] = topic
        self._register(topic)
        self._write_metadata_yaml()

    def write(self, topic, data, log_time_ns, publish_time_ns=None, sequence=0):
        """Write one serialized message as given.

        :param topic: topic name (added before with :meth:`add_topic`).
        :param data: serialized (CDR) bytes.
        :param log_time_ns: receive time, ns.
        :param publish_time_ns: message stamp / send time, ns (default: the log time).
        """
        info = self._topics.get(topic)
        if info is None:
            raise BagError(f'{self._path}: topic {topic!r} was not added')
        if self._closed:
            raise BagError(f'{self._path}: bag is closed')
        current = self._files[-1]
        if self._splits and current.count and self._must_split(current, log_time_ns, len(data)):
            self._split()
            current = self._files[-1]
        if publish_time_ns is None:
            publish_time_ns = log_time_ns
        if self._pending == 0:
            self._chunk_started = time.monotonic()
        self._mcap.add_message(info.channel_id, log_time_ns, data, publish_time_ns, sequence)
        self._pending += _MESSAGE_OVERHEAD + len(data)
        info.count += 1
        self._count += 1
        current.count += 1
        if log_time_ns < current.start:
            current.start = log_time_ns
            if log_time_ns < self._start:
                self._start = log_time_ns
        if log_time_ns > current.end:
            current.end = log_time_ns
            if log_time_ns > self._end:
                self._end = log_time_ns
        if self._pending >= self._chunk_size or (
                self._chunk_max_age and time.monotonic() - self._chunk_started
                >= self._chunk_max_age):
            self.flush()

    def flush(self):
        """Close the chunk in progress, hand the file to the OS and update metadata.yaml."""
        if self._closed or self._mcap is None:
            return
        if self._pending:
            self._mcap.flush()  # finalizes the chunk and flushes the stream
            self._pending = 0
            self._flushed_bytes = self._stream.tell()
            self._write_metadata_yaml()

    def poll(self):
        """Close the chunk in progress if it is older than `chunk_max_duration_s`.

        For a writer that waits for messages: call it now and then while idle, so that a
        slow topic's last messages do not wait in memory for the next message.
        """
        if self._pending and self._chunk_max_age and \
                time.monotonic() - self._chunk_started >= self._chunk_max_age:
            self.flush()

    def close(self):
        """Finish the current file (summary, statistics) and write the final metadata."""
        if self._closed:
            return
        self._finish_file()
        self._closed = True
        self._write_metadata_yaml()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    # --- internals -------------------------------------------------------------------------

    def _must_split(self, current, log_time_ns, size):
        if self._max_size and self._flushed_bytes + self._pending + _MESSAGE_OVERHEAD + size \
                > self._max_size:
            return True
        return bool(self._max_duration_ns and log_time_ns - current.start >= self._max_duration_ns)

    def _open_file(self):
        index = len(self._files)
        relative = f'{self._name}_{index}.mcap'
        try:
            self._stream = open(os.path.join(self._path, relative), 'wb')
        except OSError as err:
            raise BagError(f'{self._path}/{relative}: cannot create ({err.strerror})') from None
        # The library's own chunking is switched off (huge chunk size): this class closes
        # chunks itself so that it knows when data reached the OS.
        self._mcap = Writer(self._stream, chunk_size=2 ** 62, compression=self._compression,
                            index_types=IndexType.ALL, use_chunking=True,
                            use_statistics=True, use_summary_offsets=True)
        self._mcap.start(profile=PROFILE, library=LIBRARY)
        self._schema_ids = {}
        self._pending = 0
        self._files.append(_FileInfo(relative))
        for topic in self._topics.values():
            self._register(topic)
        # The header and the schemas/channels reach the disk now, and metadata.yaml names
        # the file: a crash from here on leaves a bag that readers can open.
        self._mcap.flush()
        self._flushed_bytes = self._stream.tell()
        self._write_metadata_yaml()

    def _register(self, topic):
        schema_id = self._schema_ids.get(topic.type)
        if schema_id is None:
            schema_id = self._mcap.register_schema(
                topic.type, SCHEMA_ENCODING, topic.definition.encode('utf-8'))
            self._schema_ids[topic.type] = schema_id
        metadata = {'offered_qos_profiles': qos_profiles_yaml(topic.qos),
                    'topic_type_hash': topic.type_hash}
        topic.channel_id = self._mcap.register_channel(
            topic.name, topic.serialization_format, schema_id, metadata)

    def _finish_file(self):
        self._pending = 0
        # rosbag2 stores the bag information in each file just before closing it.
        self._mcap.add_metadata('rosbag2', {
            'serialized_metadata': to_yaml(self._bag_info()),
            'ROS_DISTRO': self._ros_distro,
        })
        self._mcap.finish()
        self._stream.close()
        self._mcap = None
        self._stream = None

    def _split(self):
        self._finish_file()
        self._open_file()

    def _bag_info(self):
        topics = [{
            'topic_metadata': {
                'name': t.name,
                'type': t.type,
                'serialization_format': t.serialization_format,
                'offered_qos_profiles': t.qos,
                'type_description_hash': t.type_hash,
            },
            'message_count': t.count,
        } for t in self._topics.values()]
        files = [{
            'path': f.path,
            'starting_time': {'nanoseconds_since_epoch': f.start},
            'duration': {'nanoseconds': f.end - f.start if f.count else 0},
            'message_count': f.count,
        } for f in self._files]
        return {
            'version': METADATA_VERSION,
            'storage_identifier': STORAGE_ID,
            'duration': {'nanoseconds': self._end - self._start if self._count else 0},
            'starting_time': {'nanoseconds_since_epoch': self._start},
            'message_count': self._count,
            'topics_with_message_count': topics,
            # Chunk compression is internal to MCAP: rosbag2 records no bag-level compression.
            'compression_format': '',
            'compression_mode': '',
            'relative_file_paths': [f.path for f in self._files],
            'files': files,
            'custom_data': self._custom_data or None,
            'ros_distro': self._ros_distro,
        }

    def _write_metadata_yaml(self):
        text = to_yaml({'rosbag2_bagfile_information': self._bag_info()}) + '\n'
        target = os.path.join(self._path, 'metadata.yaml')
        tmp = target + '.tmp'
        # Write then rename, so a kill never leaves a half-written metadata.yaml.
        with open(tmp, 'w', encoding='utf-8') as f:
            f.write(text)
        os.replace(tmp, target)
