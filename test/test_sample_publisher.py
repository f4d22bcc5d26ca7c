"""SamplePublisher: inline and threaded publishing, per-topic rates, the mailbox's counters.

The publishers are stand-ins that record each message (the serialized bytes, and the
message they decode to) and the thread that published it; the real rclpy publishers are
exercised by one test here, the node tests and the benchmark. Threads are synchronised by
events and joins with timeouts, never by sleeping.
"""

import math
import threading

import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import Stores, get_typestore

from tsic_ros import topics
from tsic_ros.control.joint_controller import ControllerState
from tsic_ros.exceptions import ConfigError
from tsic_ros.nodes import messages
from tsic_ros.nodes.sample_publisher import PUBLISHED, SamplePublisher
from tsic_ros.runtime.publish_config import PublishConfig
from tsic_ros.runtime.control_loop import Sample
from tsic_ros.validation import build_dataclass

ROSBAGS = get_typestore(Stores.ROS2_JAZZY)  # an independent CDR reader
JOIN_S = 30.0
PERIOD_S = 1e-3
T0_S = 1_700_000_000.25  # an epoch-sized ROS time: the cycle index must still be exact


class FakePublisher:
    def __init__(self, msg_type, topic, gate=None):
        self.msg_type = msg_type
        self.topic = topic
        self.raw = []
        self.messages = []
        self.threads = set()
        self.gate = gate

    def publish(self, data):
        if self.gate is not None:
            self.gate.entered.set()
            assert self.gate.release.wait(JOIN_S)
        assert isinstance(data, bytes)  # as rclpy takes a serialized message
        self.threads.add(threading.get_ident())
        self.raw.append(data)
        self.messages.append(deserialize_message(data, self.msg_type))

    def stamps(self):
        return [m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in self.messages]


class Gate:
    """Holds the first publish of a topic until released."""

    def __init__(self):
        self.entered = threading.Event()
        self.release = threading.Event()


class FakeContext:
    def __init__(self):
        self.up = True

    def ok(self):
        return self.up


class FakeLogger:
    def __init__(self):
        self.errors = []

    def error(self, text):
        self.errors.append(text)


class FakeNode:
    def __init__(self, gate_topic=None, gate=None):
        self.context = FakeContext()
        self.logger = FakeLogger()
        self.pubs = {}
        self.destroyed = []
        self._gate_topic, self._gate = gate_topic, gate

    def create_publisher(self, msg_type, topic, qos):
        pub = FakePublisher(msg_type, topic, self._gate if topic == self._gate_topic else None)
        self.pubs[topic] = pub
        return pub

    def destroy_publisher(self, pub):
        self.destroyed.append(pub.topic)

    def get_logger(self):
        return self.logger


def state(tau_ext_nm=0.0):
    return ControllerState(*([0.0] * 3), tau_ext_nm, *([0.0] * 10), False, False, 0.0, False)


def sample(k, sensor_nm=0.5):
    t = T0_S + k * PERIOD_S
    return Sample(t, 0.1, 0.0, 0.2, 0.3, 0.0, 0.01, sensor_nm, state(float(k)))


def indices(pub):
    return [round((t - T0_S) / PERIOD_S) for t in pub.stamps()]


@pytest.fixture
def node():
    return FakeNode()


def make(node, **config):
    samples = SamplePublisher(node, 'j', 10.0, PublishConfig(**config), capacity=4096)
    samples.set_timebase(T0_S, PERIOD_S)
    return samples


def test_inline_publishes_the_four_topics_in_the_callers_thread(node):
    samples = make(node)
    assert not samples.threaded
    assert samples.publish(sample(0)) is True
    samples.publish(sample(1, sensor_nm=math.nan))  # no sensor reading this cycle
    me = threading.get_ident()
    for topic in PUBLISHED:
        assert node.pubs[topic].threads == {me}
    assert len(node.pubs[topics.TORQUE_SENSOR].messages) == 1
    assert samples.messages == {topics.JOINT_STATES: 2, topics.TORQUE_SENSOR: 1,
                                topics.EXTERNAL_TORQUE: 2, topics.CONTROLLER_STATE: 2}
    js = node.pubs[topics.JOINT_STATES].messages[0]
    assert js.name == ['j'] and list(js.effort) == [pytest.approx(0.1)]  # n·τm
    assert samples.mailbox.put_count == 0


