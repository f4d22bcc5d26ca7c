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
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.srv import ListParameters
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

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
        self._plant_cmd = ([os.path.join(BIN, 'tsic-plant'), '--ros-args']
                           + ros_args({**can, **plant}))
        self.procs = [subprocess.Popen(self._plant_cmd, env=self.env, cwd=ROOT)]
        os.environ['ROS_DOMAIN_ID'] = str(domain_id)
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(probe_name, context=self.context)
        self.states = []
        self.node.create_subscription(JointState, '/tsic/controller_state',
                                      lambda m: self.states.append(labelled(m)), KEEP_ALL)
        self._plant_params = self.node.create_client(ListParameters, '/plant/list_parameters')
        # (wall s, level, message, {key: value}) of each /diagnostics of the controller.
        self.diagnostics = []
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag,
                                      KEEP_ALL)
        self.reset_client = self.node.create_client(Trigger, '/controller/reset_fault')
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def start_controller(self):
        """Start the controller once the plant's node is up."""
        self.spin_until(self._plant_params.service_is_ready, 'the plant to come up')
        self.procs.append(subprocess.Popen(self._controller_cmd, env=self.env, cwd=ROOT))

    def start_plant(self):
        """Start another plant process (after :meth:`kill` of the first), as at the start."""
        self.procs.insert(0, subprocess.Popen(self._plant_cmd, env=self.env, cwd=ROOT))

    def kill(self, proc):
        """SIGKILL `proc`, one of `procs`, and wait for it (it leaves `procs`)."""
        self.procs.remove(proc)
        proc.kill()
        proc.wait(60)

    def _on_diag(self, msg):
        for status in msg.status:
            if status.name.endswith(': controller'):
                level = status.level
                level = int.from_bytes(level, 'little') if isinstance(level, bytes) else level
                self.diagnostics.append((time.monotonic(), int(level), status.message,
                                         {kv.key: kv.value for kv in status.values}))

    def latest_diagnostics(self, after_s):
        """The first /diagnostics of the controller received after wall time `after_s`."""
        self.spin_until(lambda: self.diagnostics and self.diagnostics[-1][0] > after_s,
                        'a /diagnostics of the controller')
        return self.diagnostics[-1]

    def reset_fault(self):
        """Call ~/reset_fault; its (success, message)."""
        self.spin_until(self.reset_client.service_is_ready, 'the reset_fault service')
        future = self.reset_client.call_async(Trigger.Request())
        self.spin_until(future.done, 'the reset_fault answer')
        return future.result().success, future.result().message

    def recover(self, what, timeout_s=120.0):
        """`~/reset_fault` until it is taken, then spin until a state published after it
        has come: states the loop published while faulted may still be on their way (a
        slow guest), and a move timed from them would start before the reset."""
        self.spin_until(lambda: self.reset_fault()[0], what, timeout_s=timeout_s)
        self.spin_until(lambda: not self.states[-1]['fault'], f'a state after {what}')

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
