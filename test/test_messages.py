"""nodes.messages: the real CDR length of a message, against an independent serializer."""

import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock

from tsic_ros import topics
from tsic_ros.nodes import messages

ROSBAGS = get_typestore(Stores.ROS2_JAZZY)


def _msgtype(msg):
    return f'{type(msg).__module__.split(".")[0]}/msg/{type(msg).__name__}'


def _rosbags_length(msg, data):
    """rosbags' own serialization of what it reads in `data`: its length, bytes."""
    msgtype = _msgtype(msg)
    return len(ROSBAGS.serialize_cdr(ROSBAGS.deserialize_cdr(data, msgtype), msgtype))


@pytest.mark.parametrize('names', range(0, 24))
def test_the_length_of_a_labelled_state_is_what_rosbags_writes(names):
    # Names of 1-3 times the length shift every alignment after them.
    labels = [f'v{i}' * (i % 3 + 1) for i in range(names)]
    msg = messages.labelled(messages.time_msg(1.5), labels, [0.5 * i for i in range(names)])
    length = messages.cdr_length(msg)
    assert _rosbags_length(msg, serialize_message(msg)[:length]) == length


@pytest.mark.parametrize('msg', [
    messages.wrench_z(messages.time_msg(2.0), 'tsic_joint', 3.0),
    messages.joint_state(messages.time_msg(2.0), 'tsic_joint', 1.0, 2.0, 3.0),
    Clock(clock=messages.time_msg(3.0)),
    messages.diagnostics(messages.time_msg(1.0), 'tsic: controller', 'node 1', 1, 'ok',
                         {'cycles': 12, 'fault': 'none', 'lateness_p99_us': 65.0}),
], ids=['wrench', 'joint_state', 'clock', 'diagnostics'])
def test_the_length_of_each_kind_published_is_what_rosbags_writes(msg):
    length = messages.cdr_length(msg)
    assert _rosbags_length(msg, serialize_message(msg)[:length]) == length


def test_the_controller_state_template_is_cut_to_its_real_length():
    labels = topics.CONTROLLER_STATE_LABELS
    template = messages.MessageTemplate(
        lambda stamp, v: messages.labelled(stamp, labels, v), len(labels), 1000.0)
    values = [0.25 * i for i in range(len(labels))]
    raw = template.render(7, 5, values)
    msg = messages.labelled(messages.time_msg(7.000000005), labels, values)
    # rclpy's own bytes may be longer (bytes it never wrote after the last empty
    # sequence), which rosbags rejects.
    assert len(raw) == messages.cdr_length(msg) <= len(serialize_message(msg))
    assert deserialize_message(raw, type(msg)) == msg
    assert _rosbags_length(msg, raw) == len(raw)
