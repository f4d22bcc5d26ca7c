"""`tsic-rig` (`ros2 run tsic_ros rig`): plant, controller and recorder as three processes,
started and stopped together, as a launch file would.

    tsic-rig [--interface udp_multicast|socketcan] [--channel CH] [--port P]
             [--out DIR] [--config FILE ...] [--domain-id N] [--duration S]
             [--free-run] [--rate HZ] [--log-level LEVEL]

The bus: python-can's `udp_multicast` by default, on an interface-local IPv6 group
(ff11::/16, default `ff11::7473:<pid>`; no frame leaves the host) and a UDP port of this
rig's own (the first free one from 44000 + pid % 16000; Linux hands a datagram to every
socket bound to its port whatever group it joined, so the port is what keeps two rigs
apart). `--interface socketcan --channel vcan0|can0` for a kernel CAN bus.

Order: the plant first, until it answers a parameter request (its bus is open and it
serves SYNC); then the recorder (bag `DIR/rig_<time>`, default DIR `runs`), until it
answers too (it subscribes before it spins); then the controller, which this command
configures, and activates once the controller's publishers are in the ROS graph, so that
the recorder has most likely matched them too and the bag starts with the run (on a
loaded host the recorder was seen to match up to ~0.8 s later, with the joint still at
rest). A controller that comes up before the plant latches `drive silent`
(`loop.max_missed_cycles`). Each gets the package's
`config/<node>.yaml`, then every `--config FILE` (ROS 2 parameter files; each node takes
its own section), then this command's bus, rate and mode, which win.

The controller runs `loop.mode: timer`, as on a real rig, at `--rate` (default: its
configured `loop.rate_hz`, 1000 Hz in config/controller.yaml; the plant is given the
same). `--free-run` runs it in lockstep (`free_run`) with `use_sim_time` on all three (the
plant publishes `/clock`), as fast as the host allows. In timer mode the controller
latches `drive silent` when `loop.max_missed_cycles` (10) replies in a row miss its reply
timeout (0.6 period). Between Python processes over udp_multicast on this project's
2-core VM (the drive in a process of its own, the CPUs' wake-up latency held at 0:
`loop.cpu_latency_us`), 60 s at 1 kHz miss 0.03-0.3 % of the replies, about what a bare
python-can echo misses, mostly in runs of 5-6 when the hypervisor takes a CPU for ~5 ms;
2 of 16 bench runs latched `drive silent` when such stalls came back to back (README,
`rig_timer`). `--free-run` runs reliably there.

Ctrl-C (SIGINT), SIGTERM or SIGHUP stop all three: the controller first (zero torque,
drive disabled), then the recorder (it writes what it still holds and closes the bag:
summary, metadata.yaml) and the plant. The children run in a session of their own, so
that a Ctrl-C at the terminal reaches them only through this command, once. A process
that exits on its own stops the others, and this command says which. `--duration S`
stops after S s. A controller fault (`/diagnostics` ERROR) is reported, and the rig runs
on (a faulted controller holds zero torque until deactivated and activated again).

Exit status: 0 when stopped (signal or --duration) with every process exiting 0; 1 when a
process exited by itself, failed to start or exited non-zero; 2 on bad input (one line).
A SIGKILL of this command leaves its children running (nothing can stop them then).
"""

import argparse
import datetime
import errno
import ipaddress
import os
import signal
import socket
import subprocess
import sys
import threading
import time

from tsic_ros import topics
from tsic_ros.config import package_share_dir
from tsic_ros.console import ArgumentParser, die_with_parent, run_cli
from tsic_ros.exceptions import ConfigError