@pytest.mark.parametrize('joint', ['j', 'a_longer_joint_name'])
def test_the_bytes_are_those_of_the_message_builders(node, joint):
    """Patched templates publish what serializing the built messages gives."""
    samples = make(node)
    samples.joint_name = joint
    s = Sample(1234.000123456789, -0.25, 1.5, 0.125, -3.75, 2.5e-3, 0.0625, -1.0e-9,
               ControllerState(0.1, 0.2, 0.3, -0.4, 0.5, 0.6, 0.007, 0.8, 0.9, 1.0, 1.1,
                               1.2, 1.3, 0.0625, False, False, 0.0, False))
    samples.publish(s)
    stamp = messages.time_msg(s.t_s)
    st = s.state
    expected = {
        topics.JOINT_STATES: messages.joint_state(stamp, joint, s.theta_l_rad,
                                                  s.omega_l_rad_s, 10.0 * s.tau_m_nm),
        topics.TORQUE_SENSOR: messages.wrench_z(stamp, joint, s.sensor_torque_nm),
        topics.EXTERNAL_TORQUE: messages.wrench_z(stamp, joint, st.tau_ext_nm),
        topics.CONTROLLER_STATE: messages.labelled(
            stamp, topics.CONTROLLER_STATE_LABELS,
            (s.theta_cmd_rad, s.omega_cmd_rad_s, s.theta_l_rad, s.theta_m_rad, st.kf_kgm2,
             st.theta_c_rad, st.tau_dis_nm, st.tau_bl_nm, st.tau_ext_nm, s.tau_m_nm,
             0.0, 0.0)),
    }
    for topic, msg in expected.items():
        (raw,) = node.pubs[topic].raw
        # Equal field by field (CDR padding bytes are left unspecified by the serializer).
        assert deserialize_message(raw, type(msg)) == msg, topic
        # The real length, no more: an independent reader that checks it takes the bytes
        # (rclpy's own serialization of a JointState is up to 12 bytes too long).
        assert len(raw) == messages.cdr_length(msg) <= len(serialize_message(msg))
        msgtype = f'{type(msg).__module__.split(".")[0]}/msg/{type(msg).__name__}'
        decoded = ROSBAGS.deserialize_cdr(raw, msgtype)
        assert len(ROSBAGS.serialize_cdr(decoded, msgtype)) == len(raw), topic


def test_threaded_publishes_every_sample_in_order_from_another_thread(node):
    samples = make(node)
    samples.start()
    samples.start()  # idempotent
    assert samples.threaded
    n = 2000
    assert all(samples.publish(sample(k)) for k in range(n))
    assert samples.stop(JOIN_S)
    assert samples.stop() and not samples.threaded  # idempotent
    me = threading.get_ident()
    for topic in PUBLISHED:
        pub = node.pubs[topic]
        assert indices(pub) == list(range(n))
        assert len(pub.threads) == 1 and me not in pub.threads
    estimates = [m.wrench.torque.z for m in node.pubs[topics.EXTERNAL_TORQUE].messages]
    assert estimates == [float(k) for k in range(n)]
    diag = samples.diagnostics()
    assert diag['samples_put'] == diag['samples_published'] == n
    assert diag['samples_dropped'] == 0 and diag['publisher'] == 'inline'


def test_stop_publishes_what_is_left(node):
    gate = Gate()
    node = FakeNode(topics.JOINT_STATES, gate)
    samples = make(node)
    samples.start()
    samples.publish(sample(0))
    assert gate.entered.wait(JOIN_S)  # the thread holds sample 0 in publish
    for k in range(1, 50):
        samples.publish(sample(k))
    assert samples.mailbox.high_water >= 49
    stopper = threading.Thread(target=samples.stop, args=(JOIN_S,))
    stopper.start()
    gate.release.set()
    stopper.join(JOIN_S)
    assert not stopper.is_alive() and not samples.threaded
    assert indices(node.pubs[topics.CONTROLLER_STATE]) == list(range(50))


