"""ros_params.spin_node: an executable's life around real rclpy (init, spin, shutdown)."""

import pytest
import rclpy
from rclpy.node import Node

from tsic_ros.nodes import ros_params


class _Raising(Node):
    """A node whose first timer tick raises, after shutting ROS down if `shut_down`."""

    def __init__(self, shut_down):
        super().__init__('tsic_test_spin_node')
        self.destroyed = False
        self._shut_down = shut_down
        self.create_timer(0.001, self._tick)

    def _tick(self):
        if self._shut_down:
            rclpy.shutdown()
        raise RuntimeError('raised in a callback')

    def destroy_node(self):
        self.destroyed = True
        return super().destroy_node()


def test_an_error_raised_once_ros_is_shut_down_is_a_stop():
    # The shape of the race seen in CI: a SIGINT shuts the context down and rclpy raises
    # an error of its own from the spin instead of ExternalShutdownException.
    node = ros_params.spin_node(lambda: _Raising(shut_down=True), [])
    assert isinstance(node, _Raising)
    assert node.destroyed
    assert not rclpy.ok()


def test_an_error_while_ros_is_up_is_raised_and_ros_still_shut_down():
    made = []

    def make():
        made.append(_Raising(shut_down=False))
        return made[0]

    with pytest.raises(RuntimeError, match='raised in a callback'):
        ros_params.spin_node(make, [])
    assert made[0].destroyed
    assert not rclpy.ok()


def test_a_node_that_fails_to_build_is_not_destroyed_and_ros_is_shut_down():
    def make():
        raise RuntimeError('no node')

    with pytest.raises(RuntimeError, match='no node'):
        ros_params.spin_node(make, [])
    assert not rclpy.ok()
