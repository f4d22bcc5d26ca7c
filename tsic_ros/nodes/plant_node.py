"""`plant`: the virtual actuator behind the CAN contract, in lockstep with SYNC (SPEC §5).

It publishes the simulated clock on /clock (one tick per SYNC, so the nodes that run with
use_sim_time see simulated time however fast the host is) and the ground truth on
/tsic/plant/ground_truth, which the controller never reads.

With `realtime` (tsic-rig's timer mode), in a process of its own and without
use_sim_time, it answers as hardware does (issue 11 item 6): nothing on its reply path
waits for ROS. The thread that answers the
bus runs SCHED_FIFO (`realtime`, `priority`, below the controller's loop) and hands each
period's ground truth and clock to a publisher thread
(:class:`~tsic_ros.nodes.publisher_thread.PublisherThread`, SCHED_FIFO below it).
Otherwise it publishes in its bus thread, as in lockstep: nothing there has a deadline,
and a hand-off could only drop the ground truth a bag must keep.

Faults are injected through the `inject.*` parameters (hal.virtual_drive.InjectConfig),
live: `ros2 param set /plant inject.mode emcy` makes the drive send an EMCY and fault.
"""

import gc
import sys
import threading

import rclpy
from rcl_interfaces.msg import SetParametersResult
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from tsic_ros import topics
from tsic_ros.console import run_cli
from tsic_ros.exceptions import ConfigError, TsicError
from tsic_ros.hal.device import DeviceEndpoint
from tsic_ros.hal.virtual_drive import InjectConfig, VirtualDrive
from tsic_ros.nodes import messages, ros_params
from tsic_ros.nodes.publisher_thread import PublisherThread
from tsic_ros.nodes.sample_publisher import MAILBOX_CAPACITY, publisher_priority
from tsic_ros.plant.actuator import Actuator
from tsic_ros.runtime import realtime, sections
from tsic_ros.runtime.control_loop import LoopConfig
from tsic_ros.runtime.mailbox import Mailbox
from tsic_ros.validation import build_dataclass, ranges_of

# This node's parameter sections (built by runtime.sections); `can` and `plant` are fixed
# once it runs.
SECTIONS = ('can', 'plant', 'scenario', 'drive')
# The plant's own section, not one of the joint's (runtime.sections): changeable live.
INJECT = 'inject'
# The reply path's SCHED_FIFO priority: below the controller's loop (80 by default), which
# is the bus master, above both nodes' publisher threads.
PRIORITY = 70
# The executor (the main thread: parameter services, discovery) this far below it. In real
# time every thread of the plant runs SCHED_FIFO: a time-shared one preempted while it
# holds the GIL holds up the reply path until the scheduler comes back to it (priority
# inversion through the GIL). Measured on this project's 2-core VM, rig as processes at
# 1 kHz over udp_multicast, 15 s: with the executor time-shared the reply thread stalled
# 4-18 ms 18 times and the controller latched `drive silent`; with it SCHED_FIFO, twice
# 4-5 ms and no fault.
EXECUTOR_BELOW = 40