def test_a_full_mailbox_drops_new_samples_and_counts_them():
    gate = Gate()
    node = FakeNode(topics.JOINT_STATES, gate)
    samples = SamplePublisher(node, 'j', 1.0, capacity=8)
    samples.set_timebase(T0_S, PERIOD_S)
    samples.start()
    assert samples.publish(sample(0))
    assert gate.entered.wait(JOIN_S), node.logger.errors  # stuck in publish: nobody drains
    accepted = [samples.publish(sample(k)) for k in range(1, 21)]
    assert accepted == [True] * 8 + [False] * 12
    diag = samples.diagnostics()
    assert diag['samples_dropped'] == 12 and diag['mailbox_high_water'] == 8
    assert diag['publisher'] == 'thread'
    gate.release.set()
    assert samples.stop(JOIN_S)
    assert indices(node.pubs[topics.JOINT_STATES]) == list(range(9))


def test_flush_waits_for_the_thread(node):
    samples = make(node)
    samples.start()
    for k in range(100):
        samples.publish(sample(k))
    assert samples.flush(JOIN_S)
    assert len(node.pubs[topics.TORQUE_SENSOR].messages) == 100
    samples.stop()


@pytest.mark.parametrize('threaded', [False, True])
def test_each_topic_at_its_own_rate_by_cycle_index(node, threaded):
    samples = make(node, joint_states_every=2, torque_sensor_every=1,
                   external_torque_every=5, controller_state_every=10)
    if threaded:
        samples.start()
    # Cycle 7 lost its feedback: nothing published then, the others keep their grid.
    ks = [k for k in range(1000) if k != 7]
    for k in ks:
        samples.publish(sample(k))
    samples.stop(JOIN_S)
    assert indices(node.pubs[topics.JOINT_STATES]) == list(range(0, 1000, 2))
    assert indices(node.pubs[topics.TORQUE_SENSOR]) == ks
    assert indices(node.pubs[topics.EXTERNAL_TORQUE]) == list(range(0, 1000, 5))
    assert indices(node.pubs[topics.CONTROLLER_STATE]) == list(range(0, 1000, 10))
    assert samples.messages == {topics.JOINT_STATES: 500, topics.TORQUE_SENSOR: 999,
                                topics.EXTERNAL_TORQUE: 200, topics.CONTROLLER_STATE: 100}


def test_rates_change_live(node):
    samples = make(node)
    for k in range(10):
        samples.publish(sample(k))
    samples.config = PublishConfig(controller_state_every=4)
    for k in range(10, 20):
        samples.publish(sample(k))
    assert indices(node.pubs[topics.CONTROLLER_STATE]) == list(range(10)) + [12, 16]
    assert len(node.pubs[topics.JOINT_STATES].messages) == 20


def test_without_a_timebase_samples_are_counted(node):
    samples = SamplePublisher(node, 'j', 1.0, PublishConfig(joint_states_every=3))
    for k in range(9):
        samples.publish(sample(100 + 7 * k))  # any stamps: every third sample
    assert len(node.pubs[topics.JOINT_STATES].messages) == 3


def test_publish_config_is_validated():
    assert not PublishConfig().decimated
    assert PublishConfig(torque_sensor_every=2).decimated
    with pytest.raises(ConfigError, match='joint_states_every'):
        PublishConfig(joint_states_every=0)
    with pytest.raises(ConfigError, match='publish.controller_state_every'):
        build_dataclass(PublishConfig, {'controller_state_every': 'x'}, 'publish')
    with pytest.raises(ConfigError, match='publish.bogus'):
        build_dataclass(PublishConfig, {'bogus': 1}, 'publish')
    assert build_dataclass(PublishConfig, {'joint_states_every': 10.0}, 'publish') == \
        PublishConfig(joint_states_every=10)


