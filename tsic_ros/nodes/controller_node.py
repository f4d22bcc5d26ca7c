"""`controller`: the lifecycle node that closes the joint's loop over CAN (SPEC §6).

configure = validate the parameters and open the CAN bus; activate = start the loop
thread (the drive is enabled by the first torque command); deactivate = stop it, zero
torque, drive disabled; cleanup = close the bus. `autostart` does configure + activate.

In `timer` mode the loop never waits on ROS: its samples go through a mailbox to a
publisher thread (:class:`~tsic_ros.nodes.sample_publisher.SamplePublisher`, threaded); in
`free_run` (lockstep, no deadlines) the loop publishes them itself, so that none is lost.
The `publish.*` parameters set each topic's rate and may change while active.

What arrives on `~/joint_trajectory` and `~/setpoint` is held to the `limits.*`
(control/limits.py): outside the position limits it is rejected or clipped, beyond the
velocity or acceleration limits rejected, each rejection counted (`rejected_inputs`) and
logged with the limit's name; a setpoint step beyond `limits.setpoint_step_max_rad` is
judged in the loop, from the command in force (a rejection there is `rejected_commands`).
The `limits.hard_*` are fixed at configure: the soft limits and `control.tau_m_max_nm`
cannot be raised beyond them while configured.
"""

import sys

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.msg import SetParametersResult
from rclpy.lifecycle import Node, TransitionCallbackReturn
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from tsic_ros import topics
from tsic_ros.console import one_line, run_cli
from tsic_ros.control.command import joint_points, joint_setpoint, trajectory_from_points
from tsic_ros.control.joint_controller import STRUCTURAL, JointController
from tsic_ros.exceptions import ConfigError, TsicError
from tsic_ros.nodes import messages, ros_params
from tsic_ros.nodes.sample_publisher import SamplePublisher, publisher_priority
from tsic_ros.runtime import realtime, sections
from tsic_ros.runtime.control_loop import ControlLoop, Follow, Hold, ResetFault, Retune

# This node's parameter sections (runtime.sections builds them; `control.ts_s` is not a
# parameter: it is the loop's period).
SECTIONS = ('can', 'encoder', 'loop', 'control', 'publish', 'collision', 'limits')
# How long `~/reset_fault` waits for the loop's answer (it comes within a cycle), s.
RESET_TIMEOUT_S = 2.0
# Sections that shape what configure opened: changed only while inactive.
FIXED_WHILE_ACTIVE = ('loop.', 'can.', 'encoder.')
# What the limits may be raised to: fixed from configure to cleanup.
FIXED_WHILE_CONFIGURED = ('limits.hard_',)
# Clipped inputs are logged at most this often (a setpoint stream clips at its rate), s.
CLIP_LOG_PERIOD_S = 1.0


