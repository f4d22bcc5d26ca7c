"""MCAP files split into records with struct: blocks of records, and where in them each
channel's messages start.

A block is the uncompressed records of a chunk, or one Schema, Channel or Message record
outside chunks; a Message record is found with one struct call. The mcap library reads only
the Schema and Channel records (its streaming reader builds an object per message and per
message-index entry, which took longer than decoding). A file compressed as a whole
(`.mcap.zstd`) is read through zstandard. A file cut short by a crash is read up to the last
complete chunk, then scanning stops cleanly and the file is listed as truncated.
"""

import io
import os
import struct

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError, RecordLengthLimitExceeded
from mcap.opcode import Opcode
from mcap.records import Channel, Schema

from tsic_ros.exceptions import BagError

__all__ = ['DECODE_ERRORS', 'MCAP_MAGIC', 'MESSAGE_AT', 'MESSAGE_HEAD', 'ZSTD_MAGIC',
           'batches', 'check_magic', 'serialized']

MCAP_MAGIC = b'\x89MCAP0\r\n'
ZSTD_MAGIC = b'\x28\xb5\x2f\xfd'

# A record inside a chunk: opcode, content length; a Message record's content starts with
# channel id, sequence, log time, publish time (22 bytes), then the serialized message.
_RECORD = struct.Struct('<BQ')
_RECORD_HEAD = struct.Struct('<BQH')  # and a Message record's channel id
MESSAGE_HEAD = 22
# From 8 bytes before a Message record's content: its length and log time.
MESSAGE_AT = struct.Struct('<Q6xQ')
# Chunk: message start and end time, uncompressed size and CRC, compression's length.
_CHUNK = struct.Struct('<QQQII')
_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK, _OP_FOOTER = (int(op) for op in (
    Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE, Opcode.CHUNK, Opcode.FOOTER))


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


DECODE_ERRORS = _decode_errors()


def check_magic(file):
    """BagError unless `file` starts as an MCAP file (or a zstd-compressed one)."""
    try:
        with open(file, 'rb') as f:
            head = f.read(8)
    except OSError as err:
        raise BagError(f'{file}: cannot read ({err.strerror})') from None
    if not head:
        raise BagError(f'{file}: empty file, not an MCAP file')
    if head != MCAP_MAGIC and not head.startswith(ZSTD_MAGIC):
        raise BagError(f'{file}: not an MCAP file')


def _open_stream(file):
    raw = open(file, 'rb')
    if raw.read(4) == ZSTD_MAGIC:
        import zstandard
        raw.seek(0)
        return raw, zstandard.ZstdDecompressor().stream_reader(raw, read_across_frames=True)
    raw.seek(0)
    return raw, raw


def serialized(blocks):
    """Yield (info, log_time_ns, data) of the messages in `blocks` (what :func:`batches`
    yields) in file order."""
    for block, found in blocks:
        if len(found) == 1:
            info, starts = found[0]
            in_order = ((start, info) for start in starts)
        else:  # interleaved channels: back to file order
            in_order = sorted((start, info) for info, starts in found for start in starts)
        for start, info in in_order:
            length, log_time = MESSAGE_AT.unpack_from(block, start - 8)
            yield info, log_time, block[start + MESSAGE_HEAD:start + length]


def batches(files, topics, prepare, counts, types, truncated):
    """Yield (block, [(info, starts), ...]) per block of records of `files`.

    Per channel of `topics` (None = all) with messages in the block: info = prepare(topic,
    schema, channel, file) (called once per channel and file) and the offsets in the block
    where its Message records' contents start, in file order. Fills `counts` {topic:
    messages} (every message) and `types` {topic: type}; appends the files cut short to
    `truncated`.
    """
    wanted = None if topics is None else frozenset(topics)
    for file in files:
        raw_file, stream = _open_stream(file)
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
                except DECODE_ERRORS as err:
                    if raw_file.tell() >= size or isinstance(err, RecordLengthLimitExceeded):
                        # The file ends inside a record: a recording cut short.
                        truncated.append(file)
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
                        raise _corrupt_block(file, raw_file)
                    start = pos + _RECORD.size
                    pos = start + length
                    if opcode == _OP_MESSAGE and length >= MESSAGE_HEAD and pos <= end:
                        try:
                            starts_by_id[channel_id].append(start)
                        except KeyError:  # the channel's first message in the block
                            if channel_id not in seen:
                                seen[channel_id] = _first_message(
                                    channel_id, schemas, channels, counts, types, wanted,
                                    prepare, file)
                            starts_by_id[channel_id] = [start]
                    elif pos > end or opcode == _OP_MESSAGE:
                        raise _corrupt_block(file, raw_file)
                    elif opcode == _OP_SCHEMA or opcode == _OP_CHANNEL:
                        try:
                            content = ReadDataStream(io.BytesIO(block[start:pos]))
                            if opcode == _OP_SCHEMA:
                                record = Schema.read(content)
                                schemas[record.id] = record
                            else:
                                record = Channel.read(content)
                                channels[record.id] = record
                        except DECODE_ERRORS:
                            raise _corrupt_block(file, raw_file) from None
                found = []
                for channel_id, starts in starts_by_id.items():
                    topic, use, info = seen[channel_id]
                    counts[topic] += len(starts)
                    if use:
                        found.append((info, starts))
                if found:
                    yield block, found
        finally:
            raw_file.close()


def _first_message(channel_id, schemas, channels, counts, types, wanted, prepare, file):
    """A channel's (topic, wanted, info) at its first message in `file`."""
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
    types.setdefault(topic, schema.name if schema is not None else '')
    counts.setdefault(topic, 0)
    use = wanted is None or topic in wanted
    info = prepare(topic, schema, channel, file) if use else None
    return topic, use, info


def _corrupt_block(file, raw_file):
    return BagError(f'{file}: corrupt MCAP record before byte {raw_file.tell()}')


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