class PlantNode(Node):
    """Node `plant`; parameters in config/plant.yaml.

    :param serve_thread: answer the bus from a thread of its own (a process of its own,
        or any real bus). False when the controller is in the same process on a `virtual`
        bus: it then calls :meth:`serve_pending` after each frame it sends, and the
        lockstep runs in one thread (two threads handing frames to each other wait on
        each other's wake-ups and on the GIL).
    """

    def __init__(self, serve_thread=True, **kwargs):
        super().__init__('plant', **kwargs)
        rate_range = ranges_of(LoopConfig)['rate_hz']
        self.declare_parameter('rate_hz', 1000.0, ros_params.descriptor(
            'rate_hz', 1000.0, 'control rate: one period per SYNC; equal to the '
            "controller's loop.rate_hz", *rate_range, read_only=True))
        self.declare_parameter('publish_every', 1, ros_params.descriptor(
            'publish_every', 1, 'publish ground truth every N periods', 1, 100000))
        self.declare_parameter('publish_clock', True, ros_params.descriptor(
            'publish_clock', True, 'publish the simulated time on /clock'))
        # Nothing needs a tick every period: the controller stamps its messages with its
        # own loop time, and ROS time (its timers, its activation time, the recorder's
        # receive time) needs ~10 ms. Each tick wakes every executor with use_sim_time.
        self.declare_parameter('clock_every', 10, ros_params.descriptor(
            'clock_every', 10, 'publish /clock every N periods (10 ms at 1 kHz)', 1, 100000))
        # Off by default: a SCHED_FIFO plant beside a controller that is not real time
        # (lockstep on the wall clock, as the vcan tests run) only starves the others;
        # tsic-rig turns it on in timer mode.
        self.declare_parameter('realtime', False, ros_params.descriptor(
            'realtime', False, 'without use_sim_time: the thread answering the bus, the '
            'publisher and the executor run SCHED_FIFO (where the OS allows it)',
            read_only=True))
        priority_range = ranges_of(LoopConfig)['priority']
        self.declare_parameter('priority', PRIORITY, ros_params.descriptor(
            'priority', PRIORITY, "SCHED_FIFO priority of the bus thread (below the "
            "controller's loop.priority)", *priority_range, read_only=True))
        self._names = {
            name: ros_params.declare_dataclass(self, name, sections.SECTIONS[name]())
            for name in SECTIONS}
        self._inject_names = ros_params.declare_dataclass(self, INJECT, InjectConfig())
        joint = self._build()
        inject = self._build_inject()
        rate = self.get_parameter('rate_hz').value
        self._transport = joint.can.open()
        endpoint = DeviceEndpoint(self._transport, joint.can.node_id)
        self.actuator = Actuator(joint.plant, joint.scenario, 1.0 / rate)
        self.drive = VirtualDrive(endpoint, self.actuator, joint.drive, self._on_period,
                                  inject=inject)
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self._pub_truth = self.create_publisher(JointState, topics.GROUND_TRUTH, qos)
        self._pub_clock = self.create_publisher(Clock, topics.CLOCK, qos)
        # Serialized once, stamp and values patched in: 6 us a ground truth against 31 for
        # a JointState built and serialized, all of it GIL held beside the bus thread.
        labels = topics.GROUND_TRUTH_LABELS
        self._truth_bytes = messages.MessageTemplate(
            lambda stamp, v: messages.labelled(stamp, labels, v), len(labels), 765432.0)
        self._clock_bytes = messages.MessageTemplate(lambda stamp, _v: Clock(clock=stamp), 0,
                                                     0.0)
        self._read_rates()
        self.add_on_set_parameters_callback(self._validate)
        self.add_post_set_parameters_callback(self._apply)
        self._stop = threading.Event()
        self._thread = None
        self.realtime_status = 'not applied'
        self._truth = Mailbox(MAILBOX_CAPACITY)
        self._publisher = PublisherThread(self, self._truth, self._publish_period,
                                          'tsic-plant-publisher')
        self.executor_priority = None
        """SCHED_FIFO priority for the thread that spins this node, in real time (see
        EXECUTOR_BELOW; `tsic-plant` applies it to its main thread), else None."""
        if serve_thread:
            # Real time: no use_sim_time (lockstep has no deadline, and a SCHED_FIFO
            # thread there would only change who waits for whom).
            rt = (self.get_parameter('realtime').value
                  and not self.get_parameter('use_sim_time').value)
            priority = self.get_parameter('priority').value
            if rt:
                self._publisher.start(publisher_priority(priority))
                self.executor_priority = max(1, priority - EXECUTOR_BELOW)
            self._thread = threading.Thread(target=self._serve, args=(rt and priority,),
                                            name='tsic-plant', daemon=True)
            self._thread.start()
        self.get_logger().info(f'plant on CAN {self._transport.name} node {joint.can.node_id}, '
                               f'{rate:g} Hz lockstep')

    def _build(self, overrides=None):
        """:class:`~tsic_ros.runtime.sections.JointParameters` of this node's sections.

        :raises ConfigError: naming the parameter.
        """
        joint = sections.joint_parameters({
            name: ros_params.read_section(self, name, self._names[name], overrides)
            for name in SECTIONS})
        ros_params.check_interface(joint.can.interface)
        return joint

    def _build_inject(self, overrides=None):
        """:class:`~tsic_ros.hal.virtual_drive.InjectConfig` of the `inject.*` parameters.

        :raises ConfigError: naming the parameter.
        """
        values = ros_params.read_section(self, INJECT, self._inject_names, overrides)
        return build_dataclass(InjectConfig, values, INJECT)

    def _validate(self, parameters):
        overrides = {p.name: p.value for p in parameters}
        try:
            self._build(overrides)
            self._build_inject(overrides)
            fixed = [n for n in overrides if n.startswith(('plant.', 'can.'))]
            if fixed:
                raise ConfigError(f'{fixed[0]} is fixed once the plant runs (restart the node)')
        except ConfigError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _apply(self, parameters):
        # The actuator reads its scenario at the start of each period: a swap is atomic.
        joint = self._build()
        self.actuator.scenario = joint.scenario
        self.drive.config = joint.drive
        # Read by the drive once per period, at the SYNC: a swap is atomic too.
        inject = self._build_inject()
        if inject != self.drive.inject:
            self.get_logger().warning(f'fault injection: {_describe(inject)}')
        self.drive.inject = inject
        self._read_rates()

    def _serve(self, priority):
        if priority:
            self.realtime_status = realtime.apply(priority)
            self.get_logger().info(f'real time: bus thread {self.realtime_status}')
        try:
            while not self._stop.is_set():
                self.drive.serve_one(0.1)
        except TsicError as exc:
            if not self._stop.is_set():
                self.get_logger().error(f'plant stopped: {exc}')

    def _read_rates(self):
        get = self.get_parameter
        self._publish_every = get('publish_every').value
        self._clock_every = get('clock_every').value if get('publish_clock').value else 0

    def serve_pending(self):
        """Answer every frame already on the bus, in the caller's thread (see
        `serve_thread`); nothing once the plant is closed: the drive is silent then."""
        if self._stop.is_set():
            return
        try:
            self.drive.serve_pending()
        except TsicError:
            if not self._stop.is_set():  # closed under our feet: silent, as intended
                raise

    def _on_period(self, act):
        """After each period's replies: its ground truth and clock, published or handed
        to the publisher thread (in real time)."""
        periods = self.drive.periods
        clock = bool(self._clock_every) and periods % self._clock_every == 0
        truth = None
        if periods % self._publish_every == 0:
            truth = (act.theta_m_rad, act.theta_l_rad, act.omega_l_rad_s, act.tau_ext_nm,
                     act.tau_contact_nm, act.tau_s_nm)
        if not clock and truth is None:
            return
        item = (act.t_s, clock, truth)
        if self._publisher.running:
            self._truth.put(item)  # full: dropped and counted, never waited for
        else:
            self._publish_period(item)

    def _publish_period(self, item):
        t_s, clock, truth = item
        sec, nanosec = messages.stamp_parts(t_s)
        if clock:
            self._pub_clock.publish(self._clock_bytes.render(sec, nanosec, ()))
        if truth is not None:
            self._pub_truth.publish(self._truth_bytes.render(sec, nanosec, truth))

    def close(self):
        """Stop answering SYNC and close the bus (idempotent): the drive goes silent."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        self._publisher.stop(2.0)
        if self._truth.dropped:
            self.get_logger().warn(f'ground truth: {self._truth.dropped} periods dropped '
                                   'by a full mailbox (the publisher thread fell behind)')
        self._transport.close()

    def destroy_node(self):
        self.close()
        return super().destroy_node()


def _describe(inject):
    """One line for the log: the mode and the fields it uses."""
    used = {'encoder_slip': ('slip_counts',), 'emcy': ('emcy_code',),
            'garbage': ('garbage_per_period', 'seed')}.get(inject.mode, ())
    return ' '.join([inject.mode, *(f'{name}={getattr(inject, name)}' for name in used)])


def main(args=None):
    """Entry point of `tsic-plant` / `ros2 run tsic_ros plant`; returns the exit code."""
    return run_cli('plant', _spin, args)


def _spin(args):
    ros_params.init(args)
    node = None
    try:
        with ros_params.starting_node():
            node = PlantNode()
        if node.executor_priority is not None:
            status = realtime.fifo(node.executor_priority)
            node.get_logger().info(f'real time: executor {status}')
            # What start-up made lives for good: out of the collector's sight, so that a
            # full collection (36-76 ms measured in each node) holds the GIL no longer.
            gc.collect()
            gc.freeze()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