class ControllerNode(Node):
    """Lifecycle node `controller`; parameters in config/controller.yaml.

    :param drive_peer: the drive end of an in-process bus, called after each frame the
        loop sends (`PlantNode.serve_pending`); None for a drive elsewhere.
    """

    def __init__(self, drive_peer=None, **kwargs):
        super().__init__('controller', **kwargs)
        self._drive_peer = drive_peer
        self.declare_parameter('autostart', False, ros_params.descriptor(
            'autostart', False, 'configure and activate on start-up'))
        self.declare_parameter('joint_name', 'tsic_joint', ros_params.descriptor(
            'joint_name', '', 'the joint this node drives (trajectories must name it)'))
        self._names = {
            name: ros_params.declare_dataclass(self, name, sections.SECTIONS[name](),
                                               skip=('ts_s',))
            for name in SECTIONS}
        # Bad start-up parameters (an unknown interface, a value its section rejects) are
        # a ConfigError now, not a failed configure later.
        self._latest = self._build()
        """The parameters as they are now (the inputs' limits, /diagnostics)."""
        # What the transitions own: configure opens the bus, the link and the sample
        # publishers, activate the loop; _release() gives all of them back.
        self._transport = None
        self._link = None
        self._samples = None
        self._loop = None
        self._joint = None
        # Why the last configure failed; /diagnostics says ERROR until one succeeds.
        self._configure_error = None
        self.rejected_inputs = 0
        self.clipped_inputs = 0
        self.executor_realtime = 'not applied'
        """What the thread spinning this node got of real time while a real-time loop
        runs (SCHED_FIFO below the loop, heap frozen), else `not applied` or
        `time-shared`."""
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        self._pub_diag = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, 10)
        self.create_subscription(JointTrajectory, topics.TRAJECTORY, self._on_trajectory, 10)
        self.create_subscription(JointState, topics.SETPOINT, self._on_setpoint, 10)
        self.create_timer(1.0, self._publish_diagnostics)
        self.create_service(Trigger, topics.RESET_FAULT, self._on_reset_fault)
        if self.get_parameter('autostart').value:
            self.trigger_configure()
            if self._transport is not None:
                self.trigger_activate()

    @property
    def loop(self):
        """The running :class:`~tsic_ros.runtime.control_loop.ControlLoop` (None before
        the first activation; kept after deactivation for its statistics)."""
        return self._loop

    @property
    def sample_publisher(self):
        """The :class:`~tsic_ros.nodes.sample_publisher.SamplePublisher` of the loop's
        samples (None while unconfigured)."""
        return self._samples

    @property
    def joint_name(self):
        return self.get_parameter('joint_name').value

    # -- parameters --------------------------------------------------------------------

    def _build(self, overrides=None):
        """The node's :class:`~tsic_ros.runtime.sections.JointParameters`, from its
        parameters with `overrides` ({full name: value}) applied.

        :raises ConfigError: naming the parameter.
        """
        joint = sections.joint_parameters({
            name: ros_params.read_section(self, name, self._names[name], overrides)
            for name in SECTIONS})
        ros_params.check_interface(joint.can.interface)
        return joint

    def _validate_parameters(self, parameters):
        overrides = {p.name: p.value for p in parameters}
        try:
            self._build(overrides)
            if self._loop is not None and self._loop.running:
                fixed = [n for n in overrides if n.startswith(FIXED_WHILE_ACTIVE)
                         or n.removeprefix('control.') in STRUCTURAL]
                if fixed:
                    raise ConfigError(f'{fixed[0]} cannot change while active; deactivate, '
                                      'change it, then activate')
            if self._transport is not None:
                fixed = [n for n in overrides if n.startswith(FIXED_WHILE_CONFIGURED)]
                if fixed:
                    raise ConfigError(f'{fixed[0]} is fixed at configure; clean up, change '
                                      'it, then configure')
        except ConfigError as exc:
            self.get_logger().warn(f'parameter change rejected: {exc}')
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, parameters):
        joint = self._latest = self._build()
        if self._samples is not None:
            self._samples.config = joint.publish  # read once per sample: live
        if all(p.name.startswith('publish.') for p in parameters):
            return
        if self._loop is not None and self._loop.running:
            self._joint = joint
            self._loop.submit(Retune(joint.control, joint.collision, joint.limits))

    # -- lifecycle ---------------------------------------------------------------------

    def on_configure(self, state):
        """Validate the parameters, open the bus and create the sample publishers.

        FAILURE: a parameter is invalid or the bus cannot be opened: logged on one line,
        /diagnostics ERROR with the reason until a configure succeeds; the node stays
        unconfigured (a manager, or `autostart`'s user, may fix the bus and configure
        again) and holds nothing.
        """
        try:
            joint = self._joint = self._build()
            self._transport = joint.can.open()
            self._link = joint.drive_link(self._transport, on_sent=self._drive_peer)
            self._samples = SamplePublisher(self, self.joint_name, joint.control.n,
                                            joint.publish)
        except TsicError as exc:
            self._configure_error = one_line(exc)
            self.get_logger().error(f'configure failed: {self._configure_error}')
            self._release()
            self._publish_diagnostics()
            return TransitionCallbackReturn.FAILURE
        self._configure_error = None
        self.get_logger().info(
            f'configured: CAN {self._transport.name} node {self._link.node_id}, '
            f'{joint.loop.mode} at {joint.loop.rate_hz:g} Hz')
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state):
        """Start the loop thread at the ROS clock's present time (the drive is enabled by
        its first torque command), and in `timer` mode the sample publisher's thread.
        Never FAILURE: configure checked everything."""
        joint = self._joint
        encoder_m, encoder_l = joint.encoder.encoders()
        self._link.reset_fault()
        samples = self._samples
        samples.joint_name = self.joint_name
        samples.ratio = joint.control.n
        samples.config = self._build().publish
        t0 = self.get_clock().now().nanoseconds * 1e-9
        samples.set_timebase(t0, joint.loop.period_s)
        if joint.loop.mode == 'timer':
            # Real-time below the loop when the loop is: a time-shared thread preempted
            # while it holds the GIL would hold up the loop (see sample_publisher).
            samples.start(publisher_priority(joint.loop.priority) if joint.loop.realtime
                          else None)
            if joint.loop.realtime:
                # The thread that activates the node spins it (tsic-controller: autostart
                # or the lifecycle service): the same holds for it (realtime.executor).
                self.executor_realtime = realtime.executor(
                    max(1, joint.loop.priority - realtime.EXECUTOR_BELOW))
        controller = JointController(joint.control, joint.collision)
        self._loop = ControlLoop(self._link, controller, encoder_m, encoder_l, joint.loop,
                                 self._samples.publish, t0, self._log,
                                 limits=self._latest.limits)
        self._loop.start()
        self.get_logger().info('activated: control loop running')
        return super().on_activate(state)

    def on_deactivate(self, state):
        """Stop the loop: zero torque, drive disabled. Never FAILURE."""
        self._stop_loop()
        if self.executor_realtime != 'not applied':
            self.executor_realtime = realtime.time_shared()
        self.get_logger().info('deactivated: zero torque, drive disabled')
        return super().on_deactivate(state)

    def on_cleanup(self, state):
        """Close the bus and the sample publishers. Never FAILURE."""
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state):
        """As cleanup, from any state. Never FAILURE."""
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state):
        """A transition raised: give everything back, to unconfigured."""
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def destroy_node(self):
        """Stop the loop and close the bus before the node's entities go; then let go of
        the lifecycle state machine, which would keep the node alive."""
        self._release()
        destroyed = super().destroy_node()
        # rclpy (7.1.6) leaves its lifecycle state machine to the garbage collector, and the
        # machine holds the rcl node: the node, and with it the DDS participant and its
        # threads, outlived destroy_node() and the shutdown, and went at exit in the C++
        # static destructors while those threads ran ('malloc_consolidate(): unaligned
        # fastbin chunk detected', SIGABRT, in about 1 of 15 tsic-rig runs).
        self._state_machine = None
        return destroyed

    def _stop_loop(self):
        if self._loop is not None:
            self._loop.stop()
        if self._samples is not None:
            self._samples.stop()  # after the loop: what it put last is published

    def _release(self):
        """The one release of cleanup, shutdown, error and destroy (idempotent)."""
        if self._transport is not None:  # the loop's last word goes out on this bus
            self._stop_loop()
        if self._samples is not None:
            self._samples.destroy()
            self._samples = None
        if self._transport is not None:
            self._transport.close()
            self._transport = None
        self._link = None

    def _log(self, level, text):
        # One call per severity: rclpy ties a call site to the severity of its first call
        # and raises ValueError on another (in the loop's thread, where it would fault it).
        logger = self.get_logger()
        if level == 'error':
            logger.error(text)
        elif level == 'warn':
            logger.warning(text)
        else:
            logger.info(text)

    # -- inputs ------------------------------------------------------------------------

    def _reject(self, what, reason):
        self.rejected_inputs += 1
        self.get_logger().warn(f'{what} rejected: {reason}')

    def _clipped(self, what, count):
        self.clipped_inputs += count
        limits = self._latest.limits
        self.get_logger().warn(
            f'{what}: {count} position(s) clipped to [{limits.position_min_rad:g}, '
            f'{limits.position_max_rad:g}] rad (limits.on_violation clip; '
            f'{self.clipped_inputs} so far)', throttle_duration_sec=CLIP_LOG_PERIOD_S)

    def _on_trajectory(self, msg):
        limits = self._latest.limits
        try:
            points = joint_points(msg.joint_names, self.joint_name, [
                (messages.stamp_s(p.time_from_start), p.positions, p.velocities,
                 p.accelerations) for p in msg.points])
            points, clipped = limits.trajectory_points(points)
        except ValueError as exc:
            return self._reject('trajectory', str(exc))
        if self._loop is None or not self._loop.running:
            return self._reject('trajectory', 'the controller is not active')
        if clipped:
            self._clipped('trajectory', clipped)
        stamp = messages.stamp_s(msg.header.stamp)

        def build(t_now, current):
            # How it leaves the command in force is known only now, in the loop.
            limits.check_start(current, points)
            return trajectory_from_points(max(stamp, t_now), current, *points)

        self._loop.submit(Follow(build))

    def _on_setpoint(self, msg):
        try:
            position, velocity = joint_setpoint(msg.name, self.joint_name, msg.position,
                                                msg.velocity)
            position, velocity, clipped = self._latest.limits.setpoint(position, velocity)
        except ValueError as exc:
            return self._reject('setpoint', str(exc))
        if self._loop is None or not self._loop.running:
            return self._reject('setpoint', 'the controller is not active')
        if clipped:
            self._clipped('setpoint', 1)
        self._loop.submit(Hold(position, velocity))

    def _on_reset_fault(self, request, response):
        """`~/reset_fault`: the loop leaves its fault unless the cause persists (then the
        message says which); the joint then holds where it is."""
        loop = self._loop
        if loop is None or not loop.running:
            response.success = False
            response.message = 'not active (activate first)'
            return response
        ask = ResetFault()
        loop.submit(ask)
        if ask.done.wait(RESET_TIMEOUT_S):
            response.success, response.message = ask.ok, ask.reason
        else:
            response.success = False
            response.message = f'the control loop did not answer within {RESET_TIMEOUT_S} s'
        self.get_logger().info(f'reset_fault: {response.message}')
        return response

    # -- outputs -----------------------------------------------------------------------

    def _publish_diagnostics(self):
        loop = self._loop
        values = {'lifecycle': 'active' if loop is not None and loop.running else 'inactive',
                  'rejected_inputs': self.rejected_inputs,
                  'clipped_inputs': self.clipped_inputs}
        # The torque limit in force: the loop's, once there is one.
        control = loop.controller.params if loop is not None else self._latest.control
        values.update(self._latest.limits.summary(control.tau_m_max_nm))
        level, message = DiagnosticStatus.OK, 'ok'
        if loop is not None:
            values['setpoint_joins'] = loop.setpoint_joins
            cfg = loop.config
            values.update(mode=cfg.mode, rate_hz=cfg.rate_hz, realtime=loop.realtime_status,
                          executor_realtime=self.executor_realtime, booting=loop.booting)
            values.update(loop.stats.summary(cfg.period_s))
            reflex = loop.controller.collision
            values.update(collisions=reflex.count, collision_reflex=(
                f'{reflex.params.reaction} holding since |tau_hat| {reflex.peak_nm:.3g} N·m'
                if loop.controller.reflex_hold_rad is not None else 'watching'))
            values.update(loop.link.diagnostics())
            if self._samples is not None:
                values.update(self._samples.diagnostics())
            if loop.faulted:
                level, message = DiagnosticStatus.ERROR, loop.fault_reason
            elif not loop.running:
                level, message = DiagnosticStatus.WARN, 'loop stopped'
            elif loop.booting:
                level, message = DiagnosticStatus.WARN, 'waiting for the drive to come up'
        else:
            level, message = DiagnosticStatus.WARN, 'not active'
        if self._configure_error is not None:  # unconfigured since: that is the news
            level, message = DiagnosticStatus.ERROR, f'configure failed: {self._configure_error}'
        self._pub_diag.publish(messages.diagnostics(
            self.get_clock().now().to_msg(), f'tsic_ros: {self.get_name()}', self.joint_name,
            level, message, values))


def main(args=None):
    """Entry point of `tsic-controller` / `ros2 run tsic_ros controller`; the exit code."""
    return run_cli('controller', _spin, args)


def _spin(args):
    ros_params.spin_node(ControllerNode, args)
    return 0


if __name__ == '__main__':
    sys.exit(main())
