"""The controller's per-cycle messages: a loop :class:`~tsic_ros.runtime.control_loop.Sample`
becomes /joint_states, the torque sensor, the MEDOB estimate and the controller state.

Two ways to publish (the controller node picks one at each activation):

- *inline* (`free_run`): :meth:`SamplePublisher.publish` publishes in the caller's thread.
  In lockstep nothing has a deadline and the loop outruns any publisher, so a hand-off
  would only drop samples that the demo's bags must keep.
- *threaded* (`timer`, after :meth:`~SamplePublisher.start`): :meth:`~SamplePublisher.
  publish` only puts the sample into a :class:`~tsic_ros.runtime.mailbox.Mailbox` and a
  daemon thread publishes it, as `realtime_tools::RealtimePublisher` does in ros2_control.
  rclpy's `publish` holds the GIL for the whole call (SPEC §9), so the loop thread must
  not run it; a full mailbox drops the new sample and counts it, never waits.

The thread is a :class:`~tsic_ros.nodes.publisher_thread.PublisherThread` (polled, short
bursts, SCHED_FIFO below the loop with the loop's real-time settings: see there why).
(Alternating runs on this project's loaded VM, 1 kHz, p99 lateness: 0.2–3.3 ms with the
thread time-shared, 2 µs–1.8 ms with it SCHED_FIFO, the bare floor loop's 2 µs–2.3 ms in
the same runs: the host's stalls are of the same order.)

Each topic has its own rate (:class:`PublishConfig`: every N loop cycles, decided by the
sample's cycle index, so a decimated topic's stamps lie on an exact grid).

Each message is serialized once per joint name with marker values; a sample's stamp and
values are patched into a copy of those bytes, which rclpy publishes as they are. Building
the message objects and serializing them costs ~3× more CPU (and GIL) per message here
(~60–70 µs against ~20 µs with a subscriber matched); the messages decode to the same
fields (`test_sample_publisher` checks it).

The controller node hands :meth:`SamplePublisher.publish` to its loop; the benchmark
publishes through the same object, so both measure one code path.
"""

import dataclasses
import math

from geometry_msgs.msg import WrenchStamped
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from tsic_ros import topics
from tsic_ros.nodes import messages
from tsic_ros.nodes.publisher_thread import PublisherThread
from tsic_ros.runtime.mailbox import Mailbox
from tsic_ros.runtime.publish_config import PublishConfig

__all__ = ['MAILBOX_CAPACITY', 'PRIORITY_BELOW_LOOP', 'PUBLISHED', 'SAMPLE_QOS',
           'SamplePublisher', 'publisher_priority']

# Reliable with a deep queue: a recorder that keeps up loses no sample.
SAMPLE_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
# Samples waiting for the publisher thread: ~1 s at 1 kHz, far beyond a hypervisor stall
# (~90 ms, SPEC §9) or a GIL switch interval (5 ms).
MAILBOX_CAPACITY = 1024
# The publisher thread's SCHED_FIFO priority this far below the loop's (the drive, a
# bench's stand-in for hardware, sits just below the loop).
PRIORITY_BELOW_LOOP = 20

PUBLISHED = (topics.JOINT_STATES, topics.TORQUE_SENSOR, topics.EXTERNAL_TORQUE,
             topics.CONTROLLER_STATE)


def publisher_priority(loop_priority):
    """The publisher thread's SCHED_FIFO priority for a loop at `loop_priority` (1..99)."""
    return max(1, int(loop_priority) - PRIORITY_BELOW_LOOP)


def _templates_of(joint):
    """(joint_states, wrench, controller_state) :class:`_Serialized` for `joint`, built
    by the message builders of :mod:`tsic_ros.nodes.messages`."""
    labels = topics.CONTROLLER_STATE_LABELS
    return (
        messages.MessageTemplate(lambda stamp, v: messages.joint_state(stamp, joint, *v), 3,
                                 987654.0),
        messages.MessageTemplate(lambda stamp, v: messages.wrench_z(stamp, joint, v[0]), 1,
                                 876543.0),
        messages.MessageTemplate(lambda stamp, v: messages.labelled(stamp, labels, v), len(labels),
                    654321.0))


