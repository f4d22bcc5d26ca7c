"""`plant`: the virtual actuator behind the CAN contract, in lockstep with SYNC (SPEC §5).

It publishes the simulated clock on /clock (one tick per SYNC, so the nodes that run with
use_sim_time see simulated time however fast the host is) and the ground truth on
/tsic/plant/ground_truth, which the controller never reads.

With `realtime` (tsic-rig's timer mode), without use_sim_time, it answers as hardware
does (issue 11 item 6): nothing on its reply path waits for ROS or for the GIL of a busy
thread. The drive and its actuator run in a process of their own
(:class:`~tsic_ros.runtime.drive_process.DriveProcess`, SCHED_FIFO at `priority`, below
the controller's loop), which hands each period's ground truth and clock to this node
through a pipe; a thread of the node publishes them. Otherwise the drive answers from a
thread of the node and publishes there, as in lockstep: nothing there has a deadline, and
a hand-off could only drop the ground truth a bag must keep.

Faults are injected through the `inject.*` parameters (hal.virtual_drive.InjectConfig),
live: `ros2 param set /plant inject.mode emcy` makes the drive send an EMCY and fault.
"""

import sys
import threading

from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from tsic_ros import topics
from tsic_ros.console import run_cli
from tsic_ros.exceptions import ConfigError, TsicError
from tsic_ros.hal.virtual_drive import InjectConfig, VirtualDrive
from tsic_ros.nodes import late_log, messages, ros_params
from tsic_ros.runtime import sections
from tsic_ros.runtime.control_loop import LoopConfig
from tsic_ros.runtime.drive_process import DriveProcess, DriveSetup, due_period
from tsic_ros.validation import build_dataclass, ranges_of

