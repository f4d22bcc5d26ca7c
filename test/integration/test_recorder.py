"""The recorder as a real process: no loss at 1 kHz on four topics; a SIGKILLed bag still
analyses.

Publishes from this process with real rclpy on a ROS domain of its own (derived from the
pid, so that other test processes on the machine do not cross-talk). The publishing time
is TSIC_RECORDER_TEST_S seconds (default 5; the 60 s soak is the benchmark's).
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import rclpy
import yaml
from geometry_msgs.msg import WrenchStamped
from rclpy.duration import Duration
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from tsic_ros.bag.reader import BagReader
from tsic_ros.nodes.inprocess import wait_for

BIN = Path(sys.executable).parent
RECORDER = BIN / 'tsic-recorder'
ANALYZE = BIN / 'tsic-analyze'
# The soak: 1 kHz on four topics for 60 s, nothing lost.
DURATION_S = float(os.environ.get('TSIC_RECORDER_TEST_S', '60'))
RATE_HZ = 1000.0
DOMAIN_ID = os.getpid() % 101 + 1  # 1..101
CS_LABELS = ('theta_cmd_rad', 'omega_cmd_rad_s', 'theta_l_rad', 'theta_m_rad', 'Kf',
             'theta_c_rad', 'tau_dis_nm', 'tau_bl_nm', 'tau_ext_nm', 'tau_m_nm')
TOPICS = {
    '/tsic/controller_state': JointState,
    '/tsic/torque_sensor': WrenchStamped,
    '/tsic/external_torque': WrenchStamped,
    '/joint_states': JointState,
}

# `make setup` installs the console commands; their absence is a failure, not a skip.
assert RECORDER.exists(), f'{RECORDER} is missing: run make setup'


@pytest.fixture(scope='module')
def ros():
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=DOMAIN_ID)
    node = rclpy.create_node('recorder_test_publisher', context=context)
    qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1,
                     reliability=ReliabilityPolicy.RELIABLE)
    pubs = {topic: node.create_publisher(kind, topic, qos) for topic, kind in TOPICS.items()}
    yield node, pubs
    node.destroy_node()
    rclpy.try_shutdown(context=context)


def _env():
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN_ID))
    env.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    return env


def _start_recorder(bag, *params):
    args = [str(RECORDER), '--ros-args', '-p', f'bag:={bag}']
    for param in params:
        args += ['-p', param]
    return subprocess.Popen(args, env=_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def _wait_matched(proc, pubs):
    def matched():
        if proc.poll() is not None:
            raise AssertionError(f'recorder exited early:\n{proc.stdout.read()}')
        return all(p.get_subscription_count() >= 1 for p in pubs.values())
    wait_for(matched, 30, 'the recorder to subscribe to all four topics')


def _messages(i):
    """The four messages of cycle i (stamp = i ms)."""
    sec, nsec = divmod(i * 1_000_000, 1_000_000_000)
    t = i / RATE_HZ
    cs = JointState()
    cs.header.stamp.sec, cs.header.stamp.nanosec = sec, nsec
    cs.name = list(CS_LABELS)
    cs.position = [0.5 * t, 0.5, 0.5 * t - 0.001, 75.8 * (0.5 * t - 0.001), 1.0, 0.0, 0.0,
                   0.0, 0.0, 0.0]
    sensor = WrenchStamped()
    sensor.header = cs.header
    sensor.wrench.torque.z = 0.01 * (i % 100)
    estimate = WrenchStamped()
    estimate.header = cs.header
    estimate.wrench.torque.z = 0.009 * (i % 100)
    joint = JointState()
    joint.header = cs.header
    joint.name = ['tsic_joint']
    joint.position, joint.velocity, joint.effort = [0.5 * t], [0.5], [0.0]
    return {'/tsic/controller_state': cs, '/tsic/torque_sensor': sensor,
            '/tsic/external_torque': estimate, '/joint_states': joint}


def _publish(pubs, duration_s, first=1):
    """Publish all four topics at RATE_HZ on absolute deadlines; returns cycles sent."""
    cycles = int(duration_s * RATE_HZ)
    period = 1.0 / RATE_HZ
    start = time.monotonic()
    for k in range(cycles):
        for topic, msg in _messages(first + k).items():
            pubs[topic].publish(msg)
        delay = start + (k + 1) * period - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    for topic, pub in pubs.items():
        # Reliable: acknowledged means in the recorder's reader history.
        assert pub.wait_for_all_acked(Duration(seconds=30)), f'{topic} not acknowledged'
    return cycles


def test_records_everything_published_and_stops_on_sigint(ros, tmp_path):
    _, pubs = ros
    bag = tmp_path / 'sigint'
    # Split by duration on the way: no message is lost at a file boundary either.
    proc = _start_recorder(bag, f'max_bag_duration_s:={DURATION_S / 2.5}')
    try:
        _wait_matched(proc, pubs)
        cycles = _publish(pubs, DURATION_S)
        proc.send_signal(signal.SIGINT)
        output, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, output
    assert 'Traceback' not in output

    reader = BagReader(bag)
    stamps = {topic: [] for topic in TOPICS}
    for topic, _, msg in reader.messages(topics=TOPICS):
        stamps[topic].append(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
    expected = [(1 + k) * 1_000_000 for k in range(cycles)]
    for topic in TOPICS:
        assert sorted(stamps[topic]) == expected, f'{topic}: lost or duplicated messages'
    assert reader.truncated == []

    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['message_count'] == 4 * cycles
    assert len(info['relative_file_paths']) >= 2
    assert sum(f['message_count'] for f in info['files']) == 4 * cycles
    counts = {t['topic_metadata']['name']: t['message_count']
              for t in info['topics_with_message_count']}
    assert counts == {topic: cycles for topic in TOPICS}
    qos = [t['topic_metadata']['offered_qos_profiles'][0]
           for t in info['topics_with_message_count']]
    assert all(q['reliability'] == 'reliable' for q in qos)
    assert all(t['topic_metadata']['type_description_hash'].startswith('RIHS01_')
               for t in info['topics_with_message_count'])

    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as any_reader:
        assert any_reader.message_count == 4 * cycles
        conns = [c for c in any_reader.connections if c.topic == '/tsic/torque_sensor']
        first = next(any_reader.messages(connections=conns))
        assert any_reader.deserialize(first[2], conns[0].msgtype).wrench.torque.z == 0.01

    proc = subprocess.run([str(ANALYZE), str(bag), '--json'], capture_output=True,
                          text=True, env=_env(), timeout=300)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert result['message_counts']['/tsic/controller_state'] == cycles
    assert result['tracking_rmse_rad'] == pytest.approx(0.001)


def test_killed_recorder_leaves_an_analysable_bag(ros, tmp_path):
    _, pubs = ros
    bag = tmp_path / 'killed'
    # Small chunks so that several reach the disk before the kill.
    proc = _start_recorder(bag, 'chunk_size_bytes:=32768', 'chunk_max_duration_s:=0.0')
    try:
        _wait_matched(proc, pubs)
        cycles = _publish(pubs, min(5.0, DURATION_S))

        def flushed():
            text = (bag / 'metadata.yaml').read_text()
            return yaml.safe_load(text)['rosbag2_bagfile_information']['message_count']
        wait_for(lambda: flushed() > 0, 30, 'a chunk on disk')
        on_disk = flushed()
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL

    result = subprocess.run([str(ANALYZE), str(bag), '--json'], capture_output=True,
                            text=True, env=_env(), timeout=300)
    assert result.returncode == 0, result.stderr
    out = json.loads(result.stdout)
    assert out['truncated_files'], 'a killed recording has no summary'
    recorded = sum(out['message_counts'].values())
    # Everything up to the last chunk on disk is there, nothing more than was sent.
    assert on_disk <= recorded <= 4 * cycles
    assert 0 < out['message_counts']['/tsic/controller_state'] <= cycles
    assert out['tracking_rmse_rad'] == pytest.approx(0.001)


def test_bad_parameters_are_one_line_errors(tmp_path):
    existing = tmp_path / 'existing'
    existing.mkdir()
    (existing / 'metadata.yaml').write_text('x')
    cases = {
        'compression': [f'bag:={tmp_path / "a"}', 'compression:=bz2'],
        'out of range': [f'bag:={tmp_path / "b"}', 'max_bag_size_bytes:=-1'],
        'below': [f'bag:={tmp_path / "c"}', 'max_bag_size_bytes:=100'],
        'exists': [f'bag:={existing}'],
    }
    for what, params in cases.items():
        args = [str(RECORDER), '--ros-args']
        for param in params:
            args += ['-p', param]
        proc = subprocess.run(args, capture_output=True, text=True, env=_env(), timeout=120)
        assert proc.returncode == 2, (what, proc.stderr)
        assert proc.stderr.count('\n') == 1 and 'Traceback' not in proc.stderr, what
        assert proc.stderr.startswith('recorder: '), what
