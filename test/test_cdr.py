"""cdr: the struct-based decoder against mcap_ros2's and rclpy's, in bags and byte by byte."""

import math
import random
import struct

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from geometry_msgs.msg import WrenchStamped
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState

from test_bag_writer import CS_LABELS, GT_LABELS, JOINT_STATE, T0_NS, WRENCH
from tsic_ros.bag import cdr
from tsic_ros.analysis.analyze_cli import main as analyze_main
from tsic_ros.bag.reader import BagReader
from tsic_ros.bag.run import SERIES, load_run
from tsic_ros.bag.writer import BagWriter, message_definition
from tsic_ros.analysis.metrics import RUN_FIELDS, run_metrics
from tsic_ros.exceptions import BagError


def _reference(type_name, definition=None):
    """mcap_ros2's decoder of a type, from the schema text the bag writer stores."""
    text = definition if definition is not None else message_definition(type_name)
    schema = Schema(id=1, name=type_name, encoding='ros2msg', data=text.encode())
    return DecoderFactory().decoder_for('cdr', schema)


REFERENCE = {JOINT_STATE: _reference(JOINT_STATE), WRENCH: _reference(WRENCH)}
FAST = {JOINT_STATE: cdr.JointStateDecoder, WRENCH: cdr.WrenchStampedDecoder}


def _bits(values):
    """Float values as bytes: NaN-safe, exact comparison."""
    values = list(values)
    return struct.pack(f'<{len(values)}d', *values)


def _summary(type_name, msg):
    """The content of a decoded message (any decoder) as comparable plain values."""
    stamp = msg.header.stamp
    head = (stamp.sec, stamp.nanosec, msg.header.frame_id)
    if type_name == WRENCH:
        w = msg.wrench
        return head + (_bits([w.force.x, w.force.y, w.force.z,
                              w.torque.x, w.torque.y, w.torque.z]),)
    return head + (tuple(msg.name), _bits(msg.position), _bits(msg.velocity),
                   _bits(msg.effort))


def _joint_state(sec, nanosec, frame_id, names, position, velocity=(), effort=()):
    msg = JointState()
    msg.header.stamp = Time(sec=sec, nanosec=nanosec)
    msg.header.frame_id = frame_id
    msg.name = list(names)
    msg.position, msg.velocity, msg.effort = list(position), list(velocity), list(effort)
    return msg


def _wrench(sec, nanosec, frame_id, force, torque):
    msg = WrenchStamped()
    msg.header.stamp = Time(sec=sec, nanosec=nanosec)
    msg.header.frame_id = frame_id
    (msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z) = force
    (msg.wrench.torque.x, msg.wrench.torque.y, msg.wrench.torque.z) = torque
    return msg


def _alignment_cases():
    """JointStates whose frame_id, names and sequences take every alignment (lengths 0..8)."""
    cases = []
    for frame_len in range(9):
        for name_len in range(9):
            k = frame_len + name_len
            names = ['n' * name_len, 'm' * ((name_len * 5 + 3) % 9)][:k % 3]
            values = [0.25 * i - 1.0 for i in range(k % 4)]
            cases.append(_joint_state(frame_len - 4, 7 * k, 'f' * frame_len, names, values,
                                      [1.5] * (frame_len % 3), [-2.5] * (name_len % 2)))
    return cases


# --- single messages --------------------------------------------------------------------

@pytest.mark.parametrize('warm', [False, True])
def test_joint_states_of_every_alignment_match_rclpy_and_mcap_ros2(warm):
    decoder = cdr.JointStateDecoder()  # warm: one decoder, its layout changing each time
    for msg in _alignment_cases():
        data = serialize_message(msg)
        got = (decoder if warm else cdr.JointStateDecoder()).decode(data)
        expected = _summary(JOINT_STATE, msg)
        assert _summary(JOINT_STATE, got) == expected
        assert _summary(JOINT_STATE, REFERENCE[JOINT_STATE](data)) == expected
        assert got == cdr.decode_joint_state(data)


def test_wrench_stamped_of_every_frame_id_length():
    decoder = cdr.WrenchStampedDecoder()
    for frame_len in range(9):
        msg = _wrench(frame_len, 999_999_999, 'w' * frame_len, (1.0, -2.0, 3.5),
                      (0.0, math.pi, -1e-300))
        data = serialize_message(msg)
        expected = _summary(WRENCH, msg)
        assert _summary(WRENCH, decoder.decode(data)) == expected
        assert _summary(WRENCH, REFERENCE[WRENCH](data)) == expected
        assert decoder.decode(data).wrench.torque.z == msg.wrench.torque.z


