"""BagReader: our bags, rosbag2-style bags, truncated files, bad inputs."""

import os

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from test_bag_writer import (
    CS_LABELS, T0_NS, WRENCH, labelled_bytes, wrench_bytes, write_run_bag)
from tsic_ros.bag.reader import BagReader, read_messages
from tsic_ros.bag.writer import BagWriter
from tsic_ros.exceptions import BagError

N_TRUNC = 3000


@pytest.fixture(scope='module')
def chunked(tmp_path_factory):
    """One topic, log time = index, many small chunks; and the summary's chunk indexes."""
    bag = tmp_path_factory.mktemp('chunked') / 'bag'
    with BagWriter(bag, chunk_size=8 * 1024) as writer:
        writer.add_topic('/tsic/torque_sensor', WRENCH)
        for i in range(N_TRUNC):
            writer.write('/tsic/torque_sensor', wrench_bytes(T0_NS + i, i), i)
    path = bag / 'bag_0.mcap'
    with open(path, 'rb') as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    return path, sorted(chunks, key=lambda c: c.chunk_start_offset)


def _messages_before(chunks, cut):
    """Messages in the chunks that end before byte `cut` (log time = index)."""
    whole = [c for c in chunks if c.chunk_start_offset + c.chunk_length <= cut]
    return sum(c.message_end_time - c.message_start_time + 1 for c in whole)


def test_reads_bag_dir_and_single_file(tmp_path):
    bag = tmp_path / 'run'
    write_run_bag(bag, n=200)
    reader = BagReader(bag)
    topics = reader.topics()
    assert topics['/tsic/torque_sensor'] == WRENCH
    msgs = list(reader.messages(topics=['/tsic/torque_sensor']))
    assert len(msgs) == 200
    assert all(m.topic == '/tsic/torque_sensor' for m in msgs)
    assert reader.counts == {t: 200 for t in topics}  # other topics counted, not decoded
    assert msgs[5].log_time_ns == T0_NS + 5 * 10**6 + 20_000
    single = list(read_messages(bag / 'run_0.mcap', topics=['/tsic/torque_sensor']))
    assert [m.log_time_ns for m in single] == [m.log_time_ns for m in msgs]


def test_reads_dir_without_metadata(tmp_path):
    bag = tmp_path / 'nometa'
    write_run_bag(bag, n=50, max_bag_size_bytes=6000, chunk_size=2048)
    os.remove(bag / 'metadata.yaml')
    reader = BagReader(bag)
    assert len(reader.files) > 1
    assert [os.path.basename(f) for f in reader.files] == \
        [f'nometa_{i}.mcap' for i in range(len(reader.files))]
    assert sum(1 for _ in reader.messages(raw=True)) == 50 * 4


@pytest.mark.parametrize('decoder', ['mcap_ros2', 'rclpy'])
def test_decoders_agree(tmp_path, decoder):
    bag = tmp_path / 'dec'
    with BagWriter(bag) as writer:
        writer.add_topic('/tsic/controller_state', 'sensor_msgs/msg/JointState')
        writer.write('/tsic/controller_state',
                     labelled_bytes(T0_NS + 7, CS_LABELS, range(10)), 1)
    [(topic, log_time, msg)] = list(BagReader(bag, decoder=decoder).messages())
    assert (topic, log_time) == ('/tsic/controller_state', 1)
    assert list(msg.name) == list(CS_LABELS) and list(msg.position) == list(range(10))
    assert msg.header.stamp.sec == T0_NS // 10**9 and msg.header.stamp.nanosec == 7


