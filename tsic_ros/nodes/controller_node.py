"""`controller`: the lifecycle node that closes the joint's loop over CAN (SPEC §6).

configure = validate the parameters and open the CAN bus; activate = start the loop
thread (the drive is enabled by the first torque command); deactivate = stop it, zero
torque, drive disabled; cleanup = close the bus. `autostart` does configure + activate.
"""

import math
import sys

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.executors import ExternalShutdownException
from rclpy.lifecycle import Node, TransitionCallbackReturn
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from tsic_ros.control.command import trajectory_from_points
from tsic_ros.control.joint_controller import STRUCTURAL, JointController
from tsic_ros.control.params import ControllerParams
from tsic_ros.exceptions import ConfigError, TsicError
from tsic_ros.hal.drive import DriveLink
from tsic_ros.hal.encoder import Encoder
from tsic_ros.hal.transport import CanTransport
from tsic_ros import topics
from tsic_ros.nodes import messages, ros_params
from tsic_ros.runtime.control_loop import ControlLoop, LoopConfig
from tsic_ros.validation import build_dataclass

CAN_DEFAULTS = {'interface': 'virtual', 'channel': 'tsic0', 'node_id': 1, 'bitrate': 0}
ENCODER_DEFAULTS = {'counts_per_rev_m': 65536, 'counts_per_rev_l': 1048576}
CONTROL_RANGES = {'a_per_nm': (0.0, 1000.0), 'tau_m_max_nm': (0.0, 100.0),
                  'zeta_tau': (0.0, 10.0), 'kp': (0.0, 1e6), 'kd': (0.0, 1e4)}
LOOP_RANGES = {'rate_hz': (1.0, 20000.0), 'reply_timeout_s': (0.0, 10.0),
               'max_missed_cycles': (1, 10000), 'publish_every': (1, 100000),
               'priority': (1, 99), 'cpu': (-1, 1023)}