PROG = 'tsic-rig'
INTERFACES = ('udp_multicast', 'socketcan')
# The udp_multicast ports a rig picks from: below Linux's ephemeral range (32768-60999),
# where the kernel hands ports to every DDS participant's sockets: a port picked free there
# could be taken before python-can binds it (a clean-clone CI lost a bench run so).
PORT_BASE, PORT_SPAN = 25000, 7700
START_TIMEOUT_S = 60.0    # each process's start-up, wall s (slow host, first imports)
STOP_TIMEOUT_S = 20.0     # SIGINT, then this long before SIGKILL
SPIN_S = 0.05
# A request unanswered this long (wall s): a query is sent again, a lifecycle transition
# is checked with get_state first (Rig.call, Rig.change_state).
RESEND_S = 5.0
# Start order; stopped in STOP_ORDER: the controller first (its last frames disable the
# drive), then the recorder (it takes what is in flight) with the plant.
NODES = ('plant', 'recorder', 'controller')
# The controller's figures said at the end (`controller at the end: key value, ...`).
SUMMARY_KEYS = ('cycles', 'boot_cycles', 'missed_feedback', 'longest_missed_run',
                'feedback_missed', 'stale', 'deadline_misses', 'lateness_p99_us',
                'lateness_max_us', 'overruns', 'longest_overrun_streak')
STOP_ORDER = ('controller', 'recorder', 'plant')


class RigFailed(Exception):
    """A process failed to start or exited by itself (exit 1); the message says which."""


# -- the command line ---------------------------------------------------------------------

def _positive(text):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not a number') from None
    if not (value > 0.0 and value < float('inf')):
        raise argparse.ArgumentTypeError(f'{text!r} must be a finite number > 0')
    return value


def _int_in(low, high):
    def parse(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f'{text!r} is not an integer') from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f'{value} is not in {low}..{high}')
        return value
    return parse


def _file(text):
    if not os.path.isfile(text):
        raise argparse.ArgumentTypeError(f'{text}: no such file')
    return text


def parser():
    # The module doc (from its usage on) is the help's epilog: one text for both.
    p = ArgumentParser(prog=PROG, description='Plant, controller and recorder as three '
                       'processes, started and stopped together.',
                       epilog=__doc__.split('\n\n', 2)[2],
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--interface', choices=INTERFACES, default='udp_multicast',
                   help='python-can interface (default %(default)s)')
    p.add_argument('--channel', help='udp_multicast: an ff11::/16 group (default '
                   'ff11::7473:<pid>); socketcan: vcan0, can0 (required)')
    p.add_argument('--port', type=_int_in(1024, 65535),
                   help='udp_multicast UDP port (default: a free one of this rig)')
    p.add_argument('--out', default='runs', metavar='DIR',
                   help='folder of the bag rig_<time> (default %(default)s)')
    p.add_argument('--config', type=_file, action='append', default=[], metavar='FILE',
                   help='ROS 2 parameter file for the nodes (repeatable; later wins)')
    p.add_argument('--domain-id', type=_int_in(0, 232), metavar='N',
                   help="ROS_DOMAIN_ID of the three (default: the environment's)")
    p.add_argument('--duration', type=_positive, metavar='S',
                   help='stop after S s (default: run until Ctrl-C)')
    p.add_argument('--hardware', action='store_true',
                   help='the drive on the bus is real: start recorder and controller only '
                        '(socketcan)')
    p.add_argument('--free-run', action='store_true',
                   help='lockstep (loop.mode free_run, use_sim_time) instead of the timer')
    p.add_argument('--rate', type=_positive, metavar='HZ',
                   help="control rate of plant and controller, Hz (default: the "
                        "controller's loop.rate_hz in its files, 1000 in "
                        "config/controller.yaml)")
    p.add_argument('--log-level', default='info',
                   choices=('debug', 'info', 'warn', 'error', 'fatal'),
                   help="the nodes' log level (default %(default)s)")
    return p


