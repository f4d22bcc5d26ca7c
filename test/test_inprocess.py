"""inprocess.SpinThread: an executor spun in a thread and shut down after it stopped."""

import threading

import rclpy
from rclpy.executors import SingleThreadedExecutor

from tsic_ros.nodes.inprocess import SpinThread


def test_a_spin_thread_runs_callbacks_and_stops_before_the_shutdown():
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=0)
    node = rclpy.create_node('spin_thread_probe', context=context,
                             start_parameter_services=False)
    try:
        ran = threading.Event()
        node.create_timer(0.01, ran.set)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        spin = SpinThread(executor, poll_s=0.02)
        assert ran.wait(10.0), 'the timer callback did not run'
        assert spin.close() is True
        assert spin.close() is True  # again: nothing left to stop
        assert executor.get_nodes() == []  # shut down: it let go of its nodes
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