class SamplePublisher:
    """The four publishers of one joint's samples on `node`, inline or threaded.

    Attributes the owner may set between activations: `joint_name`, `ratio`; at any time:
    `config` (a :class:`PublishConfig`, read once per sample).

    :param node: the rclpy node that owns the publishers
    :param joint_name: the joint named in the messages
    :param ratio: reduction ratio n (the joint torque on /joint_states is n·τm)
    :param config: :class:`PublishConfig` (default: every topic at the loop rate)
    :param capacity: the mailbox's capacity in samples (threaded mode)
    """

    def __init__(self, node, joint_name, ratio, config=None, capacity=MAILBOX_CAPACITY):
        self.joint_name = joint_name
        self.ratio = ratio
        self.config = config or PublishConfig()
        self.mailbox = Mailbox(capacity)
        self.published_samples = 0
        """Samples handled, inline or by the thread (each topic published or skipped by
        its rate)."""
        self.messages = dict.fromkeys(PUBLISHED, 0)
        """Messages published per topic."""
        self._node = node
        self._t0_s = 0.0
        self._period_s = None
        self._ordinal = 0
        self._templates_for = None
        self._templates = None
        self._worker = PublisherThread(node, self.mailbox, self._publish,
                                       'tsic-sample-publisher')
        self._joint = node.create_publisher(JointState, topics.JOINT_STATES, SAMPLE_QOS)
        self._sensor = node.create_publisher(WrenchStamped, topics.TORQUE_SENSOR, SAMPLE_QOS)
        self._ext = node.create_publisher(WrenchStamped, topics.EXTERNAL_TORQUE, SAMPLE_QOS)
        self._state = node.create_publisher(JointState, topics.CONTROLLER_STATE, SAMPLE_QOS)

    # -- the loop's callback ---------------------------------------------------------------

    def publish(self, s):
        """The loop's publish callback: hand `s` to the thread (threaded) or publish now.

        Threaded it never blocks: a full mailbox drops `s` and counts it.

        :returns: False if `s` was dropped
        """
        if self._worker.running:
            return self.mailbox.put(s)
        self.publish_now(s)
        return True

    def publish_now(self, s):
        """Publish `s` in the calling thread (inline mode); silent once ROS shut down."""
        try:
            self._publish(s)
        except Exception:  # noqa: BLE001 - rclpy raises its RCLError, not public
            if self._node.context.ok():
                raise
            # SIGINT shut the context down under the loop: stopping, not a fault.

    def set_timebase(self, t0_s, period_s):
        """The loop's cycle times t0 + k·period (s), from which a sample's cycle index k
        is found; without one, samples are counted instead (k = how many came before)."""
        self._t0_s = float(t0_s)
        self._period_s = float(period_s) if period_s else None
        self._ordinal = 0

    # -- the publisher thread --------------------------------------------------------------

    @property
    def threaded(self):
        """True while the publisher thread runs (:meth:`publish` hands off)."""
        return self._worker.running

    @property
    def thread_ident(self):
        """The publisher thread's `threading` ident (None when inline): for its CPU clock
        (`time.pthread_getcpuclockid`)."""
        return self._worker.ident

    @property
    def realtime_status(self):
        """What the publisher thread got of a requested real-time priority."""
        return self._worker.realtime_status

    @property
    def errors(self):
        """Publishing errors of the thread while ROS was up (logged once)."""
        return self._worker.errors

    def start(self, priority=None):
        """Publish from a daemon thread from now on (idempotent).

        :param priority: SCHED_FIFO priority for the thread (None: the creator's policy,
            which it inherits; so call it from a thread without real-time priority).
        """
        self._worker.start(priority)

    def stop(self, timeout_s=5.0):
        """Publish what the mailbox still holds, end the thread and go back to inline
        (idempotent). Stop the loop first: a sample it hands over while the thread ends
        may stay in the mailbox until the next :meth:`start`.

        :returns: True if the thread ended within `timeout_s` s
        """
        return self._worker.stop(timeout_s)

    def flush(self, timeout_s=1.0):
        """Wait until every sample put so far has been handled by the thread.

        :returns: True if it was within `timeout_s` s (always True when inline)
        """
        return self._worker.flush(timeout_s)

    # -- the messages ----------------------------------------------------------------------

    def _index(self, s):
        """The cycle index of sample `s` (see :meth:`set_timebase`)."""
        if self._period_s is not None:
            return round((s.t_s - self._t0_s) / self._period_s)
        k = self._ordinal
        self._ordinal = k + 1
        return k

    def _publish(self, s):
        self.published_samples += 1
        cfg = self.config
        k = self._index(s) if cfg.decimated else 0
        if self._templates_for != self.joint_name:  # the name is in the bytes
            self._templates = _templates_of(self.joint_name)
            self._templates_for = self.joint_name
        joint_state, wrench, state = self._templates
        counts = self.messages
        sec, nanosec = messages.stamp_parts(s.t_s)
        st = s.state
        if k % cfg.joint_states_every == 0:
            self._joint.publish(joint_state.render(sec, nanosec, (
                s.theta_l_rad, s.omega_l_rad_s, self.ratio * s.tau_m_nm)))
            counts[topics.JOINT_STATES] += 1
        if not math.isnan(s.sensor_torque_nm) and k % cfg.torque_sensor_every == 0:
            self._sensor.publish(wrench.render(sec, nanosec, (s.sensor_torque_nm,)))
            counts[topics.TORQUE_SENSOR] += 1
        if k % cfg.external_torque_every == 0:
            self._ext.publish(wrench.render(sec, nanosec, (st.tau_ext_nm,)))
            counts[topics.EXTERNAL_TORQUE] += 1
        if k % cfg.controller_state_every == 0:
            self._state.publish(state.render(sec, nanosec, (
                s.theta_cmd_rad, s.omega_cmd_rad_s, s.theta_l_rad, s.theta_m_rad, st.kf_kgm2,
                st.theta_c_rad, st.tau_dis_nm, st.tau_bl_nm, st.tau_ext_nm, s.tau_m_nm,
                1.0 if st.collision else 0.0, 1.0 if st.fault else 0.0)))
            counts[topics.CONTROLLER_STATE] += 1

    # -- diagnostics and teardown ----------------------------------------------------------

    def diagnostics(self):
        """Flat counters for /diagnostics: how samples leave the loop and what was lost."""
        box = self.mailbox
        return {'publisher': 'thread' if self._worker.running else 'inline',
                'publisher_realtime': self.realtime_status,
                'samples_put': box.put_count, 'samples_published': self.published_samples,
                'samples_dropped': box.dropped, 'samples_waiting': len(box),
                'mailbox_high_water': box.high_water, 'mailbox_capacity': box.capacity,
                'publish_errors': self.errors}

    def destroy(self):
        """Stop the thread (publishing what is left), then destroy the four publishers
        (idempotent)."""
        self.stop()
        for name in ('_joint', '_sensor', '_ext', '_state'):
            pub = getattr(self, name)
            if pub is not None:
                self._node.destroy_publisher(pub)
                setattr(self, name, None)