def parse_args(argv=None):
    """The parsed command line, the bus checked; bad input raises UsageError."""
    p = parser()
    args = p.parse_args(argv)
    if args.interface == 'udp_multicast':
        if args.channel is None:
            args.channel = multicast_group()
        elif not is_interface_local(args.channel):
            p.error(f'argument --channel: {args.channel!r} is not an interface-local IPv6 '
                    'multicast group (ff11::/16); frames to any other group may leave '
                    'the host')
    else:
        if not args.channel:
            p.error('argument --channel: needed with socketcan (vcan0, can0)')
        if args.port is not None:
            p.error('argument --port: only for udp_multicast')
    if args.hardware and args.interface != 'socketcan':
        p.error('argument --hardware: a real drive is on socketcan (can0)')
    if args.hardware and args.free_run:
        p.error('argument --free-run: lockstep needs the virtual plant, not --hardware')
    return args


def configured_rate(paths):
    """The controller's `loop.rate_hz` in ROS 2 parameter files (the last one that sets it
    wins), Hz, or None.

    :raises ConfigError: a file that is not YAML, or a rate that is not a number > 0.
    """
    import yaml

    rate = None
    for path in paths:
        try:
            with open(path, encoding='utf-8') as f:
                data = yaml.safe_load(f) or {}
        except yaml.YAMLError as exc:
            raise ConfigError(f'config file {path} is not valid YAML: {exc}') from None
        for node in ('/**', 'controller', '/controller'):
            params = data.get(node) if isinstance(data, dict) else None
            params = params.get('ros__parameters') if isinstance(params, dict) else None
            loop = params.get('loop') if isinstance(params, dict) else None
            if isinstance(loop, dict) and 'rate_hz' in loop:
                rate = loop['rate_hz']
                if isinstance(rate, bool) or not isinstance(rate, (int, float)) \
                        or not rate > 0:
                    raise ConfigError(f'{path}: loop.rate_hz must be a number > 0, '
                                      f'got {rate!r}')
    return None if rate is None else float(rate)


def multicast_group(pid=None):
    """An interface-local IPv6 group of this rig: `ff11::7473:<pid>`."""
    pid = os.getpid() if pid is None else pid
    return f'ff11::7473:{(pid >> 16) & 0xffff:x}:{pid & 0xffff:x}'


def is_interface_local(channel):
    """True for an IPv6 multicast group of interface-local scope (ffx1::/16)."""
    try:
        address = ipaddress.IPv6Address(channel)
    except ValueError:
        return False
    return address.is_multicast and address.packed[1] & 0x0f == 1


def free_port(pid=None):
    """A UDP port nothing on this host is bound to, from PORT_BASE + pid % PORT_SPAN on.

    python-can binds with SO_REUSEADDR; a bind without it fails on a port in use.
    """
    pid = os.getpid() if pid is None else pid
    start = pid % PORT_SPAN
    for i in range(PORT_SPAN):
        port = PORT_BASE + (start + i) % PORT_SPAN
        try:
            with socket.socket(socket.AF_INET6, socket.SOCK_DGRAM) as sock:
                sock.bind(('::', port))
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                continue
            raise
        return port
    raise OSError(errno.EADDRINUSE, f'no free UDP port in {PORT_BASE}..'
                  f'{PORT_BASE + PORT_SPAN - 1}')


# -- the processes ------------------------------------------------------------------------

def executable(name):
    """The command of node `name`: beside this command's script with its naming (`plant` in
    a colcon `lib/tsic_ros/`, `tsic-plant` in a venv's bin), else `tsic-NAME` beside the
    running Python, else that Python running the entry point."""
    here = os.path.abspath(sys.argv[0]) if sys.argv and sys.argv[0] else ''
    base = os.path.basename(here)
    candidates = []
    if base in ('rig', 'tsic-rig'):
        candidates.append(os.path.join(os.path.dirname(here),
                                       name if base == 'rig' else f'tsic-{name}'))
    candidates.append(os.path.join(os.path.dirname(sys.executable), f'tsic-{name}'))
    for path in candidates:
        if os.path.isfile(path) and os.access(path, os.X_OK):
            return [path]
    return [sys.executable, '-c',
            f'import sys; from tsic_ros import cli; sys.exit(cli.{name}())']


