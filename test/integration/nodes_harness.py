"""Test harness: the in-process rig plus a probe that records /tsic/controller_state."""

import math

from sensor_msgs.msg import JointState

from tsic_ros.nodes.inprocess import InProcessRig, trajectory_msg, wait_for  # noqa: F401


class Rig(InProcessRig):
    """InProcessRig that also keeps every /tsic/controller_state it receives."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.states = []
        self.probe.create_subscription(JointState, '/tsic/controller_state',
                                       self._on_state, 10000)

    def _on_state(self, msg):
        t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        self.states.append((t, dict(zip(msg.name, msg.position))))

    def run_cycles(self, n, timeout_s=120.0):
        target = self.cycles() + n
        wait_for(lambda: self.cycles() >= target or self.loop.faulted, timeout_s,
                 f'{n} control cycles')


def rmse(pairs):
    return math.sqrt(sum((a - b) ** 2 for a, b in pairs) / len(pairs))