class ControllerNode(Node):
    """Lifecycle node `controller`; parameters in config/controller.yaml."""

    def __init__(self, **kwargs):
        super().__init__('controller', **kwargs)
        self.declare_parameter('autostart', False, ros_params.descriptor(
            'autostart', False, 'configure and activate on start-up'))
        self.declare_parameter('joint_name', 'tsic_joint', ros_params.descriptor(
            'joint_name', '', 'the joint this node drives (trajectories must name it)'))
        for key, value in CAN_DEFAULTS.items():
            self.declare_parameter(f'can.{key}', value, ros_params.descriptor(
                key, value, f'CAN {key} (python-can)'))
        for key, value in ENCODER_DEFAULTS.items():
            self.declare_parameter(f'encoder.{key}', value, ros_params.descriptor(
                key, value, 'encoder counts per revolution', 16, 2 ** 31 - 1))
        self._loop_names = ros_params.declare_dataclass(self, 'loop', LoopConfig(),
                                                        LOOP_RANGES)
        self._control_names = ros_params.declare_dataclass(
            self, 'control', ControllerParams(), CONTROL_RANGES, skip=('ts_s',))
        self._loop = None
        self._transport = None
        self._params = None
        self._loop_config = None
        self.rejected_inputs = 0
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self._pub_joint = self.create_publisher(JointState, '/joint_states', qos)
        self._pub_sensor = self.create_publisher(WrenchStamped, '/tsic/torque_sensor', qos)
        self._pub_ext = self.create_publisher(WrenchStamped, '/tsic/external_torque', qos)
        self._pub_state = self.create_publisher(JointState, '/tsic/controller_state', qos)
        self._pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.create_subscription(JointTrajectory, '~/joint_trajectory', self._on_trajectory, 10)
        self.create_subscription(JointState, '~/setpoint', self._on_setpoint, 10)
        self.create_timer(1.0, self._publish_diagnostics)
        if self.get_parameter('autostart').value:
            self.trigger_configure()
            if self._transport is not None:
                self.trigger_activate()

    # -- parameters --------------------------------------------------------------------

    def _build(self, overrides=None):
        """(ControllerParams, LoopConfig) from the parameters, with `overrides` applied.

        :raises ConfigError: naming the parameter.
        """
        loop = build_dataclass(LoopConfig, ros_params.read_section(
            self, 'loop', self._loop_names, overrides), 'loop')
        control = ros_params.read_section(self, 'control', self._control_names, overrides)
        control['ts_s'] = loop.period_s
        params = build_dataclass(ControllerParams, control, 'control')
        for key in ENCODER_DEFAULTS:
            value = (overrides or {}).get(f'encoder.{key}',
                                          self.get_parameter(f'encoder.{key}').value)
            if value < 16:
                raise ConfigError(f'encoder.{key} must be >= 16, got {value}')
        return params, loop

    def _validate_parameters(self, parameters):
        overrides = {p.name: p.value for p in parameters}
        try:
            params, loop = self._build(overrides)
            if self._loop is not None and self._loop.running:
                fixed = [n for n in overrides
                         if n.startswith(('loop.', 'can.', 'encoder.'))
                         or n.removeprefix('control.') in STRUCTURAL
                         or n == 'loop.rate_hz']
                if fixed:
                    raise ConfigError(f'{fixed[0]} cannot change while active; deactivate, '
                                      'change it, then activate')
        except ConfigError as exc:
            self.get_logger().warn(f'parameter change rejected: {exc}')
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, parameters):
        if self._loop is not None and self._loop.running:
            params, _ = self._build()
            self._params = params
            self._loop.retune(params)

    # -- lifecycle ---------------------------------------------------------------------

    def on_configure(self, state):
        try:
            self._params, self._loop_config = self._build()
            can = {key: self.get_parameter(f'can.{key}').value for key in CAN_DEFAULTS}
            kwargs = {'bitrate': can['bitrate']} if can['bitrate'] else {}
            self._transport = CanTransport(can['interface'], can['channel'], **kwargs)
            self._link = DriveLink(self._transport, int(can['node_id']),
                                   max_missed_cycles=self._loop_config.max_missed_cycles,
                                   expect_sensor=self._loop_config.expect_sensor)
        except TsicError as exc:
            self.get_logger().error(f'configure failed: {exc}')
            self._close()
            return TransitionCallbackReturn.FAILURE
        self.get_logger().info(
            f'configured: CAN {self._transport.name} node {self._link.node_id}, '
            f'{self._loop_config.mode} at {self._loop_config.rate_hz:g} Hz')
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state):
        enc_m = Encoder(int(self.get_parameter('encoder.counts_per_rev_m').value))
        enc_l = Encoder(int(self.get_parameter('encoder.counts_per_rev_l').value))
        self._link.reset_fault()
        t0 = self.get_clock().now().nanoseconds * 1e-9
        self._joint = self.get_parameter('joint_name').value
        self._ratio = self._params.n
        self._loop = ControlLoop(self._link, JointController(self._params), enc_m, enc_l,
                                 self._loop_config, self._publish_sample, t0, self._log)
        self._loop.start()
        self.get_logger().info('activated: control loop running')
        return super().on_activate(state)

    def on_deactivate(self, state):
        self._stop_loop()
        self.get_logger().info('deactivated: zero torque, drive disabled')
        return super().on_deactivate(state)

    def on_cleanup(self, state):
        self._stop_loop()
        self._close()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state):
        self._stop_loop()
        self._close()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state):
        self._stop_loop()
        self._close()
        return TransitionCallbackReturn.SUCCESS

    def _stop_loop(self):
        if self._loop is not None:
            self._loop.stop()

    def _close(self):
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    def _log(self, level, text):
        getattr(self.get_logger(), level)(text)

    # -- inputs ------------------------------------------------------------------------

    def _reject(self, what, reason):
        self.rejected_inputs += 1
        self.get_logger().warn(f'{what} rejected: {reason}')

    def _on_trajectory(self, msg):
        joint = self.get_parameter('joint_name').value
        if joint not in msg.joint_names:
            return self._reject('trajectory', f'joint names {list(msg.joint_names)} do not '
                                f'include {joint!r}')
        j = list(msg.joint_names).index(joint)
        if not msg.points:
            return self._reject('trajectory', 'it has no points')
        times, pos, vel, acc = [], [], [], []
        try:
            for i, point in enumerate(msg.points):
                times.append(messages.stamp_s(point.time_from_start))
                pos.append(_finite(point.positions, j, f'point {i} position'))
                vel.append(_finite(point.velocities, j, f'point {i} velocity', 0.0))
                acc.append(_finite(point.accelerations, j, f'point {i} acceleration', 0.0))
            for a, b in zip(times, times[1:]):
                if not b > a:
                    raise ValueError(f'time_from_start must increase strictly ({a} then {b})')
        except ValueError as exc:
            return self._reject('trajectory', str(exc))
        if self._loop is None or not self._loop.running:
            return self._reject('trajectory', 'the controller is not active')
        stamp = messages.stamp_s(msg.header.stamp)

        def build(t_now, current):
            return trajectory_from_points(max(stamp, t_now), current, times, pos, vel, acc)

        self._loop.submit(('trajectory', build))

    def _on_setpoint(self, msg):
        joint = self.get_parameter('joint_name').value
        if joint not in msg.name:
            return self._reject('setpoint', f'names {list(msg.name)} do not include {joint!r}')
        j = list(msg.name).index(joint)
        try:
            position = _finite(msg.position, j, 'position')
            velocity = _finite(msg.velocity, j, 'velocity', 0.0)
        except ValueError as exc:
            return self._reject('setpoint', str(exc))
        if self._loop is None or not self._loop.running:
            return self._reject('setpoint', 'the controller is not active')
        self._loop.submit(('hold', position, velocity))

    # -- outputs -----------------------------------------------------------------------

    def _publish_sample(self, s):
        """Runs in the loop thread: one cycle's messages."""
        try:
            self._publish_messages(s)
        except Exception:  # noqa: BLE001 - rclpy raises its RCLError, not public
            if self.context.ok():
                raise
            # SIGINT shut the context down under the loop: stopping, not a fault.

    def _publish_messages(self, s):
        stamp = messages.time_msg(s.t_s)
        st = s.state
        joint = self._joint
        self._pub_joint.publish(messages.joint_state(
            stamp, joint, s.theta_l_rad, s.omega_l_rad_s, self._ratio * s.tau_m_nm))
        if not math.isnan(s.sensor_torque_nm):
            self._pub_sensor.publish(messages.wrench_z(stamp, joint, s.sensor_torque_nm))
        self._pub_ext.publish(messages.wrench_z(stamp, joint, st.tau_ext_nm))
        self._pub_state.publish(messages.labelled(
            stamp, topics.CONTROLLER_STATE_LABELS,
            (s.theta_cmd_rad, s.omega_cmd_rad_s, s.theta_l_rad, s.theta_m_rad, st.kf_kgm2,
             st.theta_c_rad, st.tau_dis_nm, st.tau_bl_nm, st.tau_ext_nm, s.tau_m_nm)))

    def _publish_diagnostics(self):
        loop = self._loop
        values = {'lifecycle': 'active' if loop is not None and loop.running else 'inactive',
                  'rejected_inputs': self.rejected_inputs}
        level, message = DiagnosticStatus.OK, 'ok'
        if loop is not None:
            cfg = loop.config
            values.update(mode=cfg.mode, rate_hz=cfg.rate_hz, realtime=loop.realtime_status)
            values.update(loop.stats.summary(cfg.period_s))
            values.update(loop.link.diagnostics())
            if loop.faulted:
                level, message = DiagnosticStatus.ERROR, loop.fault_reason
            elif not loop.running:
                level, message = DiagnosticStatus.WARN, 'loop stopped'
        else:
            level, message = DiagnosticStatus.WARN, 'not active'
        self._pub_diag.publish(messages.diagnostics(
            self.get_clock().now().to_msg(), 'tsic_ros: controller', 'tsic_joint', level,
            message, values))


def _finite(values, index, what, default=None):
    if len(values) == 0 and default is not None:
        return default
    if index >= len(values):
        raise ValueError(f'{what} is missing')
    value = float(values[index])
    if not math.isfinite(value):
        raise ValueError(f'{what} is not finite ({value})')
    return value


def main(args=None):
    rclpy.init(args=args)
    node = None
    try:
        node = ControllerNode()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node._stop_loop()
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