def describe_exit(code):
    if code is None:
        return 'still running'
    if code < 0:
        try:
            return f'killed by {signal.Signals(-code).name}'
        except ValueError:
            return f'killed by signal {-code}'
    return f'exited with {code}'


class Child:
    """A node process; its output is printed line by line, prefixed `[name]`."""

    def __init__(self, name, command, env, out_lock):
        self.name = name
        self._lock = out_lock
        # A session of its own: a terminal's Ctrl-C (sent to the foreground process group)
        # reaches it only as the SIGINT this command forwards, not twice. And it dies with
        # this command, even of a SIGKILL (started from the main thread: see the helper).
        self.proc = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, env=env, start_new_session=True,
                                     preexec_fn=die_with_parent())
        self.pid = self.proc.pid
        self._reader = threading.Thread(target=self._read, name=f'rig-{name}', daemon=True)
        self._reader.start()

    def _read(self):
        for raw in self.proc.stdout:
            line = raw.decode('utf-8', 'replace').rstrip('\n')
            with self._lock:
                print(f'[{self.name}] {line}', flush=True)
        self.proc.stdout.close()

    def poll(self):
        return self.proc.poll()

    def interrupt(self):
        if self.proc.poll() is None:
            try:
                self.proc.send_signal(signal.SIGINT)
            except OSError:
                pass

    def wait(self, timeout_s):
        """The exit code: after `timeout_s`, SIGKILL."""
        try:
            code = self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            code = self.proc.wait()
        self._reader.join(5.0)  # its last lines before ours
        return code


# -- the rig ------------------------------------------------------------------------------

