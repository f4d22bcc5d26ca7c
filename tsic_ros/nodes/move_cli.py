"""`tsic-move` (`ros2 run tsic_ros move`): move the joint and wait until it is there.

    tsic-move POSITION [POSITION ...] [--duration S | --times S [S ...] | --velocity V]
              [--setpoint [--rate HZ]] [--joint NAME] [--node NAME] [--timeout S]
              [--tolerance RAD] [--settle S]

Each POSITION (rad) is a waypoint; the joint rests at each one (zero velocity there), and
the controller joins its present command to the first by a quintic. When the waypoints
are reached is given by one of:

- `--duration S`: the whole move takes S s, the waypoints equally spaced in time
  (`tsic-move 0.5 1.0 0.2 --duration 3`: at 1, 2 and 3 s);
- `--times S [S ...]`: each waypoint's time from start, s, strictly increasing;
- `--velocity V` (the default, 1 rad/s): each segment takes the time in which a
  rest-to-rest quintic over its length peaks at V rad/s, i.e. 15/8·|Δθ|/V (its average
  speed is 8/15 of the peak), at least 0.05 s.

By default the waypoints go out as one `trajectory_msgs/JointTrajectory` on
`/<node>/joint_trajectory`, stamped a little ahead (0.2 s) in the controller's loop time,
which is read from the stamps of `/joint_states` (the ROS clock at activation plus cycles
× period; simulated time with use_sim_time), so that the start, and the end, are known
exactly. `--setpoint` samples the same quintics here instead and streams them at `--rate`
(default 100 Hz) on `/<node>/setpoint` (`sensor_msgs/JointState`, position and velocity),
on the same clock, and holds the last waypoint.

The move has arrived once the joint states stamped from the command's end on have stayed
within `--tolerance` (default 0.005 rad) of the last waypoint for `--settle` (default
0.1 s of loop time). It prints the final error (at arrival, else of the last joint
state) and the peak |τ̂ext| seen on `/tsic/external_torque` from the start of the move.

Exit status: 0 arrived; 1 not arrived within `--timeout` (wall seconds after the command
went out; default 2 × the move's duration + 5 s), the controller faulted or inactive
(`/diagnostics`), its joint states stopped, or no controller or joint state appeared
within 15 s; 2 bad input (a non-finite position, a non-positive time, an unknown option),
with one line on stderr.

It uses the ROS domain of the environment (`ROS_DOMAIN_ID`), as the rig does.
"""

import argparse
import math
import os
import re
import sys
import time

from tsic_ros import topics
from tsic_ros.console import ArgumentParser, run_cli
from tsic_ros.control.trajectory import Trajectory

PROG = 'tsic-move'
DEFAULT_VELOCITY_RAD_S = 1.0
# A rest-to-rest quintic peaks at 15/8 of its average speed.
PEAK_OVER_AVERAGE = 15.0 / 8.0
MIN_SEGMENT_S = 0.05
# How far ahead of the newest joint state the trajectory starts, s of loop time: enough
# for it to reach the loop first (DDS, the controller's executor), so that it starts then.
START_LEAD_S = 0.2
# How long a controller and its first joint state may take to show up, wall s.
DISCOVERY_TIMEOUT_S = 15.0
# Joint states silent this long (wall s) during the move: the loop stopped publishing.
SILENCE_S = 3.0
# The main loop's longest wait, s (each wake-up of an executor costs ~0.5 ms of CPU here);
# a setpoint stream looks twice per period it streams.
SPIN_S = 0.02

EXIT_ARRIVED, EXIT_FAILED = 0, 1
_NAME = re.compile(r'^/?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*$')


class MoveFailed(Exception):
    """The move did not arrive: timeout, fault, no controller (exit 1); the message says."""


# -- the command line ---------------------------------------------------------------------

def _finite(text):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not a number') from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f'{text!r} is not finite')
    return value


def _positive(text):
    value = _finite(text)
    if not value > 0.0:
        raise argparse.ArgumentTypeError(f'{text!r} must be > 0')
    return value


def _nonnegative(text):
    value = _finite(text)
    if value < 0.0:
        raise argparse.ArgumentTypeError(f'{text!r} must be >= 0')
    return value


def _name(text):
    if not _NAME.match(text):
        raise argparse.ArgumentTypeError(f'{text!r} is not a ROS name')
    return text


