"""late_log: a node's last words after its context went down (a real rclpy context)."""

import rclpy
from rclpy.node import Node

from tsic_ros.nodes import late_log


def test_after_the_context_is_down_the_line_goes_to_stderr_in_the_loggers_format(capfd):
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=0)
    node = Node('late_log_probe', context=context, start_parameter_services=False)
    try:
        late_log.log(node, 'info', 'while up')
        rclpy.shutdown(context=context)
        late_log.log(node, 'warning', '12 periods dropped')
        err = capfd.readouterr().err
        # Not through the logger (`[WARN] [stamp] [name]`), whose /rosout is gone.
        assert '[WARNING] [late_log_probe]: 12 periods dropped' in err
        assert 'while up' in err  # through the logger (its console line)
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