class Rig:
    """The three processes and a probe node that watches them come up and run."""

    def __init__(self, args, env):
        self.args = args
        self.env = env
        self.children = {}
        self.codes = {}
        self.stop_reason = None
        self.fault = None
        self.controller_values = {}
        """The controller's last /diagnostics values (key → text)."""
        self._out = threading.Lock()
        self._context = None
        self._probe = None
        self._executor = None

    def say(self, text, stream=None):
        with self._out:
            print(f'{PROG}: {text}', file=stream or sys.stdout, flush=True)

    # -- the probe ---------------------------------------------------------------------

    def open_probe(self):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        self._context = rclpy.Context()
        # Our own signal handlers: a signal asks for an orderly stop of the children.
        rclpy.init(args=[], context=self._context,
                   signal_handler_options=SignalHandlerOptions.NO)
        self._probe = rclpy.create_node(f'tsic_rig_{os.getpid()}', context=self._context)
        self._probe.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diag,
                                        10)
        self._executor = SingleThreadedExecutor(context=self._context)
        self._executor.add_node(self._probe)

    def close_probe(self):
        import rclpy

        if self._executor is not None:
            self._executor.shutdown()
        if self._probe is not None:
            self._probe.destroy_node()
        if self._context is not None:
            rclpy.try_shutdown(context=self._context)

    def _on_diag(self, msg):
        for status in msg.status:
            if status.name != 'tsic_ros: controller':
                continue
            level = status.level[0] if isinstance(status.level, bytes) else int(status.level)
            values = {kv.key: kv.value for kv in status.values}
            self.controller_values = values
            if level >= 2 and status.message != self.fault:
                self.fault = status.message
                # What the loop saw so far: whether the host or the bus held it up.
                seen = ', '.join(f'{key} {values[key]}' for key in (
                    'missed_feedback', 'deadline_misses', 'lateness_p99_us',
                    'lateness_max_us') if key in values)
                self.say(f'controller FAULT: {status.message} ({seen}); it holds zero torque '
                         'until deactivated and activated again', sys.stderr)
            elif level < 2:
                self.fault = None

    def say_summary(self):
        """One line of the controller's last /diagnostics (1 Hz, so up to 1 s old): its
        cycles and what it missed, and its fault, if any."""
        values = self.controller_values
        shown = [f'{key} {values[key]}' for key in SUMMARY_KEYS if key in values]
        if shown:
            self.say(f'controller at the end: {", ".join(shown)}; '
                     f'fault: {self.fault or "none"}')

    def call(self, service, srv_type, request, resend_s=None):
        """Call a service of a child once it is there; its response, or None when a stop
        was asked for meanwhile. A node answers only once it spins.

        :param resend_s: for a request that may be repeated, s without an answer before it
            is sent again (None: once). The server may answer before it has matched the
            client's reader; rmw then drops the response ("failed to send response").
        """
        client = self._probe.create_client(srv_type, service)
        state = {'future': None, 'sent_s': 0.0}

        def answered():
            future = state['future']
            if future is not None and future.done():
                return True
            late = (future is not None and resend_s is not None
                    and time.monotonic() - state['sent_s'] > resend_s)
            if (future is None or late) and client.service_is_ready():
                state['future'], state['sent_s'] = client.call_async(request), time.monotonic()
            return False

        try:
            if not self.spin_until(answered, START_TIMEOUT_S, f'an answer of {service}'):
                return None
            return state['future'].result()
        finally:
            self._probe.destroy_client(client)

    def wait_spinning(self, name):
        """Until node `name` answers a parameter request (None: a stop was asked for)."""
        from rcl_interfaces.srv import GetParameters

        return self.call(f'/{name}/get_parameters', GetParameters,
                         GetParameters.Request(names=['use_sim_time']), resend_s=RESEND_S)

    def bring_up_controller(self):
        """Configure, wait until its publishers are in the graph (then the recorder, which
        subscribed before, has most likely matched them too: the bag starts with the run),
        activate.

        :returns: False if a stop was asked for meanwhile
        :raises RigFailed: a transition failed (the controller's log says why)
        """
        from lifecycle_msgs.msg import State, Transition

        from tsic_ros.nodes.sample_publisher import PUBLISHED

        for transition, label, goal in (
                (Transition.TRANSITION_CONFIGURE, 'configure', State.PRIMARY_STATE_INACTIVE),
                (Transition.TRANSITION_ACTIVATE, 'activate', State.PRIMARY_STATE_ACTIVE)):
            if transition == Transition.TRANSITION_ACTIVATE and not self.spin_until(
                    lambda: all(self._probe.count_publishers(t) > 0 for t in PUBLISHED),
                    START_TIMEOUT_S, "the controller's publishers"):
                return False
            done = self.change_state(transition, goal)
            if done is None:
                return False
            if not done:
                raise RigFailed(f'the controller did not {label} (its log above says why)')
        return True

    def change_state(self, transition, goal):
        """The controller through one lifecycle transition: True once it is in state `goal`,
        False if it refused, None when a stop was asked for meanwhile.

        A lost answer is not followed by the same request, blindly: a configure that ran but
        whose answer rmw dropped (as it does a get_parameters', see :meth:`call`) would then
        fail as a transition from the wrong state. After RESEND_S without an answer, or on a
        refusal, `get_state` tells: in `goal`, it went through; still where it started, the
        lost transition is sent again; between states, it is waited for.

        :raises RigFailed: not in `goal` within START_TIMEOUT_S
        """
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState

        request = ChangeState.Request(transition=Transition(id=transition))
        client = self._probe.create_client(ChangeState, '/controller/change_state')
        deadline = time.monotonic() + START_TIMEOUT_S
        try:
            start = self.lifecycle_state()
            if start is None:
                return None
            future = None
            while time.monotonic() < deadline:
                if future is None:
                    if not self.spin_until(client.service_is_ready, START_TIMEOUT_S,
                                           '/controller/change_state'):
                        return None
                    future = client.call_async(request)
                sent_s = time.monotonic()
                if not self.spin_until(
                        lambda: future.done() or time.monotonic() - sent_s > RESEND_S,
                        START_TIMEOUT_S, 'an answer of /controller/change_state'):
                    return None
                if future.done() and future.result().success:
                    return True
                now = self.lifecycle_state()
                if now is None:
                    return None
                if now == goal:
                    return True
                if future.done():
                    return False  # refused, and not in `goal`
                if now == start:
                    future = None  # its answer, or the request itself, was lost
            raise RigFailed(f'timed out after {START_TIMEOUT_S:g} s waiting for the '
                            f'controller to reach lifecycle state {goal}')
        finally:
            self._probe.destroy_client(client)

    def lifecycle_state(self):
        """The controller's lifecycle state id (lifecycle_msgs/State), None when a stop was
        asked for meanwhile."""
        from lifecycle_msgs.srv import GetState

        response = self.call('/controller/get_state', GetState, GetState.Request(),
                             resend_s=RESEND_S)
        return None if response is None else response.current_state.id

    def spin_until(self, condition, timeout_s, what):
        deadline = time.monotonic() + timeout_s
        while not condition():
            self.check_children()
            if self.stop_reason is not None:
                return False
            if time.monotonic() > deadline:
                raise RigFailed(f'timed out after {timeout_s:g} s waiting for {what}')
            self._executor.spin_once(SPIN_S)
        return True

    # -- the children ------------------------------------------------------------------

    def start(self, name, command):
        child = Child(name, command, self.env, self._out)
        self.children[name] = child
        return child

    def check_children(self):
        """RigFailed naming the first child that exited (they should all run)."""
        for name, child in self.children.items():
            code = child.poll()
            if code is not None and name not in self.codes:
                self.codes[name] = code
                raise RigFailed(f'{name} (pid {child.pid}) {describe_exit(code)}; '
                                'stopping the others')

    def stop_all(self):
        """Stop the children in STOP_ORDER; {name: exit code}."""
        waves = [[n for n in STOP_ORDER[:1] if n in self.children],
                 [n for n in STOP_ORDER[1:] if n in self.children]]
        for wave in waves:
            for name in wave:
                self.children[name].interrupt()
            for name in wave:
                code = self.children[name].wait(STOP_TIMEOUT_S)
                self.codes.setdefault(name, code)
        return self.codes

    def run_until_stopped(self):
        end = None if self.args.duration is None else time.monotonic() + self.args.duration
        while self.stop_reason is None:
            self.check_children()
            if end is not None and time.monotonic() >= end:
                self.stop_reason = f'{self.args.duration:g} s elapsed'
                break
            self._executor.spin_once(SPIN_S)