_TEXT = st.text(st.characters(blacklist_categories=('Cs',), blacklist_characters='\x00'),
                max_size=10)
_FLOATS = st.lists(st.floats(width=64), max_size=5)


@settings(max_examples=150, deadline=None)
@given(sec=st.integers(-2**31, 2**31 - 1), nanosec=st.integers(0, 2**32 - 1),
       frame_id=_TEXT, names=st.lists(_TEXT, max_size=5), position=_FLOATS,
       velocity=_FLOATS, effort=_FLOATS)
def test_random_joint_states(sec, nanosec, frame_id, names, position, velocity, effort):
    msg = _joint_state(sec, nanosec, frame_id, names, position, velocity, effort)
    data = serialize_message(msg)
    back = deserialize_message(data, JointState)  # what rclpy makes of it
    got = _summary(JOINT_STATE, cdr.decode_joint_state(data))
    assert got == _summary(JOINT_STATE, back)
    assert got == _summary(JOINT_STATE, REFERENCE[JOINT_STATE](data))


def _rosbags_big_endian(type_name, msg):
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    types = store.types
    Time_, Header = types['builtin_interfaces/msg/Time'], types['std_msgs/msg/Header']
    header = Header(Time_(msg.header.stamp.sec, msg.header.stamp.nanosec), msg.header.frame_id)
    if type_name == WRENCH:
        V, W = types['geometry_msgs/msg/Vector3'], types['geometry_msgs/msg/Wrench']
        f, t = msg.wrench.force, msg.wrench.torque
        out = types[WRENCH](header, W(V(f.x, f.y, f.z), V(t.x, t.y, t.z)))
    else:
        out = types[JOINT_STATE](header, list(msg.name), np.array(msg.position, dtype=float),
                                 np.array(msg.velocity, dtype=float),
                                 np.array(msg.effort, dtype=float))
    data = bytes(store.serialize_cdr(out, type_name, little_endian=False))
    assert data[:2] == b'\x00\x00'  # CDR_BE
    return data


def test_big_endian_messages():
    cases = [(JOINT_STATE, m) for m in _alignment_cases()]
    cases += [(WRENCH, _wrench(n, n, 'w' * n, (n, 2.0, 3.0), (4.0, 5.0, -n))) for n in range(9)]
    for type_name, msg in cases:
        data = _rosbags_big_endian(type_name, msg)
        expected = _summary(type_name, msg)
        assert _summary(type_name, REFERENCE[type_name](data)) == expected
        layout, _ = FAST[type_name]().read(data)
        assert not layout.little_endian
        assert _summary(type_name, FAST[type_name]().decode(data)) == expected


def _outcome(decode, type_name, data, errors):
    try:
        return _summary(type_name, decode(data))
    except errors:
        return 'error'


def _messages_to_damage():
    return [
        (JOINT_STATE, serialize_message(_joint_state(5, 6, 'ab', ['theta_l_rad', 'Kf', ''],
                                                     [1.0, 2.0], [], [3.0]))),
        (JOINT_STATE, serialize_message(_joint_state(1, 2, '', CS_LABELS, range(10)))),
        (WRENCH, serialize_message(_wrench(3, 4, 'tsic_joint', (1., 2., 3.), (4., 5., 6.)))),
    ]


def test_every_damaged_byte_and_every_cut_agree_with_mcap_ros2():
    """Flip each byte / cut at each length: cdr decodes what mcap_ros2 decodes, the same
    way, and raises CdrError (nothing else) where mcap_ros2 fails; both with a fresh decoder
    and with one whose cached layout is the undamaged message's."""
    for type_name, data in _messages_to_damage():
        reference = REFERENCE[type_name]
        warm = FAST[type_name]()
        warm.decode(data)
        variants = [data[:cut] for cut in range(len(data))]
        for i in range(len(data)):
            damaged = bytearray(data)
            damaged[i] ^= 0xFF
            variants.append(bytes(damaged))
        for variant in variants:
            if len(variant) >= 2 and variant[:2] != data[:2]:
                # Not plain CDR any more: for mcap_ros2 (the bag reader falls back to it).
                with pytest.raises(cdr.NotPlainCdr):
                    FAST[type_name]().decode(variant)
                continue
            expected = _outcome(reference, type_name, variant, Exception)
            assert _outcome(FAST[type_name]().decode, type_name, variant,
                            cdr.CdrError) == expected
            assert _outcome(warm.decode, type_name, variant, cdr.CdrError) == expected