def parser():
    # The module doc (from its usage on) is the help's epilog: one text for both.
    p = ArgumentParser(prog=PROG, description='Move the joint and wait until it is there.',
                       epilog=__doc__.split('\n\n', 2)[2],
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('positions', nargs='+', type=_finite, metavar='POSITION',
                   help='waypoint(s), rad; the joint rests at each')
    when = p.add_mutually_exclusive_group()
    when.add_argument('--duration', type=_positive, metavar='S',
                      help='the whole move, s (waypoints equally spaced in time)')
    when.add_argument('--times', type=_positive, nargs='+', metavar='S',
                      help="each waypoint's time from start, s (strictly increasing)")
    when.add_argument('--velocity', type=_positive, metavar='V',
                      help='peak speed of each segment, rad/s (its time is 15/8·|Δθ|/V; '
                           f'the default: {DEFAULT_VELOCITY_RAD_S:g})')
    p.add_argument('--setpoint', action='store_true',
                   help='stream setpoints on /NODE/setpoint instead of one trajectory')
    p.add_argument('--rate', type=_positive, default=100.0, metavar='HZ',
                   help='setpoint stream rate, Hz (default %(default)g)')
    p.add_argument('--joint', type=_name, default='tsic_joint', metavar='NAME',
                   help='joint name (default %(default)s)')
    p.add_argument('--node', type=_name, default='controller', metavar='NAME',
                   help="the controller's node name (default %(default)s)")
    p.add_argument('--timeout', type=_positive, metavar='S',
                   help='give up S wall seconds after the command went out '
                        '(default 2 × duration + 5)')
    p.add_argument('--tolerance', type=_positive, default=0.005, metavar='RAD',
                   help='arrived within this of the last waypoint, rad (default %(default)g)')
    p.add_argument('--settle', type=_nonnegative, default=0.1, metavar='S',
                   help='... for this long without leaving it, s of loop time '
                        '(default %(default)g)')
    return p


def parse_args(argv=None):
    """The parsed command line; bad input raises UsageError naming the argument."""
    p = parser()
    args = p.parse_args(argv)
    if args.times is not None:
        if len(args.times) != len(args.positions):
            p.error(f'argument --times: {len(args.times)} time(s) for '
                    f'{len(args.positions)} position(s)')
        for a, b in zip(args.times, args.times[1:]):
            if not b > a:
                p.error(f'argument --times: must increase strictly ({a:g} then {b:g})')
    return args


# -- the plan -----------------------------------------------------------------------------

def waypoint_times(args, start_rad):
    """Each waypoint's time from start, s, for a move from `start_rad` (see the module doc).

    :param args: the parsed command line (positions, duration, times, velocity)
    """
    positions = args.positions
    n = len(positions)
    if args.times is not None:
        return list(args.times)
    if args.duration is not None:
        return [args.duration * (i + 1) / n for i in range(n)]
    velocity = args.velocity or DEFAULT_VELOCITY_RAD_S
    out, t, previous = [], 0.0, start_rad
    for p in positions:
        t += max(PEAK_OVER_AVERAGE * abs(p - previous) / velocity, MIN_SEGMENT_S)
        out.append(t)
        previous = p
    return out


def node_topic(node, topic):
    """The controller's private topic (`~/name`) under its node name, absolute."""
    return topic.replace('~', '/' + node.lstrip('/'), 1)


def local_trajectory(t_start_s, start_rad, times_s, positions):
    """The quintics the controller would build (rest at the start and at each waypoint)."""
    return Trajectory([t_start_s] + [t_start_s + t for t in times_s],
                      [start_rad] + list(positions))


# -- ROS ----------------------------------------------------------------------------------

def _level(level):
    """A DiagnosticStatus level as an int (rclpy gives the `byte` field as bytes)."""
    return level[0] if isinstance(level, (bytes, bytearray)) else int(level)


class _Mover:
    """The node: watches joint states, τ̂ext and diagnostics, sends the command."""

    def __init__(self, context, args):
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import WrenchStamped
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        from trajectory_msgs.msg import JointTrajectory

        import rclpy
        from tsic_ros.bag.cdr import JointStateDecoder, WrenchStampedDecoder
        from tsic_ros.nodes.taken_group import TakenDirectly

        self.args = args
        self._spin_s = min(SPIN_S, 0.5 / args.rate) if args.setpoint else SPIN_S
        self.node = rclpy.create_node(f'tsic_move_{os.getpid()}', context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        if args.setpoint:
            self.topic = node_topic(args.node, topics.SETPOINT)
            self.pub = self.node.create_publisher(JointState, self.topic, 10)
        else:
            self.topic = node_topic(args.node, topics.TRAJECTORY)
            self.pub = self.node.create_publisher(JointTrajectory, self.topic, 10)
        # Reliable and deep, as the controller publishes: no τ̂ext sample is lost to us.
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        group = TakenDirectly()
        self._joint_sub = self.node.create_subscription(
            JointState, topics.JOINT_STATES, _never_called, qos, callback_group=group,
            raw=True)
        self._tau_sub = self.node.create_subscription(
            WrenchStamped, topics.EXTERNAL_TORQUE, _never_called, qos, callback_group=group,
            raw=True)
        self._joint_decoder = JointStateDecoder()
        self._tau_decoder = WrenchStampedDecoder()
        self.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diag, 10)
        self._diag_name = f'tsic_ros: {args.node.rsplit("/", 1)[-1]}'
        self._joint_index = None
        self.state = None          # (stamp s, position rad) of the newest joint state
        self.state_at = None       # wall time it came
        self.problem = None        # why the controller cannot move the joint, or None
        self.peak_tau = 0.0
        self.watch_tau_from = math.inf  # loop time from which τ̂ext counts
        self.on_state = None       # called with (stamp, position) of each joint state
        self.on_newest = None      # ... of the newest after each drain

    def drain(self):
        """Take every joint state and τ̂ext that has come, oldest first; then `on_newest`
        with the newest joint state, if one came."""
        before = self.state
        for sub, take in ((self._tau_sub, self._on_tau), (self._joint_sub, self._on_joint)):
            handle = sub.handle
            with handle:  # held alive while taking
                while True:
                    got = handle.take_message(sub.msg_type, True)
                    if got is None:
                        break
                    take(got[0])
        if self.on_newest is not None and self.state is not before:
            self.on_newest(*self.state)

    def _on_joint(self, data):
        msg = self._joint_decoder.decode(data)
        names = msg.name
        i = self._joint_index
        if i is None or i >= len(names) or names[i] != self.args.joint:
            if self.args.joint not in names:
                return
            i = self._joint_index = names.index(self.args.joint)
        if i >= len(msg.position):
            return
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        position = msg.position[i]
        self.state = (stamp, position)
        self.state_at = time.monotonic()
        if self.on_state is not None:
            self.on_state(stamp, position)

    def _on_tau(self, data):
        msg = self._tau_decoder.decode(data)
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        if stamp >= self.watch_tau_from:
            self.peak_tau = max(self.peak_tau, abs(msg.wrench.torque.z))

    def _on_diag(self, msg):
        from diagnostic_msgs.msg import DiagnosticStatus

        for status in msg.status:
            if status.name != self._diag_name:
                continue
            values = {kv.key: kv.value for kv in status.values}
            if _level(status.level) >= _level(DiagnosticStatus.ERROR):
                self.problem = f'the controller faulted: {status.message}'
            elif values.get('lifecycle') == 'inactive':
                self.problem = f'the controller is not active ({status.message})'
            else:
                self.problem = None

    def spin_once(self):
        self.executor.spin_once(self._spin_s)
        self.drain()

    def spin_until(self, condition, deadline, what):
        """Spin until `condition()`; MoveFailed at a fault or at `deadline` (monotonic)."""
        while not condition():
            if self.problem is not None:
                raise MoveFailed(self.problem)
            if time.monotonic() > deadline:
                raise MoveFailed(what())
            self.spin_once()

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()

    # -- the two commands --------------------------------------------------------------

    def send_trajectory(self, t_start, times, positions):
        from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

        from tsic_ros.nodes.messages import stamp_parts

        msg = JointTrajectory()
        msg.header.stamp.sec, msg.header.stamp.nanosec = stamp_parts(t_start)
        msg.joint_names = [self.args.joint]
        for t, p in zip(times, positions):
            point = JointTrajectoryPoint(positions=[p], velocities=[0.0])
            point.time_from_start.sec, point.time_from_start.nanosec = stamp_parts(t)
            msg.points.append(point)
        self.pub.publish(msg)

    def stream_setpoints(self, trajectory):
        """Publish the trajectory's samples at `--rate` on the joint states' clock."""
        from sensor_msgs.msg import JointState

        period = 1.0 / self.args.rate
        joint = self.args.joint
        sent = {'at': -math.inf, 'done': False}

        def on_newest(stamp, _position):
            if sent['done'] or stamp - sent['at'] < period:
                return
            p, v, _ = trajectory.sample(stamp)
            self.pub.publish(JointState(name=[joint], position=[p], velocity=[v]))
            sent['at'] = stamp
            sent['done'] = stamp >= trajectory.end_time_s  # the last waypoint, held

        self.on_newest = on_newest


def _never_called(_msg):
    """Callback of the subscriptions :meth:`_Mover.drain` takes from."""


def move(args):
    """Run the move; (arrived, final error rad, peak |τ̂ext| N·m, wall s, reason)."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    context = rclpy.Context()
    # Python's own SIGINT handling: Ctrl-C is a KeyboardInterrupt (exit 130 by run_cli).
    rclpy.init(args=[], context=context, signal_handler_options=SignalHandlerOptions.NO)
    mover = None
    try:
        mover = _Mover(context, args)
        return _run(mover, args)
    finally:
        if mover is not None:
            mover.close()
        rclpy.try_shutdown(context=context)


def _run(mover, args):
    deadline = time.monotonic() + DISCOVERY_TIMEOUT_S
    mover.spin_until(lambda: mover.state is not None, deadline, lambda: (
        f'no joint state of {args.joint!r} on {topics.JOINT_STATES} in '
        f'{DISCOVERY_TIMEOUT_S:g} s (is the controller running, in this ROS domain?)'))
    # A message published before discovery matched the controller's subscription is lost.
    mover.spin_until(lambda: mover.pub.get_subscription_count() > 0, deadline, lambda: (
        f'no subscriber on {mover.topic} in {DISCOVERY_TIMEOUT_S:g} s '
        f'(is the controller named {args.node!r}?)'))
    now_stamp, start_rad = mover.state
    target = args.positions[-1]
    times = waypoint_times(args, start_rad)
    t_start = now_stamp + START_LEAD_S
    t_end = t_start + times[-1]
    mover.watch_tau_from = now_stamp
    timeout = args.timeout if args.timeout is not None else 2.0 * (START_LEAD_S + times[-1]) + 5
    kind = 'setpoints' if args.setpoint else 'trajectory'
    points = ', '.join(f'{p:g} rad at {t:.3g} s' for p, t in zip(args.positions, times))
    print(f'{PROG}: {kind} on {mover.topic}: from {start_rad:.4f} rad: {points}', flush=True)
    sent_at = time.monotonic()
    if args.setpoint:
        mover.stream_setpoints(local_trajectory(t_start, start_rad, times, args.positions))
    else:
        mover.send_trajectory(t_start, times, args.positions)
    last = {'error': start_rad - target}
    arrived = {'done': False, 'since': None}

    def on_state(stamp, position):
        if arrived['done']:  # the final error is the arrival's
            return
        error = last['error'] = position - target
        if stamp < t_end:
            return
        if abs(error) > args.tolerance:
            arrived['since'] = None
            return
        if arrived['since'] is None:
            arrived['since'] = stamp
        arrived['done'] = stamp - arrived['since'] >= args.settle

    mover.on_state = on_state
    try:
        deadline = sent_at + timeout
        while not arrived['done']:
            if mover.problem is not None:
                raise MoveFailed(mover.problem)
            now = time.monotonic()
            if now > deadline:
                raise MoveFailed(f'not arrived after {timeout:g} s: {abs(last["error"]):.4g} '
                                 f'rad from {target:g} rad (tolerance {args.tolerance:g})')
            if now - mover.state_at > SILENCE_S:
                raise MoveFailed(f'no joint state for {SILENCE_S:g} s: the controller '
                                 'stopped publishing')
            mover.spin_once()
    except MoveFailed as exc:
        return False, last['error'], mover.peak_tau, time.monotonic() - sent_at, str(exc)
    return True, last['error'], mover.peak_tau, time.monotonic() - sent_at, ''


def _main(argv):
    args = parse_args(argv)
    try:
        arrived, error, peak, wall, reason = move(args)
    except MoveFailed as exc:  # before the command went out
        print(f'{PROG}: failed: {exc}', file=sys.stderr)
        return EXIT_FAILED
    status = 'arrived' if arrived else 'not arrived'
    print(f'{PROG}: {status}: final error {error:+.6f} rad, peak |tau_ext| {peak:.4f} N·m, '
          f'{wall:.2f} s', flush=True)
    if not arrived:
        print(f'{PROG}: failed: {reason}', file=sys.stderr)
        return EXIT_FAILED
    return EXIT_ARRIVED


def main(argv=None):
    """Entry point of `tsic-move` / `ros2 run tsic_ros move`; the exit status."""
    return run_cli(PROG, _main, sys.argv[1:] if argv is None else argv)


if __name__ == '__main__':
    sys.exit(main())
