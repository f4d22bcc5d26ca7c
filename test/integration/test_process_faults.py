"""Process faults (issue 11, item 5): plant and controller as processes on a shared bus.

python-can's `udp_multicast` on an interface-local group (no frame leaves the host) and a
port of this test's own; the controller in `free_run` (lockstep: no deadline depends on
the host's load). The test watches the bus itself (a third python-can bus on the group)
and the controller over ROS (a probe node in a domain of its own). The recorder's SIGKILL
is here with the joint running beside it, and in
test_recorder.test_killed_recorder_leaves_an_analysable_bag counted message by message.
"""

import json
import os
import signal
import subprocess
import sys
import time

import can
import pytest
import yaml

from tsic_ros.hal import codec
from tsic_ros.hal.faults import FaultCode
from tsic_ros.tools import rig as rig_tool

BIN = os.path.dirname(sys.executable)
NODE = 1
TIMEOUT_S = 60.0
# Apart from the other tests' domains (test_rig: 102..141).
DOMAIN = 150 + 2 * (os.getpid() % 20)

pytestmark = pytest.mark.filterwarnings('ignore::DeprecationWarning:lark.utils')


class _Bus:
    """Two processes' bus: the group, the port, the arguments that put a node on it."""

    def __init__(self):
        self.group = rig_tool.multicast_group()
        self.port = rig_tool.free_port()
        self.env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN), PYTHONUNBUFFERED='1',
                        ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
        self.procs = []

    def args(self):
        return ['-p', 'can.interface:=udp_multicast', '-p', f'can.channel:={self.group}',
                '-p', f'can.port:={self.port}']

    def start(self, name, *extra):
        proc = subprocess.Popen([os.path.join(BIN, f'tsic-{name}'), '--ros-args',
                                 *self.args(), *extra], env=self.env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        self.procs.append(proc)
        return proc

    def plant(self):
        # Its own wall-clock watchdog: a controller that dies stops the SYNCs too.
        return self.start('plant', '-p', 'drive.command_timeout_s:=0.5')

    def controller(self):
        return self.start('controller', '-p', 'autostart:=true', '-p', 'loop.mode:=free_run')

    def listen(self):
        return can.Bus(interface='udp_multicast', channel=self.group, port=self.port,
                       receive_own_messages=False)

    def close(self):
        for proc in self.procs:
            if proc.poll() is None:
                proc.kill()
            proc.communicate(timeout=30)


def _wait_frame(bus, kind, timeout_s, predicate=lambda message: True):
    """The first frame of `kind` (node NODE) that `predicate` accepts, or None."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = bus.recv(timeout=0.5)
        if msg is None or codec.classify(msg.arbitration_id, NODE) is not kind:
            continue
        decoded = codec.decode_frame(msg.arbitration_id, bytes(msg.data), NODE)
        if predicate(decoded):
            return decoded
    return None


@pytest.fixture
def bus():
    b = _Bus()
    yield b
    b.close()


def test_a_killed_controller_lets_the_drive_watchdog_take_the_torque_off(bus):
    listener = bus.listen()
    try:
        bus.plant()
        controller = bus.controller()
        running = _wait_frame(listener, codec.Kind.TORQUE_CMD, TIMEOUT_S,
                              lambda cmd: cmd.control & 1)
        assert running is not None, 'the controller never enabled the drive'
        controller.send_signal(signal.SIGKILL)
        emcy = _wait_frame(listener, codec.Kind.EMCY, 10.0)
        assert emcy is not None, 'no EMCY after the controller died'
        assert emcy.fault_code == FaultCode.COMMAND_TIMEOUT
    finally:
        listener.shutdown()


def _ros_probe():
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=DOMAIN)
    node = rclpy.create_node('process_faults_probe', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    return rclpy, context, node, executor


def _spinner(executor):
    def spin_until(condition, timeout_s, what):
        deadline = time.monotonic() + timeout_s
        while not condition():
            assert time.monotonic() < deadline, f'timed out waiting for {what}'
            executor.spin_once(timeout_sec=0.1)
    return spin_until


def test_a_killed_plant_faults_the_controller_and_a_restarted_one_resets(bus):
    from diagnostic_msgs.msg import DiagnosticArray
    from std_srvs.srv import Trigger

    rclpy, context, node, executor = _ros_probe()
    messages = []
    node.create_subscription(DiagnosticArray, '/diagnostics',
                             lambda m: messages.extend(m.status), 10)
    client = node.create_client(Trigger, '/controller/reset_fault')
    spin_until = _spinner(executor)

    def reset():
        future = client.call_async(Trigger.Request())
        spin_until(future.done, 30, 'the reset_fault answer')
        return future.result()

    try:
        plant = bus.plant()
        bus.controller()
        spin_until(lambda: any(s.message == 'ok' for s in messages), TIMEOUT_S,
                   'the controller running')
        plant.send_signal(signal.SIGKILL)
        plant.communicate(timeout=30)
        spin_until(lambda: any('drive silent' in s.message for s in messages), TIMEOUT_S,
                   'the silent-drive fault on /diagnostics')
        assert client.wait_for_service(timeout_sec=30)
        refused = reset()
        assert not refused.success and 'the cause persists' in refused.message
        bus.plant()
        answer = reset()
        deadline = time.monotonic() + TIMEOUT_S
        while not answer.success and time.monotonic() < deadline:
            answer = reset()  # until the new plant answers
        assert answer.success, answer.message
        assert 'drive silent' in answer.message
        messages.clear()
        spin_until(lambda: any(s.message == 'ok' for s in messages), TIMEOUT_S,
                   'the controller running again')
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def test_a_killed_recorder_leaves_the_joint_running_and_its_bag_readable(bus, tmp_path):
    """The recorder SIGKILLed beside a running joint: plant and controller go on without a
    fault, and the bag reads back up to its last chunk on disk."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

    rclpy, context, node, executor = _ros_probe()
    statuses = []
    node.create_subscription(DiagnosticArray, '/diagnostics', lambda m: statuses.extend(
        s for s in m.status if s.name == 'tsic_ros: controller'), 10)
    spin_until = _spinner(executor)
    bag = tmp_path / 'bag'

    def on_disk():
        try:
            info = yaml.safe_load((bag / 'metadata.yaml').read_text())
        except (OSError, yaml.YAMLError):
            return 0
        return info['rosbag2_bagfile_information']['message_count']

    try:
        bus.plant()
        bus.controller()
        # Small chunks, so that several reach the disk before the kill.
        recorder = subprocess.Popen(
            [os.path.join(BIN, 'tsic-recorder'), '--ros-args', '-p', f'bag:={bag}',
             '-p', 'chunk_size_bytes:=32768', '-p', 'chunk_max_duration_s:=0.0'],
            env=bus.env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        bus.procs.append(recorder)
        spin_until(lambda: any(s.message == 'ok' for s in statuses), TIMEOUT_S,
                   'the controller running')
        spin_until(lambda: on_disk() > 1000, TIMEOUT_S, 'chunks of the bag on disk')
        recorder.send_signal(signal.SIGKILL)
        recorder.communicate(timeout=30)
        kept = on_disk()
        statuses.clear()
        spin_until(lambda: len(statuses) >= 3, TIMEOUT_S, 'the controller after the kill')
        assert all(s.level == DiagnosticStatus.OK for s in statuses), statuses[-1].message
        assert all(p.poll() is None for p in bus.procs[:2])  # plant and controller
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    assert recorder.returncode == -signal.SIGKILL
    result = subprocess.run([os.path.join(BIN, 'tsic-analyze'), str(bag), '--json'],
                            capture_output=True, text=True, env=bus.env, timeout=300)
    assert result.returncode == 0, result.stderr
    out = json.loads(result.stdout)
    assert out['truncated_files'], 'a killed recording has no summary'
    assert sum(out['message_counts'].values()) >= kept
    assert out['message_counts']['/tsic/controller_state'] > 0