def _node_files(node, args):
    """The parameter files of `node`: the package's, then every --config."""
    return [os.path.join(package_share_dir(), 'config', f'{node}.yaml')] + [
        os.path.abspath(path) for path in args.config]


def _commands(args, bag):
    can = ['-p', f'can.interface:={args.interface}', '-p', f'can.channel:={args.channel}']
    if args.interface == 'udp_multicast':
        can += ['-p', f'can.port:={args.port}']
    sim = ['-p', 'use_sim_time:=true'] if args.free_run else []
    common = ['--log-level', args.log_level]

    def files(node):
        return [arg for path in _node_files(node, args) for arg in ('--params-file', path)]

    mode = 'free_run' if args.free_run else 'timer'
    return {
        'plant': executable('plant') + ['--ros-args', *files('plant'), *can,
                                        '-p', f'rate_hz:={args.rate}', *sim,
                                        '-p', f'realtime:={str(not args.free_run).lower()}',
                                        *common],
        'recorder': executable('recorder') + ['--ros-args', *files('recorder'),
                                              '-p', f'bag:={bag}', *sim, *common],
        'controller': executable('controller') + [
            '--ros-args', *files('controller'), *can, '-p', 'autostart:=false',
            '-p', f'loop.rate_hz:={args.rate}', '-p', f'loop.mode:={mode}', *sim, *common],
    }


