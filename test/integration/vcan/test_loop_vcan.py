"""The controller and the plant as separate processes over real SocketCAN (vcan0).

Runs where vcan0 exists: on a host with CAN support, or inside the QEMU guest that
`test/integration/test_vcan_suite.py` boots. One plant and one controller process serve
the whole scenario (starting processes is the slow part in an emulated guest): a tracked
trajectory, then the link driven into a wall twice, without and with the ATE
compensation, switched live through the controller's parameters.
"""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import WrenchStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from tsic_ros.analysis.simulate import simulate
from tsic_ros.control.params import ControllerParams
from tsic_ros.control.trajectory import point_to_point
from tsic_ros.plant.params import PlantParams, Scenario

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(
    os.path.abspath(__file__)))))
BIN = os.path.dirname(sys.executable)
CHANNEL = os.environ.get('TSIC_VCAN_CHANNEL', 'vcan0')
# The guest runs Python ~17x slower than the host: generous, condition-based waits.
TIMEOUT_S = float(os.environ.get('TSIC_VCAN_TIMEOUT_S', '600'))
WALL_RAD = 1.6
SPEED_RAD_S = 2.0


def ros_args(params):
    args = []
    for key, value in params.items():
        text = str(value).lower() if isinstance(value, bool) else str(value)
        args += ['-p', f'{key}:={text}']
    return args


class LoopRun:
    """`tsic-plant` and `tsic-controller` on socketcan, and a probe node in this process."""

    def __init__(self, domain_id):
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id))
        can = {'can.interface': 'socketcan', 'can.channel': CHANNEL}
        plant = {**can, 'publish_clock': False, 'publish_every': 1000,
                 'scenario.wall_angle_rad': WALL_RAD}
        controller = {**can, 'loop.mode': 'free_run'}
        self.env = env
        self._controller_cmd = ([os.path.join(BIN, 'tsic-controller'), '--ros-args',
                                 '--params-file',
                                 os.path.join(ROOT, 'config', 'controller.yaml')]
                                + ros_args(controller))
        # The plant first: a controller that finds no drive faults after
        # loop.max_missed_cycles, and starting a process in the guest takes many seconds.
        self.procs = [subprocess.Popen([os.path.join(BIN, 'tsic-plant'), '--ros-args']
                                       + ros_args(plant), env=env, cwd=ROOT)]
        os.environ['ROS_DOMAIN_ID'] = str(domain_id)
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node('vcan_probe', context=self.context)
        qos = QoSProfile(depth=100000, reliability=ReliabilityPolicy.RELIABLE)
        self.states, self.sensor = [], []
        self.node.create_subscription(JointState, '/tsic/controller_state',
                                      lambda m: self.states.append(_labelled(m)), qos)
        self.node.create_subscription(
            WrenchStamped, '/tsic/torque_sensor',
            lambda m: self.sensor.append((_stamp(m.header.stamp), m.wrench.torque.z)), qos)
        self.traj_pub = self.node.create_publisher(
            JointTrajectory, '/controller/joint_trajectory', 10)
        self.params = {name: AsyncParameterClient(self.node, name)
                       for name in ('controller', 'plant')}
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def start_controller(self):
        client = self.params['plant']
        self.spin_until(client.services_are_ready, 'the plant to come up')
        self.procs.append(subprocess.Popen(self._controller_cmd, env=self.env, cwd=ROOT))

    def spin_until(self, condition, what):
        deadline = time.monotonic() + TIMEOUT_S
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

    def run_for(self, duration_s, what):
        end = self.now() + duration_s
        self.spin_until(lambda: self.now() >= end, what)

    def set(self, node, **values):
        client = self.params[node]
        self.spin_until(lambda: client.services_are_ready(), f'{node} parameter service')
        future = client.set_parameters([Parameter(k.replace('__', '.'), value=v)
                                        for k, v in values.items()])
        self.spin_until(future.done, f'{node} parameters to be set')
        results = future.result().results
        assert all(r.successful for r in results), [r.reason for r in results]

    def close(self):
        for proc in self.procs:
            proc.send_signal(signal.SIGINT)
        for proc in self.procs:
            try:
                proc.wait(60)
            except subprocess.TimeoutExpired:
                proc.kill()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def _stamp(stamp):
    return stamp.sec + stamp.nanosec * 1e-9


def _labelled(msg):
    values = dict(zip(msg.name, msg.position))
    values['t'] = _stamp(msg.header.stamp)
    return values


