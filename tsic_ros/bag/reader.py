"""Streaming reader of rosbag2 bags with MCAP storage, and of single .mcap files.

Reads what :mod:`tsic_ros.bag.writer` writes and what `ros2 bag record -s mcap`
writes (also with `--compression-mode file`, `.mcap.zstd`), one message at a time, in file
order: the bag directory and its metadata.yaml are read here, the records are split by
:mod:`tsic_ros.bag.scanner`, the messages decoded by :mod:`tsic_ros.bag.decoders`
(`decoder=`: 'fast', 'mcap_ros2' or 'rclpy'); `raw=True` gives the serialized bytes. Files
without a summary and files cut short by a crash are read up to the last complete chunk,
then reading stops cleanly and the file is listed in :attr:`BagReader.truncated`.

Bad inputs raise :class:`~tsic_ros.exceptions.BagError` with a one-line message that names
the file. Times are integers in nanoseconds.
"""

import os
import re
from collections import namedtuple

import yaml
from mcap.reader import SeekingReader

from tsic_ros.bag import decoders, scanner
from tsic_ros.exceptions import BagError

__all__ = ['BagMessage', 'BagReader', 'read_messages']

BagMessage = namedtuple('BagMessage', ['topic', 'log_time_ns', 'message'])
BagMessage.__doc__ = 'One message: topic name, log (receive) time in ns, decoded or raw msg.'

_SPLIT_INDEX = re.compile(r'_(\d+)\.mcap(?:\.zstd)?$')


def _sort_key(name):
    match = _SPLIT_INDEX.search(name)
    return (int(match.group(1)) if match else -1, name)


class BagReader:
    """A rosbag2 bag directory or a single .mcap file, read as a stream.

    :param path: bag directory (with or without metadata.yaml) or .mcap / .mcap.zstd file.
    :param decoder: 'fast' (default), 'mcap_ros2' or 'rclpy' (see :mod:`~tsic_ros.bag.decoders`).
    """

    def __init__(self, path, decoder='fast'):
        self.path = os.fspath(path)
        if decoder not in decoders.DECODERS:
            raise BagError(f'unknown decoder {decoder!r}')
        self._decoder_name = decoder
        self.metadata = None
        self.files = self._find_files()
        for file in self.files:
            scanner.check_magic(file)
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
                except scanner.DECODE_ERRORS + (OSError,):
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

    def messages(self, topics=None, raw=False):
        """Yield :class:`BagMessage` (topic, log_time_ns, message) in file order.

        :param topics: iterable of topic names to yield (None = all); messages of the other
            topics are still counted in :attr:`counts`.
        :param raw: yield the serialized bytes instead of decoded messages.
        """
        factory = None if raw else decoders.by_name(self._decoder_name)
        by_type = {}  # (topic, type): decoder, across files

        def prepare(topic, schema, channel, file):
            if factory is None:
                return topic, None, file
            key = (topic, schema.name if schema is not None else '')
            decode = by_type.get(key)
            if decode is None:
                decode = by_type[key] = decoders.channel_decoder(factory, schema, channel,
                                                                 file)
            return topic, decode, file

        for (topic, decode, file), log_time, data in self.serialized(topics, prepare):
            if decode is None:
                yield BagMessage(topic, log_time, data)
                continue
            try:
                message = decode(data)
            except Exception as err:  # a decoder error names no file: add it
                raise decoders.decode_error(file, topic, err) from None
            yield BagMessage(topic, log_time, message)

    def serialized(self, topics, prepare):
        """Yield (info, log_time_ns, data) of the messages of `topics` (None = all) in file
        order; info is what prepare(topic, schema, channel, file) returned for the channel.
        """
        return scanner.serialized(self.batches(topics, prepare))

    def batches(self, topics, prepare):
        """Yield (block, [(info, starts), ...]) per block of records of the files (see
        :func:`tsic_ros.bag.scanner.batches`). Every message is counted in :attr:`counts`;
        :attr:`types` gets each topic's type, :attr:`truncated` the files cut short.
        """
        self.counts, self.types, self.truncated = {}, {}, []
        yield from scanner.batches(self.files, topics, prepare, self.counts, self.types,
                                   self.truncated)

    def __iter__(self):
        return self.messages()


def read_messages(path, topics=None, raw=False, decoder='fast'):
    """Yield (topic, log_time_ns, message) of a bag directory or .mcap file (see BagReader)."""
    return BagReader(path, decoder=decoder).messages(topics=topics, raw=raw)
