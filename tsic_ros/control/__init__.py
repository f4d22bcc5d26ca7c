"""Pure discrete-time control core (SPEC §2, §3): no rclpy, no python-can."""

from tsic_ros.control.joint_controller import ControllerState, JointController
from tsic_ros.control.params import ControllerParams

__all__ = ['ControllerParams', 'ControllerState', 'JointController']