def test_reads_bags_of_an_independent_rosbag2_writer(tmp_path):
    """rosbags writes rosbag2 v9 + MCAP the way ros2 bag record does (ros2msg schemas)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    Wrench = store.types[WRENCH]
    parts = [store.types[n] for n in ('std_msgs/msg/Header', 'builtin_interfaces/msg/Time',
                                      'geometry_msgs/msg/Wrench', 'geometry_msgs/msg/Vector3')]
    Header, Time, W, V = parts
    for mode in (CompressionMode.NONE, CompressionMode.STORAGE, CompressionMode.FILE):
        bag = tmp_path / f'rosbags_{mode.name.lower()}'
        writer = Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP)
        if mode != CompressionMode.NONE:
            writer.set_compression(mode, CompressionFormat.ZSTD)
        with writer:
            conn = writer.add_connection('/tsic/torque_sensor', WRENCH, typestore=store)
            for i in range(100):
                msg = Wrench(Header(Time(1, i), ''), W(V(0, 0, 0), V(0, 0, float(i))))
                writer.write(conn, 1000 + i, store.serialize_cdr(msg, WRENCH))
        got = [(t, m.wrench.torque.z) for _, t, m in BagReader(bag).messages()]
        assert got == [(1000 + i, float(i)) for i in range(100)], mode


def test_truncated_file_reads_all_but_the_last_chunk(tmp_path, chunked):
    path, chunks = chunked
    assert len(chunks) > 5
    last = chunks[-1]
    cut = last.chunk_start_offset + last.chunk_length // 2
    short = tmp_path / 'short.mcap'
    short.write_bytes(path.read_bytes()[:cut])
    reader = BagReader(short)
    msgs = list(reader.messages(raw=True))
    in_last = last.message_end_time - last.message_start_time + 1
    assert len(msgs) == N_TRUNC - in_last
    assert [m.log_time_ns for m in msgs] == list(range(N_TRUNC - in_last))
    assert reader.truncated == [str(short)]
    assert reader.topics() is None  # no summary: only streaming tells


def test_complete_file_is_not_truncated(chunked):
    path, _ = chunked
    reader = BagReader(path)
    assert sum(1 for _ in reader.messages(raw=True)) == N_TRUNC
    assert reader.truncated == []


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(fraction=st.floats(min_value=0.0, max_value=1.0))
def test_any_cut_stops_cleanly(tmp_path, chunked, fraction):
    path, chunks = chunked
    data = path.read_bytes()
    cut = 8 + int(fraction * (len(data) - 8))
    short = tmp_path / 'cut.mcap'
    short.write_bytes(data[:cut])
    times = [m.log_time_ns for m in BagReader(short).messages(raw=True)]
    # A prefix of what was written, with every chunk that is wholly in the file.
    assert times == list(range(len(times)))
    assert len(times) >= _messages_before(chunks, cut)


def test_corrupt_middle_is_an_error(tmp_path, chunked):
    path, chunks = chunked
    data = bytearray(path.read_bytes())
    start = chunks[2].chunk_start_offset
    data[start] = 0x42  # an unknown opcode: the record is skipped by its length...
    data[start + 1:start + 9] = (2**40).to_bytes(8, 'little')  # ...which is absurd
    bad = tmp_path / 'bad.mcap'
    bad.write_bytes(bytes(data))
    reader = BagReader(bad)
    # Either stopped as cut short (a record running past the end) or reported: never raw.
    try:
        n = sum(1 for _ in reader.messages(raw=True))
        assert reader.truncated == [str(bad)] and n < N_TRUNC
    except BagError as err:
        assert str(bad) in str(err)


def test_bad_inputs_raise_one_line_bag_errors(tmp_path):
    cases = {}
    cases['missing'] = tmp_path / 'nope'
    text = tmp_path / 'notes.txt'
    text.write_text('hello\n')
    cases['text'] = text
    empty_file = tmp_path / 'zero.mcap'
    empty_file.write_bytes(b'')
    cases['zero'] = empty_file
    empty_dir = tmp_path / 'emptydir'
    empty_dir.mkdir()
    cases['emptydir'] = empty_dir
    bad_meta = tmp_path / 'badmeta'
    bad_meta.mkdir()
    (bad_meta / 'metadata.yaml').write_text('::: not yaml [')
    cases['badmeta'] = bad_meta
    for name, path in cases.items():
        with pytest.raises(BagError) as err:
            list(BagReader(path).messages())
        message = str(err.value)
        assert '\n' not in message, name
        assert str(path) in message, name
