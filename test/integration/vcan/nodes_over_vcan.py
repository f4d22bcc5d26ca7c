"""What the vcan tests that run the nodes share: `tsic-plant` and `tsic-controller` as
processes on socketcan, and a probe node in this process that keeps every
/tsic/controller_state.

The guest runs Python ~17x slower than the host: every wait is a condition with a
timeout (TIMEOUT_S, `TSIC_VCAN_TIMEOUT_S`), and a long one says where the run is.
"""

import os
import signal
import subprocess
import sys
import time

import rclpy
from rcl_interfaces.srv import ListParameters
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(
    os.path.abspath(__file__)))))
BIN = os.path.dirname(sys.executable)
CHANNEL = os.environ.get('TSIC_VCAN_CHANNEL', 'vcan0')
TIMEOUT_S = float(os.environ.get('TSIC_VCAN_TIMEOUT_S', '600'))
# Every message the probe receives is kept: nothing may be dropped while the test waits.
KEEP_ALL = QoSProfile(depth=100000, reliability=ReliabilityPolicy.RELIABLE)


def ros_args(params):
    """`-p name:=value` for each of `params` (booleans as ROS writes them)."""
    args = []
    for key, value in params.items():
        text = str(value).lower() if isinstance(value, bool) else str(value)
        args += ['-p', f'{key}:={text}']
    return args


def stamp_s(stamp):
    """A builtin_interfaces/Time, s."""
    return stamp.sec + stamp.nanosec * 1e-9


def labelled(msg):
    """A /tsic/controller_state as {name: value}, its stamp as `t` (s)."""
    values = dict(zip(msg.name, msg.position))
    values['t'] = stamp_s(msg.header.stamp)
    return values


class NodesOverVcan:
    """The plant's process started at once, the controller's by :meth:`start_controller`;
    the probe `node` in a context of its own, spun by :meth:`spin_until`; `states` every
    /tsic/controller_state (:func:`labelled`).

    :param plant: the plant's parameters beyond the bus (socketcan on CHANNEL)
    :param controller: the controller's, over config/controller.yaml
    """

    def __init__(self, domain_id, probe_name, plant, controller):
        self.env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id))
        can = {'can.interface': 'socketcan', 'can.channel': CHANNEL}
        self._controller_cmd = ([os.path.join(BIN, 'tsic-controller'), '--ros-args',
                                 '--params-file',
                                 os.path.join(ROOT, 'config', 'controller.yaml')]
                                + ros_args({**can, **controller}))
        # The plant first: a controller that finds no drive faults after its boot timeout,
        # and starting a process in the guest takes many seconds.
        self.procs = [subprocess.Popen([os.path.join(BIN, 'tsic-plant'), '--ros-args']
                                       + ros_args({**can, **plant}), env=self.env, cwd=ROOT)]
        os.environ['ROS_DOMAIN_ID'] = str(domain_id)
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(probe_name, context=self.context)
        self.states = []
        self.node.create_subscription(JointState, '/tsic/controller_state',
                                      lambda m: self.states.append(labelled(m)), KEEP_ALL)
        self._plant_params = self.node.create_client(ListParameters, '/plant/list_parameters')
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def start_controller(self):
        """Start the controller once the plant's node is up."""
        self.spin_until(self._plant_params.service_is_ready, 'the plant to come up')
        self.procs.append(subprocess.Popen(self._controller_cmd, env=self.env, cwd=ROOT))

    def spin_until(self, condition, what, timeout_s=TIMEOUT_S):
        """Spin the probe until `condition()`; fail on a timeout or a process that ended."""
        deadline = time.monotonic() + timeout_s
        report = time.monotonic() + 30.0
        while not condition():
            if time.monotonic() > report:
                # The guest is slow: say where the run is, so a long wait is visibly alive.
                print(f'  ... waiting for {what}: loop time {self.now():.3f} s, '
                      f'{len(self.states)} states', flush=True)
                report += 30.0
            for proc in self.procs:
                assert proc.poll() is None, f'{proc.args[0]} exited with {proc.returncode}'
            assert time.monotonic() < deadline, f'timed out waiting for {what}'
            self.executor.spin_once(timeout_sec=0.05)

    def now(self):
        """Loop time of the newest controller state, s."""
        return self.states[-1]['t'] if self.states else -1.0

    def close(self):
        """SIGINT to every process (killed after 60 s), the probe destroyed."""
        for proc in self.procs:
            proc.send_signal(signal.SIGINT)
        for proc in self.procs:
            try:
                proc.wait(60)
            except subprocess.TimeoutExpired:
                proc.kill()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
