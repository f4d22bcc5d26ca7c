"""`tsic-demo` end to end: three bags recorded, analysed, and opened by `rosbags`."""

import os
import subprocess
import sys
from pathlib import Path

from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

BIN = os.path.dirname(sys.executable)


def test_demo_records_analyses_and_bags_open_in_rosbags(tmp_path):
    env = dict(os.environ, ROS_DOMAIN_ID=str(20 + os.getpid() % 50))
    proc = subprocess.run([os.path.join(BIN, 'tsic-demo'), '--out', str(tmp_path)],
                          capture_output=True, text=True, timeout=600, env=env)
    # Why first (stderr's end): a CI log shows the start of a long failure.
    assert proc.returncode == 0, (f'exit {proc.returncode}\n' + proc.stderr[-3000:]
                                  + '\n-- stdout:\n' + proc.stdout[-3000:])
    assert 'Traceback' not in proc.stderr
    out = proc.stdout
    assert '== tracking' in out and 'tracking RMSE' in out
    assert 'contact-force reduction' in out
    reduction = float(out.split('contact-force reduction')[1].split('%')[0])
    assert reduction >= 5.0
    (demo_dir,) = list(tmp_path.iterdir())
    bags = {p.name: p for p in demo_dir.iterdir() if (p / 'metadata.yaml').exists()}
    assert set(bags) == {'tracking', 'contact_without_ate', 'contact_with_ate'}
    store = get_typestore(Stores.ROS2_JAZZY)
    with AnyReader([Path(bags['contact_with_ate'])], default_typestore=store) as reader:
        topics = {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}
        assert topics['/tsic/torque_sensor'][0] == 'geometry_msgs/msg/WrenchStamped'
        for topic in ('/tsic/torque_sensor', '/tsic/external_torque', '/joint_states',
                      '/tsic/controller_state', '/tsic/plant/ground_truth'):
            assert topics[topic][1] > 1000, topic
        # Every message of every topic decodes: rosbags checks each one's length (it took
        # none of /tsic/controller_state while those carried rclpy's estimated length).
        decoded = {}
        for conn, _, raw in reader.messages():
            decoded.setdefault(conn.topic, []).append(reader.deserialize(raw, conn.msgtype))
        assert {topic: len(msgs) for topic, msgs in decoded.items()} == {
            topic: count for topic, (_, count) in topics.items() if count}
        peak = max(abs(msg.wrench.torque.z) for msg in decoded['/tsic/torque_sensor'])
    assert peak > 5.0  # the contact is in the bag
    assert any(p.suffix == '.png' for p in (demo_dir / 'plots').rglob('*.png'))