# This node's parameter sections (built by runtime.sections); `can` and `plant` are fixed
# once it runs.
SECTIONS = ('can', 'plant', 'scenario', 'drive')
# The plant's own section, not one of the joint's (runtime.sections): changeable live.
INJECT = 'inject'
# The reply path's SCHED_FIFO priority: below the controller's loop (80 by default), which
# is the bus master, above the controller's publisher thread.
PRIORITY = 70
# The relay thread's wait for the drive process's records, s (how soon it sees a stop).
RELAY_WAIT_S = 0.1
# The relay takes the drive process's records in batches this far apart (s): a reader
# waiting on the pipe is woken by every record, a thousand times a second. Measured in the
# rig at 1 kHz: the plant node's CPU 126 -> 86 ms/s; the drive process's unchanged.
RELAY_BATCH_S = 0.005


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
            'realtime', False, 'without use_sim_time: the drive answers the bus from a '
            'process of its own at SCHED_FIFO `priority` (where the OS allows it)',
            read_only=True))
        priority_range = ranges_of(LoopConfig)['priority']
        self.declare_parameter('priority', PRIORITY, ros_params.descriptor(
            'priority', PRIORITY, "SCHED_FIFO priority of the drive process (below the "
            "controller's loop.priority)", *priority_range, read_only=True))
        self._names = {
            name: ros_params.declare_dataclass(self, name, sections.SECTIONS[name]())
            for name in SECTIONS}
        self._inject_names = ros_params.declare_dataclass(self, INJECT, InjectConfig())
        joint = self._build()
        inject = self._build_inject()
        rate = self.get_parameter('rate_hz').value
        self._read_rates()
        # Real time: no use_sim_time (lockstep has no deadline, and a SCHED_FIFO process
        # there would only change who waits for whom).
        own_process = (serve_thread and self.get_parameter('realtime').value
                       and not self.get_parameter('use_sim_time').value)
        self._process = self._transport = self.actuator = self.drive = None
        self.realtime_status = 'not applied'
        """What the drive's process got of real time (`not applied` without one)."""
        if own_process:
            self._process = DriveProcess(DriveSetup(
                joint, inject, rate, self.get_parameter('priority').value,
                self._publish_every, self._clock_every))
            self._inject = inject
            bus = self._process.transport_name
            self.realtime_status = self._process.realtime_status
        else:
            self._transport = joint.can.open()
            self.drive = VirtualDrive.for_joint(self._transport, joint, 1.0 / rate,
                                                self._on_period, inject)
            self.actuator = self.drive.actuator
            bus = self._transport.name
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
        self.add_on_set_parameters_callback(self._validate)
        self.add_post_set_parameters_callback(self._apply)
        self._stop = threading.Event()
        self._thread = None
        if serve_thread:
            target, name = ((self._relay, 'tsic-plant-relay') if own_process
                            else (self._serve, 'tsic-plant'))
            self._thread = threading.Thread(target=target, name=name, daemon=True)
            self._thread.start()
        where = f', drive process {self.realtime_status}' if own_process else ''
        self.get_logger().info(f'plant on CAN {bus} node {joint.can.node_id}, '
                               f'{rate:g} Hz lockstep{where}')

    @property
    def drive_process(self):
        """The :class:`~tsic_ros.runtime.drive_process.DriveProcess` the drive runs in
        (`realtime`), else None (the drive is :attr:`drive`, in this process)."""
        return self._process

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
        joint = self._build()
        inject = self._build_inject()
        self._read_rates()
        if self._process is not None:
            if inject != self._inject:
                self.get_logger().warning(f'fault injection: {_describe(inject)}')
            self._inject = inject
            self._process.update(scenario=joint.scenario, drive=joint.drive, inject=inject,
                                 publish_every=self._publish_every,
                                 clock_every=self._clock_every)
            return
        # The actuator reads its scenario at the start of each period: a swap is atomic.
        self.actuator.scenario = joint.scenario
        self.drive.config = joint.drive
        # Read by the drive once per period, at the SYNC: a swap is atomic too.
        if inject != self.drive.inject:
            self.get_logger().warning(f'fault injection: {_describe(inject)}')
        self.drive.inject = inject

    def _relay(self):
        """Publish what the drive process hands over, until it ends or the node closes."""
        process = self._process
        try:
            while True:  # until the end of what the process wrote, also once stopping
                periods = process.read(RELAY_WAIT_S)
                if periods is None:  # the end: the node stopped it, or it died
                    if not self._stop.is_set():
                        self.get_logger().error('plant stopped: the drive process ended')
                    return
                for period in periods:
                    self._publish_period(period)
                self._stop.wait(RELAY_BATCH_S)
        except Exception as exc:  # noqa: BLE001 - rclpy raises its RCLError
            if self.context.ok() and not self._stop.is_set():
                self.get_logger().error(f'plant: publishing failed: {exc!r}')

    def _serve(self):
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
        """After each period's replies (in the node's thread): its ground truth and
        clock, published."""
        period = due_period(act, self.drive.periods, self._publish_every, self._clock_every)
        if period is not None:
            self._publish_period(period)

    def _publish_period(self, period):
        """Publish a :class:`~tsic_ros.runtime.drive_process.Period`: the clock, the
        ground truth, as due."""
        truth = period.truth
        sec, nanosec = messages.stamp_parts(period.t_s)
        if period.clock:
            self._pub_clock.publish(self._clock_bytes.render(sec, nanosec, ()))
        if truth is not None:
            self._pub_truth.publish(self._truth_bytes.render(sec, nanosec, truth))

    def close(self):
        """Stop answering SYNC and close the bus (idempotent): the drive goes silent."""
        self._stop.set()
        if self._process is not None:
            # Stopped first: the relay publishes what it wrote until then, reads the end
            # and returns; its pipe is given back after that.
            self._process.stop()
        if self._thread is not None:
            self._thread.join(2.0)
        if self._process is not None:
            self._process.close()
            counters = self._process.counters
            late = counters.get('late_syncs', 0)
            if late:
                late_log.log(self, 'info', f"drive process: {late} of "
                             f"{counters.get('periods', 0)} SYNCs run unanswered: it had "
                             'fallen behind the bus (another frame came after them)')
            dropped = counters.get('dropped', 0)
            if dropped:
                late_log.log(self, 'warning', f'ground truth: {dropped} periods dropped by '
                             'a full pipe (the relay thread fell behind)')
        if self._transport is not None:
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
    ros_params.spin_node(PlantNode, args)
    return 0


if __name__ == '__main__':
    sys.exit(main())