def trajectory(points):
    msg = JointTrajectory()
    msg.joint_names = ['tsic_joint']
    for t, p, v in points:
        point = JointTrajectoryPoint(positions=[p], velocities=[v])
        point.time_from_start.sec = int(t)
        point.time_from_start.nanosec = int(round((t - int(t)) * 1e9))
        msg.points.append(point)
    return msg


def offline_rmse():
    run = simulate(ControllerParams(ts_s=1e-3), PlantParams(), Scenario(),
                   point_to_point(0.5, 2.5, 0.0, 1.0), 3.0)
    window = (run['t_s'] > 0.5) & (run['t_s'] < 2.5)
    return float(np.sqrt(np.mean((run['theta_cmd_rad'] - run['theta_l_rad'])[window] ** 2)))


@pytest.fixture(scope='module')
def loop():
    run = LoopRun(100 + os.getpid() % 100)
    try:
        run.start_controller()
        run.spin_until(lambda: len(run.states) > 5, 'the controller to run')
        print(f'\nloop over interface=socketcan channel={CHANNEL}', flush=True)
        yield run
    finally:
        run.close()


def test_trajectory_tracked_over_socketcan(loop):
    start = len(loop.states)
    loop.traj_pub.publish(trajectory([(2.0, 1.0, 0.0)]))
    loop.spin_until(lambda: any(s['theta_cmd_rad'] > 0.99 for s in loop.states[start:]),
                    'the trajectory to finish')
    loop.run_for(0.5, 'the joint to settle')
    moving = [s for s in loop.states[start:] if 1e-6 < s['theta_cmd_rad'] < 1.0 - 1e-6]
    assert len(moving) > 500
    err = np.array([s['theta_cmd_rad'] - s['theta_l_rad'] for s in moving])
    over_can = float(np.sqrt(np.mean(err ** 2)))
    ref = offline_rmse()
    print(f'tracking RMSE over CAN {over_can:.5f} rad, offline {ref:.5f} rad', flush=True)
    assert over_can < 2.0 * ref
    assert abs(loop.states[-1]['theta_l_rad'] - 1.0) < 0.01


def hit_the_wall(loop, ate):
    """From rest at 1 rad, ramp to 2 rad/s and go on into the wall; return the peak.

    The probe receives the two topics with a lag of its own, in no fixed order, so the
    peak is taken over the sensor's stamps, once both streams have passed the window.
    """
    loop.set('controller', control__ate_compensation=ate, control__ate_in_impedance=ate)
    ramp = 0.5
    first = len(loop.states)
    loop.traj_pub.publish(trajectory([(ramp, 1.0 + 0.5 * SPEED_RAD_S * ramp, SPEED_RAD_S)]))
    picked = {}

    def started():
        for s in loop.states[picked.get('scan', first):]:
            if s['theta_cmd_rad'] > 1.0 + 1e-6:
                picked['t'] = s['t']
                return True
        picked['scan'] = len(loop.states)
        return False

    loop.spin_until(started, 'the approach to start')
    t0, t1 = picked['t'], picked['t'] + 1.0
    loop.spin_until(lambda: loop.now() > t1 and loop.sensor and loop.sensor[-1][0] > t1,
                    'the contact')
    peak = max(abs(torque) for t, torque in loop.sensor if t0 <= t <= t1)
    # Come back past 1 rad and up to it again: the next approach must start from the same
    # history as this one (the gear resting on its forward flank), or the peaks differ by
    # more than the compensation's effect (offline: 3.6 % instead of 9 %).
    loop.traj_pub.publish(trajectory([(0.7, 0.8, 0.0), (1.7, 1.0, 0.0)]))
    loop.run_for(2.5, 'the joint to come back')
    return peak


def test_contact_force_reduced_by_ate_over_socketcan(loop):
    # Start at rest at 1 rad, come there forward (a no-op after the tracking test).
    loop.traj_pub.publish(trajectory([(1.0, 1.0, 0.0)]))
    loop.run_for(1.2, 'the joint to reach 1 rad')
    loop.set('plant', scenario__wall=True)
    without = hit_the_wall(loop, False)
    with_ate = hit_the_wall(loop, True)
    reduction = 100.0 * (without - with_ate) / without
    print(f'peak torque sensor without ATE {without:.3f} N·m, with {with_ate:.3f} N·m: '
          f'reduction {reduction:.1f} %', flush=True)
    assert without > 5.0  # the wall was hit
    assert reduction >= 5.0
