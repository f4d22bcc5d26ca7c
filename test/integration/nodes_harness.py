"""Controller + plant nodes in one process on python-can's `virtual` bus (test harness)."""

import math
import os
import threading
import time

import rclpy
from builtin_interfaces.msg import Duration
from rclpy.executors import MultiThreadedExecutor
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from tsic_ros.nodes.controller_node import ControllerNode
from tsic_ros.nodes.plant_node import PlantNode


def wait_for(condition, timeout_s, what):
    """Poll `condition` until true; fail naming `what` after `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f'timed out after {timeout_s} s waiting for {what}')
        time.sleep(0.01)


def trajectory_msg(joint, points):
    """JointTrajectory through [(t_s, position_rad), ...]."""
    msg = JointTrajectory()
    msg.joint_names = [joint]
    for t, p in points:
        sec = int(t)
        msg.points.append(JointTrajectoryPoint(
            positions=[p], time_from_start=Duration(sec=sec, nanosec=int((t - sec) * 1e9))))
    return msg


class Rig:
    """Both nodes, a probe node that records /tsic/controller_state, one executor."""

    def __init__(self, controller_params=(), plant_params=()):
        self.channel = f'rig{os.getpid()}_{time.monotonic_ns()}'
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        common = [Parameter('can.channel', value=self.channel)]
        self.plant = PlantNode(context=self.context,
                               parameter_overrides=common + list(plant_params))
        self.controller = ControllerNode(context=self.context, parameter_overrides=common + [
            Parameter('loop.mode', value='free_run'), Parameter('autostart', value=True),
            Parameter('use_sim_time', value=True)] + list(controller_params))
        self.probe = rclpy.create_node('probe', context=self.context)
        self.states = []
        self.probe.create_subscription(JointState, '/tsic/controller_state',
                                       self._on_state, 10000)
        self.traj_pub = self.probe.create_publisher(
            JointTrajectory, '/controller/joint_trajectory', 10)
        self.setpoint_pub = self.probe.create_publisher(JointState, '/controller/setpoint', 10)
        self.executor = MultiThreadedExecutor(num_threads=2, context=self.context)
        for node in (self.plant, self.controller, self.probe):
            self.executor.add_node(node)
        self._spin = threading.Thread(target=self.executor.spin, daemon=True)
        self._spin.start()

    def _on_state(self, msg):
        t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        self.states.append((t, dict(zip(msg.name, msg.position))))

    @property
    def loop(self):
        return self.controller._loop

    def cycles(self):
        return self.loop.stats.cycles if self.loop is not None else 0

    def run_cycles(self, n, timeout_s=120.0):
        target = self.cycles() + n
        wait_for(lambda: self.cycles() >= target or self.loop.faulted, timeout_s,
                 f'{n} control cycles')

    def close(self):
        self.controller.trigger_deactivate()
        self.executor.shutdown()
        self.plant.close()
        for node in (self.controller, self.plant, self.probe):
            node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def rmse(pairs):
    return math.sqrt(sum((a - b) ** 2 for a, b in pairs) / len(pairs))