def test_malformed_messages_say_what_is_wrong():
    data = serialize_message(_joint_state(1, 2, '', CS_LABELS, range(10)))
    with pytest.raises(cdr.CdrError, match='truncated'):
        cdr.decode_joint_state(data[:40])
    with pytest.raises(cdr.CdrError, match='CDR header'):
        cdr.decode_joint_state(b'\x00\x01')
    huge = bytearray(data)
    huge[20:24] = struct.pack('<I', 2**31)  # the name count
    with pytest.raises(cdr.CdrError, match='sequence of'):
        cdr.decode_joint_state(bytes(huge))
    with pytest.raises(cdr.NotPlainCdr, match='not plain CDR'):
        cdr.decode_joint_state(b'\x00\x07' + data[2:])


def _padding_positions(type_name, data):
    """Bytes that neither mcap_ros2 nor rclpy read (padding, bytes after the message)."""
    cls = WrenchStamped if type_name == WRENCH else JointState
    decoded = _summary(type_name, REFERENCE[type_name](data))
    positions = []
    for i in range(4, len(data)):
        damaged = bytearray(data)
        damaged[i] ^= 0x5A
        try:
            if _summary(type_name, REFERENCE[type_name](bytes(damaged))) == decoded and \
                    _summary(type_name, deserialize_message(bytes(damaged), cls)) == decoded:
                positions.append(i)
        except Exception:
            pass
    return positions


def _garbled(data, positions, rng):
    """data with random bytes where a serializer may leave garbage."""
    out = bytearray(data)
    for i in positions:
        out[i] = rng.randrange(256)
    return bytes(out)


def test_layout_reads_many_messages_at_once():
    rng = random.Random(5)
    msgs = [_joint_state(i, 1000 * i, '', GT_LABELS, [i + k / 8 for k in range(6)])
            for i in range(40)]
    datas = [serialize_message(m) for m in msgs]
    pads = _padding_positions(JOINT_STATE, datas[0])
    assert pads  # this layout has padding: the garbage below tests the masks
    datas = [_garbled(d, pads, rng) for d in datas]
    decoder = cdr.JointStateDecoder()
    layout, _ = decoder.read(datas[0])
    rows = np.frombuffer(b''.join(d[:layout.size] for d in datas), dtype=np.uint8).reshape(
        len(datas), layout.size)
    assert layout.match_rows(rows).all()
    items = [decoder.read(d)[1] for d in datas]
    assert [decoder.read(d)[0] for d in datas] == [layout] * len(datas)  # padding ignored
    assert list(layout.stamps(rows)) == [i * 10**9 + 1000 * i for i in range(40)]
    start, stop = layout.fields['position']
    for index in range(start, stop):
        assert _bits(layout.column(rows, index)) == _bits(it[index] for it in items)
    other = bytearray(rows[3])
    other[30] ^= 1  # a letter of a name
    rows = np.vstack([rows, np.frombuffer(bytes(other), dtype=np.uint8)])
    assert list(layout.match_rows(rows)) == [True] * 40 + [False]


def test_which_schemas_the_fast_path_reads():
    joint = message_definition(JOINT_STATE)
    wrench = message_definition(WRENCH)
    assert isinstance(cdr.decoder_for(JOINT_STATE, 'ros2msg', joint.encode()),
                      cdr.JointStateDecoder)
    assert isinstance(cdr.decoder_for('geometry_msgs/WrenchStamped', 'ros2msg', wrench),
                      cdr.WrenchStampedDecoder)
    commented = '# a comment\n\n' + joint.replace('string[] name', 'string[]  name  # names')
    assert cdr.decoder_for(JOINT_STATE, 'ros2msg', commented) is not None
    assert cdr.decoder_for(JOINT_STATE, 'ros2idl', joint) is None
    assert cdr.decoder_for(JOINT_STATE, 'ros2msg', joint, 'json') is None
    assert cdr.decoder_for('sensor_msgs/msg/Imu', 'ros2msg', joint) is None
    assert cdr.decoder_for(JOINT_STATE, 'ros2msg', joint.replace(
        'float64[] effort', 'float32[] effort')) is None
    assert cdr.decoder_for(WRENCH, 'ros2msg', wrench.replace(
        'Wrench wrench', 'Wrench wrench\nfloat64 extra', 1)) is None
    assert cdr.decoder_for(WRENCH, 'ros2msg', wrench.replace(
        'uint32 nanosec', 'uint32 nanosec\nuint32 seq')) is None  # a different Time
    assert cdr.decoder_for(JOINT_STATE, 'ros2msg', b'\xff\xfe') is None


# --- in bags ------------------------------------------------------------------------------

