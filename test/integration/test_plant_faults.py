"""The plant node's fault injection: `inject.*` parameters set live reach the drive.

The real PlantNode (rclpy) answers from its own thread on a `virtual` bus; the other end
is the controller's DriveLink, so what is checked is what a controller would see.
"""

import os
import signal
import subprocess
import sys
import time

import pytest
import rclpy
from rclpy.parameter import Parameter

from nodes_harness import wait_for
from tsic_ros.hal.drive import DriveLink
from tsic_ros.hal.faults import EMCY_FOR_FAULT, DriveState, FaultCode
from tsic_ros.hal.transport import CanTransport
from tsic_ros.nodes.plant_node import PlantNode


@pytest.fixture
def bench():
    channel = f'tsic-faults{os.getpid()}_{time.monotonic_ns()}'
    context = rclpy.Context()
    rclpy.init(context=context)
    plant = PlantNode(context=context, parameter_overrides=[
        Parameter('can.interface', value='virtual'), Parameter('can.channel', value=channel)])
    transport = CanTransport('virtual', channel)
    link = DriveLink(transport, plant.drive.endpoint.node_id)
    yield plant, link
    transport.close()
    plant.destroy_node()
    rclpy.try_shutdown(context=context)


def cycle(link, timeout_s=2.0, torque=0.1):
    """One lockstep cycle against the plant's thread: SYNC, replies, enabling command."""
    link.send_sync()
    result = link.collect(timeout_s)
    link.send_torque(torque, enable=True)
    return result


def test_inject_mode_set_live_faults_the_drive_over_the_bus(bench):
    plant, link = bench
    wait_for(lambda: cycle(link).feedback_ok and plant.drive.state == DriveState.ENABLED,
             10, 'the plant to answer and enable')
    results = plant.set_parameters([Parameter('inject.emcy_code', value=7),
                                    Parameter('inject.mode', value='emcy')])
    assert all(r.successful for r in results)
    assert plant.drive.inject.mode == 'emcy'
    wait_for(lambda: cycle(link).drive_state == DriveState.FAULT, 10, 'the injected fault')
    info = EMCY_FOR_FAULT[FaultCode.LOAD_ENCODER]
    assert link.last_emcy == (info.error_code, info.error_register, FaultCode.LOAD_ENCODER)
    assert link.fault_code == FaultCode.LOAD_ENCODER
    assert plant.drive.state == DriveState.FAULT
    # Latched until the controller's reset, as a real drive's fault; then back to work.
    link.reset_fault()
    wait_for(lambda: cycle(link).drive_state == DriveState.ENABLED, 10, 'the reset')
    # Silent, live: no reply at all, while the plant goes on stepping.
    assert plant.set_parameters([Parameter('inject.mode', value='silent')])[0].successful
    wait_for(lambda: cycle(link, 0.05).missed_cycles >= 3, 10, 'the drive to fall silent')
    periods = plant.drive.periods
    link.send_sync()
    wait_for(lambda: plant.drive.periods > periods, 10, 'the plant to step while silent')
    assert plant.drive.injected.silent_periods >= 3
    assert plant.drive.injected.commands_unheard >= 2


def test_inject_parameters_are_declared_with_ranges_and_validated(bench):
    plant, _ = bench
    desc = plant.describe_parameter('inject.emcy_code')
    assert (desc.integer_range[0].from_value, desc.integer_range[0].to_value) == (1, 9)
    assert 'overcurrent' in desc.description
    assert 'encoder_slip' in plant.describe_parameter('inject.mode').description
    for name, value in (('inject.mode', 'bogus'), ('inject.slip_counts', 10**6),
                        ('inject.garbage_per_period', -1)):
        result = plant.set_parameters([Parameter(name, value=value)])[0]
        assert not result.successful and name.split('.')[1] in result.reason, name
    assert plant.get_parameter('inject.mode').value == 'none'
    assert plant.drive.inject.mode == 'none'


def test_in_real_time_the_drive_answers_from_its_own_process(request):
    """`realtime`: the drive runs in a process of its own (runtime.drive_process); the node
    publishes its ground truth and hands it `inject.*` live; closing ends the process."""
    from sensor_msgs.msg import JointState

    from tsic_ros import topics

    key = abs(hash(request.node.name)) % 4000
    group, port = f'ff11::7473:{os.getpid() & 0xFFFF:x}:{key:x}', 54000 + key
    context = rclpy.Context()
    rclpy.init(context=context)
    plant = PlantNode(context=context, parameter_overrides=[
        Parameter('can.interface', value='udp_multicast'), Parameter('can.channel', value=group),
        Parameter('can.port', value=port), Parameter('realtime', value=True)])
    probe = rclpy.create_node('probe', context=context)
    truths = []
    probe.create_subscription(JointState, topics.GROUND_TRUTH, truths.append, 1000)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(probe)
    transport = CanTransport('udp_multicast', group, port=port)
    link = DriveLink(transport, 1)
    try:
        assert plant.drive is None  # not in this process
        child = plant.drive_process.pid
        wait_for(lambda: cycle(link, 0.5).feedback_ok, 10, 'the drive process to answer')

        def spin_cycle(condition):
            cycle(link, 0.5)
            executor.spin_once(timeout_sec=0.001)
            return condition()
        wait_for(lambda: spin_cycle(lambda: len(truths) >= 20), 20, 'its ground truth')
        assert list(truths[-1].name) == list(topics.GROUND_TRUTH_LABELS)
        assert plant.set_parameters([Parameter('inject.emcy_code', value=2),
                                     Parameter('inject.mode', value='emcy')])[0].successful
        wait_for(lambda: cycle(link).drive_state == DriveState.FAULT, 10, 'the injected fault')
        assert link.fault_code == FaultCode.OVERCURRENT
    finally:
        transport.close()
        plant.destroy_node()
        probe.destroy_node()
        rclpy.try_shutdown(context=context)
    assert not plant.drive_process.alive
    with pytest.raises(ProcessLookupError):
        os.kill(child, 0)


def test_the_drive_process_answers_while_the_node_is_stopped(tmp_path):
    """Nothing on the reply path waits for the node (issue 11, item 6): `tsic-plant` with
    `realtime` held stopped (SIGSTOP: no ROS, no GIL, no thread of it runs), its drive
    process still answers every SYNC."""
    from tsic_ros.tools.bench_rig import DRIVE_MARKER, descendants
    from tsic_ros.tools.rig import free_port, multicast_group

    group, port = multicast_group(), free_port()
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_DOMAIN_ID=str(190 + 2 * (os.getpid() % 10)))
    node = subprocess.Popen(
        [os.path.join(os.path.dirname(sys.executable), 'tsic-plant'), '--ros-args',
         '-p', 'can.interface:=udp_multicast', '-p', f'can.channel:={group}',
         '-p', f'can.port:={port}', '-p', 'realtime:=true'],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path)
    transport = CanTransport('udp_multicast', group, port=port)
    link = DriveLink(transport, 1)
    stopped = False
    try:
        wait_for(lambda: node.poll() is not None or cycle(link, 0.2).feedback_ok, 30,
                 'the plant to answer')
        assert node.poll() is None, node.stderr.read()
        children = descendants(DRIVE_MARKER, root=node.pid)
        assert len(children) == 1
        os.kill(node.pid, signal.SIGSTOP)
        stopped = True
        answered = sum(cycle(link, 0.5).feedback_ok for _ in range(300))
        assert answered == 300
        assert node.poll() is None  # still there, stopped, while its drive answered
    finally:
        if stopped:
            os.kill(node.pid, signal.SIGCONT)
        node.terminate()
        node.wait(30)
        transport.close()
