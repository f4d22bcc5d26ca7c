"""Plant and controller nodes in one process on one CAN bus, spun by one executor.

python-can's `virtual` bus lives inside one process, so this is how the loop closes over
it: the demo and the in-process tests use it. Any other interface works too.
"""

import os
import threading
import time

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from tsic_ros import topics
from tsic_ros.exceptions import WaitTimeout
from tsic_ros.nodes.controller_node import ControllerNode
from tsic_ros.nodes.plant_node import PlantNode


def wait_for(condition, timeout_s, what):
    """Poll `condition` until true.

    :raises WaitTimeout: (a TimeoutError) naming `what` after `timeout_s`.
    """
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise WaitTimeout(f'timed out after {timeout_s} s waiting for {what}')
        time.sleep(0.01)


class SpinThread:
    """A thread that spins `executor` until :meth:`close`, which then shuts it down.

    Not `executor.spin()` in the thread and `executor.shutdown()` from another one:
    shutdown destroys the executor's guard condition and its iterator right after it
    wakes the spinning thread, which may still be using them (rclpy #968), and that thread
    then dies with a traceback. Here the thread leaves its loop before the shutdown.

    :param executor: an rclpy executor with its nodes added
    :param poll_s: wall s each spin waits at most, so the thread sees a close that soon
    """

    def __init__(self, executor, poll_s=0.05):
        self.executor = executor
        self._poll_s = poll_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        executor, stop, poll_s = self.executor, self._stop, self._poll_s
        while not stop.is_set() and executor.context.ok():
            executor.spin_once(timeout_sec=poll_s)

    def close(self, timeout_s=5.0):
        """Stop spinning (waiting at most `timeout_s` for the thread), shut the executor
        down; True if the thread had left its loop by then. Safe to call more than once."""
        self._stop.set()
        self._thread.join(timeout_s)
        self.executor.shutdown()
        return not self._thread.is_alive()


def trajectory_msg(joint, points):
    """JointTrajectory through (t_s, position_rad[, velocity_rad_s]) points."""
    msg = JointTrajectory()
    msg.joint_names = [joint]
    for point in points:
        t, p = point[0], point[1]
        v = point[2] if len(point) > 2 else 0.0
        sec = int(t)
        out = JointTrajectoryPoint(positions=[p], velocities=[v])
        out.time_from_start.sec = sec
        out.time_from_start.nanosec = int(round((t - sec) * 1e9))
        msg.points.append(out)
    return msg


def _of(node, topic):
    """A node-private topic (`~/name`) as another node must spell it."""
    return topic.replace('~', node.get_fully_qualified_name(), 1)


def _params(mapping):
    return [Parameter(name, value=value) for name, value in mapping.items()]


class InProcessRig:
    """Both nodes in free-running lockstep, with the simulated clock on /clock.

    :param interface: python-can interface of the bus both nodes open
    :param channel: its channel (a fresh name per rig on `virtual` isolates rigs)
    :param controller: {parameter: value} overrides for the controller
    :param plant: {parameter: value} overrides for the plant
    """

    def __init__(self, interface='virtual', channel=None, controller=None, plant=None):
        self.channel = channel or f'tsic{os.getpid()}_{time.monotonic_ns()}'
        can = {'can.interface': interface, 'can.channel': self.channel}
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        # On the in-process bus the plant answers in the loop's thread (see PlantNode).
        inline = interface == 'virtual'
        self.plant = PlantNode(serve_thread=not inline, context=self.context,
                               parameter_overrides=_params({**can, **(plant or {})}))
        self.controller = ControllerNode(
            drive_peer=self.plant.serve_pending if inline else None, context=self.context,
            parameter_overrides=_params({
                **can, 'loop.mode': 'free_run', 'autostart': True, 'use_sim_time': True,
                **(controller or {})}))
        self.probe = rclpy.create_node('rig_probe', context=self.context)
        self.traj_pub = self.probe.create_publisher(
            JointTrajectory, _of(self.controller, topics.TRAJECTORY), 10)
        self.setpoint_pub = self.probe.create_publisher(
            JointState, _of(self.controller, topics.SETPOINT), 10)
        # One executor thread is all the callbacks need (the loop and the plant do not run
        # in it); more threads would only compete with the loop for the GIL.
        self.executor = SingleThreadedExecutor(context=self.context)
        for node in (self.plant, self.controller, self.probe):
            self.executor.add_node(node)
        self._spin = SpinThread(self.executor)
        self._closed = False

    @property
    def loop(self):
        return self.controller.loop

    def cycles(self):
        return self.loop.stats.cycles if self.loop is not None else 0

    def sim_time_s(self):
        """The plant's simulated time, s."""
        return self.plant.actuator.t_s

    def wait_running(self, timeout_s=30.0):
        wait_for(lambda: self.loop is not None and self.cycles() > 20, timeout_s,
                 'the control loop to start')

    def run_for(self, duration_s, timeout_s=300.0, progress=None):
        """Let `duration_s` of simulated time pass (stops early on a loop fault)."""
        end = self.sim_time_s() + duration_s

        def done():
            if progress is not None:
                progress(self.sim_time_s())
            return self.sim_time_s() >= end or self.loop.faulted

        wait_for(done, timeout_s, f'{duration_s} s of simulated time')

    def follow(self, points, joint='tsic_joint'):
        self.traj_pub.publish(trajectory_msg(joint, points))

    def close(self):
        if self._closed:
            return
        self._closed = True
        self.controller.trigger_deactivate()
        # Stop spinning before cleanup destroys the controller's entities: the executor's
        # thread would otherwise wait on a guard condition that is gone (a traceback).
        self._spin.close()
        self.controller.trigger_cleanup()  # closes the controller's bus
        self.plant.close()
        for node in (self.controller, self.plant, self.probe):
            node.destroy_node()
        rclpy.try_shutdown(context=self.context)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