def _bag_path(out):
    stamp = datetime.datetime.now().strftime('%Y_%m_%d-%H_%M_%S')
    path = os.path.join(out, f'rig_{stamp}')
    suffix = 1
    while os.path.exists(path):
        suffix += 1
        path = os.path.join(out, f'rig_{stamp}_{suffix}')
    return path


def run(args):
    """Start, run and stop the rig; the exit status."""
    if args.rate is None:
        args.rate = configured_rate(_node_files('controller', args)) or 1000.0
    if args.interface == 'udp_multicast' and args.port is None:
        args.port = free_port()
    os.makedirs(args.out, exist_ok=True)
    bag = os.path.abspath(_bag_path(args.out))
    env = dict(os.environ, PYTHONUNBUFFERED='1')
    env.setdefault('RCUTILS_LOGGING_BUFFERED_STREAM', '0')  # log lines as they happen
    if args.domain_id is not None:
        env['ROS_DOMAIN_ID'] = str(args.domain_id)
        os.environ['ROS_DOMAIN_ID'] = str(args.domain_id)  # the probe's domain too
    rig = Rig(args, env)

    def on_signal(signum, _frame):
        if rig.stop_reason is None:
            rig.stop_reason = signal.Signals(signum).name

    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, on_signal)
    bus = (f'udp_multicast {args.channel} port {args.port} (interface-local: stays on this '
           'host)' if args.interface == 'udp_multicast' else f'socketcan {args.channel}')
    mode = 'free_run (lockstep, use_sim_time)' if args.free_run else 'timer'
    rig.say(f'CAN {bus}; controller {mode} at {args.rate:g} Hz; ROS domain '
            f'{env.get("ROS_DOMAIN_ID", "0 (default)")}')
    commands = _commands(args, bag)
    failed = None
    try:
        rig.open_probe()
        for name in NODES:
            if name == 'plant' and args.hardware:
                continue
            if rig.stop_reason is not None:
                break
            child = rig.start(name, commands[name])
            extra = f': bag {bag}' if name == 'recorder' else ''
            rig.say(f'started {name} (pid {child.pid}, {commands[name][0]}){extra}')
            if rig.wait_spinning(name) is None:
                break
            if name == 'controller' and not rig.bring_up_controller():
                break
        if rig.stop_reason is None:
            rig.say('running: ' + (f'stops after {args.duration:g} s' if args.duration
                                   else 'Ctrl-C stops'))
            rig.run_until_stopped()
    except RigFailed as exc:
        failed = str(exc)
        rig.say(f'failed: {failed}', sys.stderr)
    finally:
        # A second Ctrl-C while stopping only notes itself (on_signal): stopping goes on,
        # as cutting it short would leave the bag unclosed.
        if rig.stop_reason is not None and failed is None:
            rig.say(f'stopping ({rig.stop_reason})')
            rig.say_summary()
        codes = rig.stop_all()
        rig.close_probe()
    rig.say('stopped: ' + ', '.join(f'{name} {describe_exit(codes[name])}'
                                    for name in STOP_ORDER if name in codes))
    if 'recorder' in codes:
        closed = os.path.isfile(os.path.join(bag, 'metadata.yaml'))
        rig.say(f'bag {bag}' + ('' if closed else ' (not closed: no metadata.yaml)'))
    clean = failed is None and all(code == 0 for code in codes.values())
    return 0 if clean else 1


def main(argv=None):
    """Entry point of `tsic-rig` / `ros2 run tsic_ros rig`; the exit status."""
    return run_cli(PROG, lambda: run(parse_args(sys.argv[1:] if argv is None else argv)))


if __name__ == '__main__':
    sys.exit(main())