def _write_mixed_bag(path, n=400, **writer_kwargs):
    """All five topics with what a layout cache must survive: labels that change or lack
    values, frame_ids that change, padding garbage, zero and out-of-order stamps. Log times
    increase in write order."""
    rng = random.Random(7)
    gt_pads = _padding_positions(JOINT_STATE, serialize_message(
        _joint_state(0, 0, '', GT_LABELS, [0.0] * 6)))
    with BagWriter(path, **writer_kwargs) as writer:
        for topic, type_name in (('/tsic/controller_state', JOINT_STATE),
                                 ('/tsic/plant/ground_truth', JOINT_STATE),
                                 ('/tsic/torque_sensor', WRENCH),
                                 ('/tsic/external_torque', WRENCH),
                                 ('/joint_states', JOINT_STATE)):
            writer.add_topic(topic, type_name)
        for i in range(n):
            ns = T0_NS + i * 1_000_000 + (3_000_000 if i % 97 == 5 else 0)
            log = T0_NS + 10 * i  # in write order
            sec, nanosec = divmod(ns, 10**9)
            labels = list(CS_LABELS)
            if i >= n // 2:
                labels = list(reversed(CS_LABELS))
            if n // 4 <= i < n // 3:
                labels = labels[:6] + ['extra_label']  # 7 names, 6 values: NaN for extra
            values = [i + k / 16 for k in range(10)][:min(len(labels), 6 if 'extra_label' in
                                                       labels else 10)]
            frame = 'base' if i % 50 < 25 else ''
            writer.write('/tsic/controller_state', serialize_message(
                _joint_state(sec, nanosec, frame, labels, values)), log + 1)
            writer.write('/tsic/plant/ground_truth', _garbled(serialize_message(
                _joint_state(sec, nanosec, '', GT_LABELS, [i / 3 + k for k in range(6)])),
                gt_pads, rng), log + 2)
            stamp = (0, 0) if i % 10 == 3 else (sec, nanosec)
            writer.write('/tsic/torque_sensor', serialize_message(
                _wrench(*stamp, 'tsic_joint', (0., 0., 0.), (0., 0., math.sin(i)))), log + 3)
            writer.write('/tsic/external_torque', serialize_message(
                _wrench(sec, nanosec, 'x' * (i % 9), (0., 0., 0.), (0., 0., -i))), log + 4)
            writer.write('/joint_states', serialize_message(
                _joint_state(sec, nanosec, '', ['j'], [i], [] if i % 3 else [0.5], [2.0])),
                log + 5)


def _assert_same_run(a, b):
    assert set(a) == set(b)
    for name in a:
        assert set(a[name]) == set(b[name]), name
        for field in a[name]:
            x, y = a[name][field], b[name][field]
            assert x.dtype == y.dtype and x.shape == y.shape, (name, field)
            assert x.tobytes() == y.tobytes(), (name, field)
    assert (a.counts, a.message_count, a.log_start_ns, a.log_end_ns, a.truncated) == \
        (b.counts, b.message_count, b.log_start_ns, b.log_end_ns, b.truncated)


@pytest.fixture(scope='module', params=[None, 20000, 700],
                ids=['one_chunk', 'chunks', 'tiny_chunks'])
def mixed_bag(request, tmp_path_factory):
    path = tmp_path_factory.mktemp('mixed') / 'bag'
    kwargs = {} if request.param is None else {'chunk_size': request.param}
    _write_mixed_bag(path, **kwargs)
    return path


def test_load_run_is_the_same_with_every_decoder(mixed_bag):
    every = tuple(SERIES)
    fast = load_run(mixed_bag, series=every)
    _assert_same_run(fast, load_run(mixed_bag, series=every, decoder='mcap_ros2'))
    _assert_same_run(fast, load_run(mixed_bag, series=every, decoder='rclpy'))
    cs = fast['controller_state']
    assert np.isnan(cs['extra_label']).all()  # a name without a value
    assert np.isnan(cs['tau_m_nm']).sum() == 400 // 3 - 400 // 4  # while names lacked it
    assert np.all(np.diff(fast['torque_sensor']['t_ns']) >= 0)  # sorted by stamp
    lean = load_run(mixed_bag, fields=RUN_FIELDS)
    assert run_metrics(lean) == run_metrics(fast)
    assert set(lean['controller_state']) == {'t_ns', 'theta_cmd_rad', 'theta_l_rad', 'Kf',
                                             'tau_ext_nm'}