def test_errors_after_shutdown_are_silent_before_they_are_raised(node):
    samples = make(node)

    def broken(msg):
        raise RuntimeError('publisher gone')

    node.pubs[topics.JOINT_STATES].publish = broken
    with pytest.raises(RuntimeError):
        samples.publish(sample(0))
    node.context.up = False
    samples.publish(sample(1))  # ROS shut down under the loop: stopping, not a fault
    samples.start()
    samples.publish(sample(2))
    assert samples.stop(JOIN_S)  # the thread ended quietly
    assert node.logger.errors == []


def test_the_thread_logs_an_error_once_and_goes_on(node):
    samples = make(node)
    calls = []

    def flaky(msg):
        calls.append(msg)
        if len(calls) <= 3:
            raise RuntimeError('transient')
        node.pubs[topics.EXTERNAL_TORQUE].messages.append(msg)

    node.pubs[topics.EXTERNAL_TORQUE].publish = flaky
    samples.start()
    for k in range(10):
        samples.publish(sample(k))
    assert samples.stop(JOIN_S)
    assert samples.errors == 3 and len(node.logger.errors) == 1
    assert len(node.pubs[topics.EXTERNAL_TORQUE].messages) == 7
    assert samples.published_samples == 10


def test_destroy_stops_the_thread_and_the_publishers(node):
    samples = make(node)
    samples.start()
    samples.publish(sample(0))
    samples.destroy()
    samples.destroy()
    assert not samples.threaded
    assert sorted(node.destroyed) == sorted(PUBLISHED)
    assert len(node.pubs[topics.JOINT_STATES].messages) == 1


def test_threaded_through_a_real_rclpy_node():
    """The four topics reach a subscriber, published by the thread."""
    import rclpy
    from geometry_msgs.msg import WrenchStamped
    from rclpy.executors import SingleThreadedExecutor

    from tsic_ros.nodes.sample_publisher import SAMPLE_QOS

    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node('test_sample_publisher', context=context)
        probe = rclpy.create_node('test_sample_probe', context=context)
        got = []
        probe.create_subscription(WrenchStamped, topics.TORQUE_SENSOR,
                                  lambda m: got.append(m.wrench.torque.z), SAMPLE_QOS)
        samples = SamplePublisher(node, 'j', 1.0)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(probe)
        for _ in range(600):  # until discovery matched (spin_once waits on the middleware)
            if node.count_subscribers(topics.TORQUE_SENSOR) >= 1:
                break
            executor.spin_once(timeout_sec=0.05)
        samples.start()
        for k in range(100):
            samples.publish(sample(k, sensor_nm=k / 100.0))
        assert samples.stop(JOIN_S)
        for _ in range(2000):
            if len(got) >= 100:
                break
            executor.spin_once(timeout_sec=0.05)
        assert got == [k / 100.0 for k in range(100)]
        samples.destroy()
        executor.shutdown()
        probe.destroy_node()
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def test_templates_render_what_the_builders_build():
    # The plant's ground truth and /clock go out as these bytes (plant_node).
    from builtin_interfaces.msg import Time
    from rosgraph_msgs.msg import Clock

    labels = topics.GROUND_TRUTH_LABELS
    truth = messages.MessageTemplate(lambda stamp, v: messages.labelled(stamp, labels, v),
                                     len(labels), 765432.0)
    values = (0.25, -1.5, 3.0, float('nan'), 0.0, -2e-9)
    got = deserialize_message(truth.render(7, 123456789, values), type(truth.type()))
    want = messages.labelled(messages.time_msg(7.123456789), labels, values)
    assert got.header.stamp == want.header.stamp and list(got.name) == list(want.name)
    assert [repr(v) for v in got.position] == [repr(v) for v in want.position]
    clock = messages.MessageTemplate(lambda stamp, _v: Clock(clock=stamp), 0, 0.0)
    for sec, nanosec in ((0, 0), (1_700_000_000, 999_999_999)):
        assert clock.render(sec, nanosec, ()) == serialize_message(
            Clock(clock=Time(sec=sec, nanosec=nanosec)))
