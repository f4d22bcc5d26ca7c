"""BagWriter: rosbag2 layout, MCAP records, independent readers, splitting, crash safety."""

import math
import os
import shutil
from pathlib import Path

import pytest
import yaml
from builtin_interfaces.msg import Time
from geometry_msgs.msg import WrenchStamped
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap.records import Chunk, Header
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

from tsic_ros.bag.reader import BagReader
from tsic_ros.bag.writer import (
    BagWriter, message_definition, qos_profiles_yaml, qos_to_dict, starts_with_header,
    type_description_hash)
from tsic_ros.exceptions import BagError

WRENCH = 'geometry_msgs/msg/WrenchStamped'
JOINT_STATE = 'sensor_msgs/msg/JointState'
CS_LABELS = ('theta_cmd_rad', 'omega_cmd_rad_s', 'theta_l_rad', 'theta_m_rad', 'Kf',
             'theta_c_rad', 'tau_dis_nm', 'tau_bl_nm', 'tau_ext_nm', 'tau_m_nm')
GT_LABELS = ('theta_m_rad', 'theta_l_rad', 'omega_l_rad_s', 'tau_ext_true_nm',
             'tau_contact_nm', 'tau_s_nm')
T0_NS = 1_700_000_000 * 10**9


def _stamp(ns):
    return Time(sec=ns // 10**9, nanosec=ns % 10**9)


def wrench_bytes(ns, tau):
    msg = WrenchStamped()
    msg.header.stamp = _stamp(ns)
    msg.wrench.torque.z = float(tau)
    return serialize_message(msg)


def labelled_bytes(ns, labels, values):
    msg = JointState()
    msg.header.stamp = _stamp(ns)
    msg.name = list(labels)
    msg.position = [float(v) for v in values]
    return serialize_message(msg)


def write_run_bag(path, *, n=3000, dt_s=0.001, peak_nm=3.0, contact_s=1.0, kf_drop_s=None,
                  tracking_offset_rad=0.001, topics=('controller_state', 'torque_sensor',
                                                     'external_torque', 'ground_truth'),
                  t0_ns=T0_NS, label_order=None, **writer_kwargs):
    """A synthetic run: ramp command, contact ramping up from `contact_s` to `peak_nm`.

    Kf steps from 1.0 to 0.01 at `kf_drop_s` (default: contact + 0.05 s). Returns the
    analytic facts of the run.
    """
    kf_drop_s = contact_s + 0.05 if kf_drop_s is None else kf_drop_s
    names = {
        'controller_state': ('/tsic/controller_state', JOINT_STATE),
        'torque_sensor': ('/tsic/torque_sensor', WRENCH),
        'external_torque': ('/tsic/external_torque', WRENCH),
        'ground_truth': ('/tsic/plant/ground_truth', JOINT_STATE),
        'joint_states': ('/joint_states', JOINT_STATE),
    }
    labels = list(label_order or CS_LABELS)
    with BagWriter(path, **writer_kwargs) as writer:
        for key in topics:
            writer.add_topic(*names[key])
        for i in range(n):
            t = i * dt_s
            ns = t0_ns + int(round(t * 1e9))
            cmd = 0.5 * t
            theta = cmd - tracking_offset_rad
            tau = min(peak_nm, max(0.0, (t - contact_s) * 10.0 * peak_nm))
            kf = 0.01 if t >= kf_drop_s else 1.0
            values = {'theta_cmd_rad': cmd, 'omega_cmd_rad_s': 0.5, 'theta_l_rad': theta,
                      'theta_m_rad': theta * 75.8, 'Kf': kf, 'theta_c_rad': 0.0,
                      'tau_dis_nm': 0.0, 'tau_bl_nm': 0.0, 'tau_ext_nm': 0.9 * tau,
                      'tau_m_nm': 0.0}
            out = {
                'controller_state': labelled_bytes(ns, labels, [values[k] for k in labels]),
                'torque_sensor': wrench_bytes(ns, tau),
                'external_torque': wrench_bytes(ns, 0.9 * tau),
                'ground_truth': labelled_bytes(ns, GT_LABELS,
                                               [0.0, theta, 0.5, tau, tau, tau]),
            }
            for key in topics:
                if key == 'joint_states':
                    msg = JointState()
                    msg.header.stamp = _stamp(ns)
                    msg.name, msg.position = ['tsic_joint'], [theta]
                    msg.velocity, msg.effort = [0.5], [0.0]
                    data = serialize_message(msg)
                else:
                    data = out[key]
                writer.write(names[key][0], data, ns + 20_000, ns)
    return {'n': n, 'dt_s': dt_s, 'peak_nm': peak_nm, 'contact_s': contact_s,
            'kf_drop_s': kf_drop_s, 'tracking_offset_rad': tracking_offset_rad}


def _write_wrenches(path, n, **kwargs):
    with BagWriter(path, **kwargs) as writer:
        writer.add_topic('/tsic/torque_sensor', WRENCH,
                         offered_qos_profiles=[QoSProfile(depth=10)])
        for i in range(n):
            writer.write('/tsic/torque_sensor', wrench_bytes(T0_NS + i * 10**6, i * 0.01),
                         T0_NS + i * 10**6 + 5000)
    return writer


# --- message definitions ------------------------------------------------------------------

def test_message_definition_follows_rosbag2_concatenation():
    text = message_definition(WRENCH)
    sections = text.split('=' * 80 + '\n')
    headers = [s.split('\n', 1)[0] for s in sections[1:]]
    # Depth first, dependencies in sorted order, each once (rosbag2_storage_mcap's order).
    assert headers == ['MSG: geometry_msgs/Wrench', 'MSG: geometry_msgs/Vector3',
                       'MSG: std_msgs/Header', 'MSG: builtin_interfaces/Time']
    assert sections[0].startswith(Path(_share('geometry_msgs'), 'msg',
                                       'WrenchStamped.msg').read_text())
    assert all(s.endswith('\n') for s in sections[:-1])
    assert 'uint32 nanosec' in sections[-1]


def _share(pkg):
    from ament_index_python.packages import get_package_share_directory
    return get_package_share_directory(pkg)


def test_definition_is_parsed_by_mcap_ros2():
    from mcap.records import Schema
    from mcap_ros2.decoder import DecoderFactory
    schema = Schema(id=1, name=JOINT_STATE, encoding='ros2msg',
                    data=message_definition(JOINT_STATE).encode())
    decode = DecoderFactory().decoder_for('cdr', schema)
    msg = decode(labelled_bytes(T0_NS, ['a', 'b'], [1.0, 2.0]))
    assert list(msg.name) == ['a', 'b'] and list(msg.position) == [1.0, 2.0]


def test_type_hash_and_header_detection():
    assert type_description_hash(WRENCH).startswith('RIHS01_')
    assert len(type_description_hash(WRENCH)) == len('RIHS01_') + 64
    assert type_description_hash('geometry_msgs/msg/NoSuchType') == ''
    assert starts_with_header(WRENCH) and starts_with_header(JOINT_STATE)
    assert starts_with_header('diagnostic_msgs/msg/DiagnosticArray')
    assert not starts_with_header('geometry_msgs/msg/Vector3')
    with pytest.raises(BagError, match='NoSuchType'):
        message_definition('geometry_msgs/msg/NoSuchType')


def test_qos_as_rosbag2_v9_records_it():
    qos = qos_to_dict(QoSProfile(depth=7, reliability=ReliabilityPolicy.BEST_EFFORT))
    assert qos['history'] == 'keep_last' and qos['depth'] == 7
    assert qos['reliability'] == 'best_effort' and qos['durability'] == 'volatile'

    class Offered:  # what a discovered Fast DDS publisher reports
        history, depth, reliability, durability = 'UNKNOWN', 0, 'RELIABLE', 'VOLATILE'
        liveliness, avoid_ros_namespace_conventions = 'AUTOMATIC', False
        deadline = lifespan = liveliness_lease_duration = 2**63 - 1

    offered = qos_to_dict(Offered())
    assert offered['deadline'] == {'sec': 9223372036, 'nsec': 854775807}
    text = qos_profiles_yaml([offered])
    assert text.startswith('- history: unknown\n  depth: 0\n  reliability: reliable\n')
    assert yaml.safe_load(text) == [offered]
    assert qos_profiles_yaml([]) == '[]'


# --- the bag ------------------------------------------------------------------------------

def test_round_trip_keeps_bytes_and_times(tmp_path):
    bag = tmp_path / 'run'
    sent = []
    with BagWriter(bag) as writer:
        writer.add_topic('/tsic/torque_sensor', WRENCH)
        writer.add_topic('/tsic/controller_state', JOINT_STATE)
        for i in range(500):
            ns = T0_NS + i * 10**6
            a = wrench_bytes(ns, math.sin(i))
            b = labelled_bytes(ns, CS_LABELS, range(10))
            writer.write('/tsic/torque_sensor', a, ns + 1, ns)
            writer.write('/tsic/controller_state', b, ns + 2, ns)
            sent += [('/tsic/torque_sensor', ns + 1, a), ('/tsic/controller_state', ns + 2, b)]
    got = [tuple(m) for m in BagReader(bag).messages(raw=True)]
    assert got == sent
    assert writer.topic_counts == {'/tsic/torque_sensor': 500, '/tsic/controller_state': 500}


def test_metadata_yaml_is_rosbag2_v9(tmp_path):
    bag = tmp_path / 'meta'
    _write_wrenches(bag, 100, custom_data={'run': 'a'})
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['version'] == 9
    assert info['storage_identifier'] == 'mcap'
    assert info['message_count'] == 100
    assert info['starting_time']['nanoseconds_since_epoch'] == T0_NS + 5000
    assert info['duration']['nanoseconds'] == 99 * 10**6
    assert info['relative_file_paths'] == ['meta_0.mcap']
    assert info['files'] == [{'path': 'meta_0.mcap',
                              'starting_time': {'nanoseconds_since_epoch': T0_NS + 5000},
                              'duration': {'nanoseconds': 99 * 10**6},
                              'message_count': 100}]
    assert info['compression_format'] == '' and info['compression_mode'] == ''
    assert info['custom_data'] == {'run': 'a'}
    assert info['ros_distro']
    [topic] = info['topics_with_message_count']
    assert topic['message_count'] == 100
    meta = topic['topic_metadata']
    assert meta['name'] == '/tsic/torque_sensor' and meta['type'] == WRENCH
    assert meta['serialization_format'] == 'cdr'
    assert meta['type_description_hash'] == type_description_hash(WRENCH)
    assert meta['offered_qos_profiles'][0]['reliability'] == 'reliable'


def test_mcap_records_are_ros2_profile(tmp_path):
    bag = tmp_path / 'prof'
    _write_wrenches(bag, 20000, chunk_size=64 * 1024)
    path = bag / 'prof_0.mcap'
    with open(path, 'rb') as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
        metadata = list(reader.iter_metadata())
    assert header.profile == 'ros2'
    [schema] = summary.schemas.values()
    assert schema.name == WRENCH and schema.encoding == 'ros2msg'
    assert schema.data.decode() == message_definition(WRENCH)
    [channel] = summary.channels.values()
    assert channel.message_encoding == 'cdr'
    assert yaml.safe_load(channel.metadata['offered_qos_profiles'])[0]['depth'] == 10
    assert channel.metadata['topic_type_hash'].startswith('RIHS01_')
    assert summary.statistics.message_count == 20000
    assert summary.statistics.channel_message_counts == {channel.id: 20000}
    assert len(summary.chunk_indexes) > 3
    assert {c.compression for c in summary.chunk_indexes} == {'zstd'}
    # Chunks of the configured size (uncompressed; the first also holds schema and channel).
    sizes = [c.uncompressed_size for c in summary.chunk_indexes]
    assert all(64 * 1024 <= s < 64 * 1024 + 200 for s in sizes[1:-1])
    assert sizes[0] < 64 * 1024 + 200 + len(schema.data) + 1000
    [meta] = [m for m in metadata if m.name == 'rosbag2']
    info = yaml.safe_load(meta.metadata['serialized_metadata'])
    assert info['version'] == 9 and info['message_count'] == 20000


@pytest.mark.parametrize('compression', ['zstd', 'lz4', 'none'])
def test_rosbags_anyreader_opens_it(tmp_path, compression):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore
    bag = tmp_path / f'rb_{compression}'
    facts = write_run_bag(bag, n=400, contact_s=0.1, compression=compression)
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        topics = {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}
        assert topics == {
            '/tsic/controller_state': (JOINT_STATE, 400),
            '/tsic/torque_sensor': (WRENCH, 400),
            '/tsic/external_torque': (WRENCH, 400),
            '/tsic/plant/ground_truth': (JOINT_STATE, 400),
        }
        conns = [c for c in reader.connections if c.topic == '/tsic/torque_sensor']
        torques = [reader.deserialize(raw, conn.msgtype).wrench.torque.z
                   for conn, _, raw in reader.messages(connections=conns)]
    assert len(torques) == 400
    assert max(torques) == pytest.approx(facts['peak_nm'])
    assert torques[0] == 0.0


def test_split_by_size(tmp_path):
    bag = tmp_path / 'split'
    writer = _write_wrenches(bag, 3000, max_bag_size_bytes=40_000, chunk_size=16 * 1024)
    assert len(writer.files) > 2
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['relative_file_paths'] == writer.files
    assert sum(f['message_count'] for f in info['files']) == 3000
    for name in writer.files:
        assert os.path.getsize(bag / name) <= 40_000
    assert sum(1 for _ in BagReader(bag).messages(raw=True)) == 3000
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        assert reader.message_count == 3000
        assert sum(1 for _ in reader.messages()) == 3000


def test_split_by_duration(tmp_path):
    bag = tmp_path / 'dur'
    writer = _write_wrenches(bag, 2500, max_bag_duration_s=1.0)  # 1 kHz for 2.5 s
    assert writer.files == ['dur_0.mcap', 'dur_1.mcap', 'dur_2.mcap']
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert [f['message_count'] for f in info['files']] == [1000, 1000, 500]


def test_bag_is_readable_while_open_as_after_a_kill(tmp_path):
    """A copy taken while the writer is open is what a SIGKILL leaves on disk."""
    bag = tmp_path / 'live'
    writer = BagWriter(bag, chunk_size=8 * 1024)
    writer.add_topic('/tsic/torque_sensor', WRENCH)
    for i in range(1000):
        writer.write('/tsic/torque_sensor', wrench_bytes(T0_NS + i, 0.0), T0_NS + i)
    copy = tmp_path / 'copy'
    shutil.copytree(bag, copy)
    writer.close()
    info = yaml.safe_load((copy / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['relative_file_paths'] == ['live_0.mcap']
    flushed = info['message_count']  # metadata.yaml is rewritten after every chunk
    assert 0 < flushed < 1000
    reader = BagReader(copy)
    got = sum(1 for _ in reader.messages(raw=True))
    assert reader.truncated == [str(copy / 'live_0.mcap')]
    # At most the chunk in progress is missing (less than 8 KiB of ~90-byte messages).
    assert got >= flushed and 1000 - got < 8 * 1024 // 90


def test_idle_chunk_is_flushed_by_poll(tmp_path):
    bag = tmp_path / 'idle'
    writer = BagWriter(bag, chunk_max_duration_s=1e-6)
    writer.add_topic('/tsic/torque_sensor', WRENCH)
    writer.write('/tsic/torque_sensor', wrench_bytes(T0_NS, 1.0), T0_NS)
    writer.poll()
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['message_count'] == 1
    with open(bag / 'idle_0.mcap', 'rb') as f:
        records = []
        try:
            for record in StreamReader(f, emit_chunks=True).records:
                records.append(record)
        except Exception:  # no footer yet: the file is still open
            pass
    assert isinstance(records[0], Header)
    assert any(isinstance(r, Chunk) for r in records)
    writer.close()


def test_refuses_existing_bag_and_bad_options(tmp_path):
    (tmp_path / 'full').mkdir()
    (tmp_path / 'full' / 'x').write_text('x')
    with pytest.raises(BagError, match='exists'):
        BagWriter(tmp_path / 'full')
    with pytest.raises(BagError, match='compression'):
        BagWriter(tmp_path / 'c', compression='bz2')
    writer = BagWriter(tmp_path / 'ok')
    with pytest.raises(BagError, match='not added'):
        writer.write('/nope', b'', 0)
    writer.close()
    with pytest.raises(BagError, match='closed'):
        writer.add_topic('/a', WRENCH)


def test_empty_bag_metadata(tmp_path):
    bag = tmp_path / 'empty'
    BagWriter(bag).close()
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['message_count'] == 0
    assert info['topics_with_message_count'] == []
    # rosbag2 writes time_point::max() as the start of a bag without messages.
    assert info['starting_time']['nanoseconds_since_epoch'] == 2**63 - 1