def test_messages_are_the_same_with_every_decoder(mixed_bag):
    def read(decoder):
        reader = BagReader(mixed_bag, decoder=decoder)
        out = [(topic, log_time, _summary(WRENCH if 'torque' in topic else JOINT_STATE, msg))
               for topic, log_time, msg in reader.messages()]
        return out, reader.counts
    fast = read('fast')
    assert fast == read('mcap_ros2')
    assert fast == read('rclpy')
    assert [t for _, t, _ in fast[0]] == sorted(t for _, t, _ in fast[0])  # file order


def test_other_schemas_and_encapsulations_go_to_mcap_ros2(tmp_path):
    bag = tmp_path / 'other'
    extended = message_definition(WRENCH).replace('Wrench wrench', 'Wrench wrench\n'
                                                  'float64 extra', 1)
    plain = serialize_message(_wrench(1, 2, 'ab', (0., 0., 0.), (0., 0., 4.5)))
    with BagWriter(bag) as writer:
        writer.add_topic('/tsic/torque_sensor', WRENCH, definition=extended)
        writer.add_topic('/tsic/controller_state', JOINT_STATE)
        for i in range(40):
            writer.write('/tsic/torque_sensor', plain + struct.pack('<d', i), i)
            state = serialize_message(_joint_state(1, i, '', ['Kf'], [i / 2]))
            if i == 20:
                state = state[:1] + b'\x03' + state[2:]  # PL_CDR_LE: mcap_ros2 reads it
            writer.write('/tsic/controller_state', state, i)
    msgs = list(BagReader(bag).messages(topics=['/tsic/torque_sensor']))
    assert [m.message.extra for m in msgs] == list(range(40))  # mcap_ros2's, with `extra`
    run = load_run(bag)
    assert list(run['torque_sensor']['tau_nm']) == [4.5] * 40
    assert list(run['controller_state']['Kf']) == [i / 2 for i in range(40)]
    _assert_same_run(run, load_run(bag, decoder='mcap_ros2'))


@pytest.mark.parametrize('compression', ['lz4', 'none', 'zstd', 'unchunked'])
def test_chunk_compressions_and_unchunked_files(tmp_path, compression):
    from mcap.writer import CompressionType, Writer
    path = tmp_path / 'other_writer.mcap'
    with open(path, 'wb') as f:
        writer = Writer(f, compression=CompressionType[compression.upper()]
                        if compression != 'unchunked' else CompressionType.NONE,
                        chunk_size=2000, use_chunking=compression != 'unchunked')
        writer.start('ros2', 'test')
        ids = {}
        for topic, type_name in (('/tsic/torque_sensor', WRENCH),
                                 ('/tsic/controller_state', JOINT_STATE)):
            schema = writer.register_schema(type_name, 'ros2msg',
                                            message_definition(type_name).encode())
            ids[topic] = writer.register_channel(topic, 'cdr', schema)
        for i in range(100):
            writer.add_message(ids['/tsic/torque_sensor'], i, serialize_message(
                _wrench(1, i, 'a', (0., 0., 0.), (0., 0., float(i)))), i)
            writer.add_message(ids['/tsic/controller_state'], i, serialize_message(
                _joint_state(1, i, '', ['Kf'], [i / 2])), i)
        writer.finish()
    run = load_run(path)
    assert list(run['torque_sensor']['tau_nm']) == [float(i) for i in range(100)]
    assert list(run['controller_state']['Kf']) == [i / 2 for i in range(100)]
    _assert_same_run(run, load_run(path, decoder='mcap_ros2'))
    assert [m.log_time_ns for m in BagReader(path).messages()] == \
        [i for i in range(100) for _ in range(2)]


@pytest.mark.parametrize('damage', ['count', 'cut'])
def test_a_malformed_message_in_a_bag_is_a_one_line_bag_error(tmp_path, capsys, damage):
    bag = tmp_path / 'bad'
    with BagWriter(bag) as writer:
        writer.add_topic('/tsic/controller_state', JOINT_STATE)
        for i in range(100):
            data = serialize_message(_joint_state(1, i, '', CS_LABELS, range(10)))
            if i == 60:
                data = data[:20] + struct.pack('<I', 2**30) + data[24:] if damage == 'count' \
                    else data[:30]
            writer.write('/tsic/controller_state', data, i)
    for read in (lambda: load_run(bag), lambda: list(BagReader(bag).messages())):
        with pytest.raises(BagError) as err:
            read()
        message = str(err.value)
        assert str(bag) in message and '/tsic/controller_state' in message
        assert '\n' not in message
    assert analyze_main([str(bag)]) == 2
    out, err = capsys.readouterr()
    assert out == '' and err.count('\n') == 1 and 'Traceback' not in err
    assert '/tsic/controller_state' in err
