"""The controller's per-cycle messages: a loop :class:`~tsic_ros.runtime.control_loop.Sample`
becomes /joint_states, the torque sensor, the MEDOB estimate and the controller state.

The controller node hands :meth:`SamplePublisher.publish` to its loop; the benchmark
publishes through the same object, so both measure one code path.
"""

import math

from geometry_msgs.msg import WrenchStamped
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from tsic_ros import topics
from tsic_ros.nodes import messages

__all__ = ['SAMPLE_QOS', 'SamplePublisher']

# Reliable with a deep queue: a recorder that keeps up loses no sample.
SAMPLE_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)


class SamplePublisher:
    """The four publishers of one joint's samples on `node`.

    :param node: the rclpy node that owns the publishers
    :param joint_name: the joint named in the messages
    :param ratio: reduction ratio n (the joint torque on /joint_states is n·τm)
    """

    def __init__(self, node, joint_name, ratio):
        self.joint_name = joint_name
        self.ratio = ratio
        self._node = node
        self._joint = node.create_publisher(JointState, topics.JOINT_STATES, SAMPLE_QOS)
        self._sensor = node.create_publisher(WrenchStamped, topics.TORQUE_SENSOR, SAMPLE_QOS)
        self._ext = node.create_publisher(WrenchStamped, topics.EXTERNAL_TORQUE, SAMPLE_QOS)
        self._state = node.create_publisher(JointState, topics.CONTROLLER_STATE, SAMPLE_QOS)

    def publish(self, s):
        """One cycle's messages (runs in the loop thread); silent once ROS shut down."""
        try:
            self._publish(s)
        except Exception:  # noqa: BLE001 - rclpy raises its RCLError, not public
            if self._node.context.ok():
                raise
            # SIGINT shut the context down under the loop: stopping, not a fault.

    def _publish(self, s):
        stamp = messages.time_msg(s.t_s)
        st = s.state
        joint = self.joint_name
        self._joint.publish(messages.joint_state(
            stamp, joint, s.theta_l_rad, s.omega_l_rad_s, self.ratio * s.tau_m_nm))
        if not math.isnan(s.sensor_torque_nm):
            self._sensor.publish(messages.wrench_z(stamp, joint, s.sensor_torque_nm))
        self._ext.publish(messages.wrench_z(stamp, joint, st.tau_ext_nm))
        self._state.publish(messages.labelled(
            stamp, topics.CONTROLLER_STATE_LABELS,
            (s.theta_cmd_rad, s.omega_cmd_rad_s, s.theta_l_rad, s.theta_m_rad, st.kf_kgm2,
             st.theta_c_rad, st.tau_dis_nm, st.tau_bl_nm, st.tau_ext_nm, s.tau_m_nm)))

    def destroy(self):
        """Destroy the four publishers (idempotent)."""
        for name in ('_joint', '_sensor', '_ext', '_state'):
            pub = getattr(self, name)
            if pub is not None:
                self._node.destroy_publisher(pub)
                setattr(self, name, None)
