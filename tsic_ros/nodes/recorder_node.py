"""ROS 2 node `recorder`: records topics as received into a rosbag2 bag (MCAP storage).

Subscriptions are raw (the serialized CDR bytes are written as they came, no re-encoding)
with reliable QoS and keep-all history (unless a publisher offers only best effort). The
messages are not taken by the executor, which delivers only ~7 000 msgs/s to a subscription
on these machines (SPEC §9): a recording thread waits on its own wait set and takes every
message available from each ready subscription in a loop. The executor (main thread) serves
parameters, the /clock subscription when use_sim_time is set, and the discovery timer.

Log time is the middleware's receive time (ns since the epoch), or the node clock with
use_sim_time; publish time is the message's header stamp when its type starts with a
std_msgs/Header, else the receive time; the MCAP sequence is the publication sequence
number. SIGINT/SIGTERM stop the recording: what the subscriptions still hold is taken and
written, then the bag is closed (summary, metadata).

Parameters (read-only, from the command line or config/recorder.yaml):
topics, record_diagnostics, output_dir, bag, max_bag_size_bytes, max_bag_duration_s,
compression, chunk_size_bytes, chunk_max_duration_s, qos_depth.
"""

import datetime
import importlib
import os
import struct
import sys
import threading
import time

import rclpy
from rcl_interfaces.msg import (
    FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType)
from rclpy.guard_condition import GuardCondition
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from tsic_ros import topics
from tsic_ros.bag.writer import (
    COMPRESSIONS, DEFAULT_CHUNK_SIZE, BagWriter, starts_with_header)
from tsic_ros.console import run_cli
from tsic_ros.exceptions import ConfigError, TsicError
from tsic_ros.nodes import late_log, ros_params
from tsic_ros.nodes.taken_group import TakenDirectly

NODE_NAME = 'recorder'
DEFAULT_TOPICS = list(topics.RECORDED)
# The contract's types: these topics are subscribed at once, before any publisher shows up,
# so that the first messages are recorded too. Other topics wait for discovery.
KNOWN_TYPES = {
    topics.JOINT_STATES: 'sensor_msgs/msg/JointState',
    topics.TORQUE_SENSOR: 'geometry_msgs/msg/WrenchStamped',
    topics.EXTERNAL_TORQUE: 'geometry_msgs/msg/WrenchStamped',
    topics.CONTROLLER_STATE: 'sensor_msgs/msg/JointState',
    topics.GROUND_TRUTH: 'sensor_msgs/msg/JointState',
    topics.DIAGNOSTICS: 'diagnostic_msgs/msg/DiagnosticArray',
}
DISCOVERY_PERIOD_S = 0.5
WAIT_TIMEOUT_NS = 200_000_000  # the recording thread wakes at least this often (ns)
# Below this a file holds little more than its header, schemas and summary.
MIN_SPLIT_SIZE = 64 * 1024
_MAX_INT = 2 ** 62
_STAMP_LE = struct.Struct('<iI')
_STAMP_BE = struct.Struct('>iI')


def _descriptor(description, kind, *, integer=None, floating=None):
    desc = ParameterDescriptor(description=description, type=kind, read_only=True)
    if integer is not None:
        desc.integer_range = [IntegerRange(from_value=integer[0], to_value=integer[1], step=0)]
    if floating is not None:
        desc.floating_point_range = [FloatingPointRange(
            from_value=floating[0], to_value=floating[1], step=0.0)]
    return desc


def _message_class(type_name):
    package, _, name = type_name.split('/')
    return getattr(importlib.import_module(f'{package}.msg'), name)


class _Recording:
    """One recorded topic: its subscription and how to stamp its messages."""

    __slots__ = ('topic', 'type', 'sub', 'has_header', 'added')

    def __init__(self, topic, type_name, sub, has_header):
        self.topic = topic
        self.type = type_name
        self.sub = sub
        self.has_header = has_header
        self.added = False


class RecorderNode(Node):
    """Records topics into a bag; see the module doc. Raises ConfigError/BagError at start."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self._declare_parameters()
        cfg = self._read_config()
        self._use_sim_time = bool(self.get_parameter('use_sim_time').value)
        self._qos_depth = cfg['qos_depth']
        self._writer = BagWriter(
            cfg['bag_path'], compression=cfg['compression'],
            chunk_size=cfg['chunk_size_bytes'],
            chunk_max_duration_s=cfg['chunk_max_duration_s'],
            max_bag_size_bytes=cfg['max_bag_size_bytes'],
            max_bag_duration_s=cfg['max_bag_duration_s'],
            custom_data={'recorder': 'tsic_ros'})
        self.bag_path = self._writer.path
        self._group = TakenDirectly()
        self._lock = threading.Lock()  # guards _recordings between the two threads
        self._recordings = []
        self._pending = []  # topics waiting for a publisher to tell their type
        self._stop = threading.Event()
        self._closed = False
        self._error = None
        self._started = time.monotonic()
        self._wake = GuardCondition(None, None, context=self.context)
        for topic in cfg['topics']:
            type_name = KNOWN_TYPES.get(topic)
            if type_name is None:
                self._pending.append(topic)
            else:
                self._subscribe(topic, type_name)
        self._discovery = self.create_timer(DISCOVERY_PERIOD_S, self._discover) \
            if self._pending else None
        self._thread = threading.Thread(target=self._record_loop, name='recorder-take',
                                        daemon=True)
        self._thread.start()
        self.get_logger().info(
            f'recording {", ".join(cfg["topics"])} to {self.bag_path} '
            f'(compression {cfg["compression"]})')

    # --- parameters ------------------------------------------------------------------------

    def _declare_parameters(self):
        with ros_params.parameter_errors():  # out of range, wrong type: say which, in a line
            self._declare_all()

    def _declare_all(self):
        string, integer, double = (ParameterType.PARAMETER_STRING,
                                   ParameterType.PARAMETER_INTEGER,
                                   ParameterType.PARAMETER_DOUBLE)
        self.declare_parameter('topics', list(DEFAULT_TOPICS), _descriptor(
            'Topics to record (absolute or relative names).',
            ParameterType.PARAMETER_STRING_ARRAY))
        self.declare_parameter('record_diagnostics', False, _descriptor(
            'Also record /diagnostics.', ParameterType.PARAMETER_BOOL))
        self.declare_parameter('output_dir', 'runs/', _descriptor(
            'Directory in which a bag named by the start time is created, unless bag is '
            'set.', string))
        self.declare_parameter('bag', '', _descriptor(
            'Bag directory to create (overrides output_dir; must not exist).', string))
        self.declare_parameter('max_bag_size_bytes', 0, _descriptor(
            f'Split into a new .mcap file before this size in bytes (0 = off, else at '
            f'least {MIN_SPLIT_SIZE}).', integer,
            integer=(0, _MAX_INT)))
        self.declare_parameter('max_bag_duration_s', 0.0, _descriptor(
            'Split into a new .mcap file after this many seconds of messages (0 = off).',
            double, floating=(0.0, 1.0e7)))
        self.declare_parameter('compression', 'zstd', _descriptor(
            "Chunk compression: 'zstd', 'lz4' or 'none'.", string))
        self.declare_parameter('chunk_size_bytes', DEFAULT_CHUNK_SIZE, _descriptor(
            'Uncompressed MCAP chunk size in bytes; a crash loses at most the open chunk.',
            integer, integer=(1024, 2 ** 31)))
        self.declare_parameter('chunk_max_duration_s', 2.0, _descriptor(
            'Close a chunk at the latest this many seconds after its first message '
            '(bounds what a crash loses on slow topics; 0 = by size only).', double,
            floating=(0.0, 3600.0)))
        self.declare_parameter('qos_depth', 0, _descriptor(
            'Subscription history depth; 0 = keep all (nothing dropped while the '
            'recorder keeps up).', integer, integer=(0, 1_000_000)))

    def _read_config(self):
        get = self.get_parameter
        compression = get('compression').value
        if compression not in COMPRESSIONS:
            raise ConfigError(f"parameter compression: {compression!r} is not one of "
                              f"{', '.join(sorted(COMPRESSIONS))}")
        recorded = []
        for name in list(get('topics').value or []) + (
                [topics.DIAGNOSTICS] if get('record_diagnostics').value else []):
            try:
                resolved = self.resolve_topic_name(str(name))
            except Exception:
                raise ConfigError(f'parameter topics: {name!r} is not a valid topic name') \
                    from None
            if resolved not in recorded:
                recorded.append(resolved)
        if not recorded:
            raise ConfigError('parameter topics: no topic to record')
        max_size = int(get('max_bag_size_bytes').value)
        if 0 < max_size < MIN_SPLIT_SIZE:
            raise ConfigError(f'parameter max_bag_size_bytes: {max_size} is below '
                              f'{MIN_SPLIT_SIZE} (0 = no split)')
        bag = get('bag').value
        if bag:
            bag_path = bag
        else:
            stamp = datetime.datetime.now().strftime('%Y_%m_%d-%H_%M_%S')
            bag_path = os.path.join(get('output_dir').value or '.', stamp)
            suffix = 1
            while os.path.exists(bag_path):
                bag_path = os.path.join(get('output_dir').value or '.', f'{stamp}_{suffix}')
                suffix += 1
        return {
            'topics': recorded,
            'bag_path': bag_path,
            'compression': compression,
            'max_bag_size_bytes': max_size,
            'max_bag_duration_s': float(get('max_bag_duration_s').value),
            'chunk_size_bytes': int(get('chunk_size_bytes').value),
            'chunk_max_duration_s': float(get('chunk_max_duration_s').value),
            'qos_depth': int(get('qos_depth').value),
        }

    # --- subscriptions ---------------------------------------------------------------------

    def _qos_for(self, topic):
        """Reliable keep-all, unless a publisher offers less (rosbag2's adaptation)."""
        if self._qos_depth:
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=self._qos_depth)
        else:
            qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1)
        offers = [i.qos_profile for i in self.get_publishers_info_by_topic(topic)]
        best_effort = any(q.reliability == ReliabilityPolicy.BEST_EFFORT for q in offers)
        qos.reliability = ReliabilityPolicy.BEST_EFFORT if best_effort \
            else ReliabilityPolicy.RELIABLE
        latched = bool(offers) and all(
            q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offers)
        qos.durability = DurabilityPolicy.TRANSIENT_LOCAL if latched \
            else DurabilityPolicy.VOLATILE
        if best_effort:
            self.get_logger().warning(f'{topic}: a publisher is best effort; recording best '
                                      'effort, messages can be lost')
        return qos

    def _subscribe(self, topic, type_name):
        msg_type = _message_class(type_name)
        sub = self.create_subscription(msg_type, topic, _never_called, self._qos_for(topic),
                                       callback_group=self._group, raw=True)
        # The name as remapped (--ros-args -r) is the one the data is on, and is recorded.
        recording = _Recording(sub.topic_name, type_name, sub, starts_with_header(type_name))
        with self._lock:
            self._recordings.append(recording)
        self._wake.trigger()

    def _discover(self):
        """Subscribe to the pending topics whose type the graph now tells."""
        types = dict(self.get_topic_names_and_types())
        for topic in list(self._pending):
            names = types.get(topic)
            if not names:
                continue
            if len(names) > 1:
                self.get_logger().warning(f'{topic}: several types {names}, recording '
                                          f'{names[0]}')
            try:
                self._subscribe(topic, names[0])
            except (ImportError, AttributeError, ValueError, TsicError) as err:
                self.get_logger().error(f'{topic}: cannot record type {names[0]}: {err}')
            self._pending.remove(topic)
        if not self._pending and self._discovery is not None:
            self._discovery.cancel()

    # --- the recording thread --------------------------------------------------------------

    def _record_loop(self):
        try:
            wait_set = None
            size = -1
            while not self._stop.is_set():
                with self._lock:
                    recordings = list(self._recordings)
                if len(recordings) != size:
                    size = len(recordings)
                    wait_set = _rclpy.WaitSet(size, 1, 0, 0, 0, 0, self.context.handle)
                wait_set.clear_entities()
                for rec in recordings:
                    wait_set.add_subscription(rec.sub.handle)
                wait_set.add_guard_condition(self._wake.handle)
                try:
                    wait_set.wait(WAIT_TIMEOUT_NS)
                except Exception:  # context shut down under us: stop and drain
                    if not rclpy.ok(context=self.context):
                        break
                    raise
                ready = wait_set.get_ready_entities('subscription')
                if ready:
                    ready = set(ready)
                    for rec in recordings:
                        if rec.sub.handle.pointer in ready:
                            self._take_all(rec)
                self._writer.poll()
        except Exception as err:  # disk full, ...: stop the node rather than record nothing
            self._error = err
            self.get_logger().fatal(f'recording failed: {err.__class__.__name__}: {err}')
            self.context.try_shutdown()

    def _take_all(self, rec):
        """Write every message the subscription holds now. Returns how many."""
        handle = rec.sub.handle
        msg_type = rec.sub.msg_type
        write = self._writer.write
        topic = rec.topic
        clock_ns = self.get_clock().now().nanoseconds if self._use_sim_time else None
        taken = 0
        with handle:
            while True:
                got = handle.take_message(msg_type, True)
                if got is None:
                    return taken
                data, info = got
                if not rec.added:
                    self._add_topic(rec)
                received = info.get('received_timestamp') or time.time_ns()
                stamp = 0
                if rec.has_header and len(data) >= 12:
                    sec, nsec = (_STAMP_LE if data[1] else _STAMP_BE).unpack_from(data, 4)
                    if sec >= 0:
                        stamp = sec * 1_000_000_000 + nsec
                if clock_ns is None:
                    log_time = received
                else:  # simulated time (the stamp stands in until the first /clock)
                    log_time = clock_ns or stamp or received
                write(topic, data, log_time, stamp or log_time,
                      (info.get('publication_sequence_number') or 0) & 0xFFFFFFFF)
                taken += 1

    def _add_topic(self, rec):
        # At the first message the publishers are known: record what they offer.
        try:
            infos = self.get_publishers_info_by_topic(rec.topic)
        except Exception:  # the context is shut down already (draining after a signal)
            infos = []
        type_hash = next((str(i.topic_type_hash) for i in infos
                          if i.topic_type == rec.type and str(i.topic_type_hash)), None)
        self._writer.add_topic(rec.topic, rec.type,
                               offered_qos_profiles=[i.qos_profile for i in infos],
                               type_hash=type_hash)
        rec.added = True

    # --- stopping --------------------------------------------------------------------------

    @property
    def error(self):
        """The exception that stopped the recording thread, or None."""
        return self._error

    def close(self):
        """Stop the recording thread, write what the subscriptions still hold, close the bag.

        Safe to call more than once.
        """
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        try:
            self._wake.trigger()
        except Exception:  # already destroyed with the context: the thread times out
            pass
        self._thread.join()
        if self._error is None:
            with self._lock:
                recordings = list(self._recordings)
            # Messages received before the stop but not taken yet belong to the recording.
            for rec in recordings:
                self._take_all(rec)
        try:
            self._writer.close()
        except Exception as err:
            if self._error is None:
                raise
            # The recording already failed (and said so): the bag stays as a crash leaves it.
            late_log.log(self, 'error', f'cannot close {self.bag_path}: {err}')
            return
        seconds = time.monotonic() - self._started
        counts = self._writer.topic_counts
        text = (f'wrote {self._writer.message_count} messages in {seconds:.1f} s to '
                f'{self.bag_path} ({", ".join(f"{t}: {n}" for t, n in counts.items()) or "none"})')
        late_log.log(self, 'info', text)

    def destroy_node(self):
        self.close()
        super().destroy_node()


def _never_called(_msg):
    """Callback of the raw subscriptions; the executor never runs it (see TakenDirectly)."""


def main(args=None):
    """Entry point of `tsic-recorder` / `ros2 run tsic_ros recorder`; returns the exit code
    (2 on bad input, 1 if writing failed)."""
    return run_cli(NODE_NAME, _spin, args)


def _spin(args):
    node = ros_params.spin_node(RecorderNode, args)
    return 1 if node is not None and node.error is not None else 0


if __name__ == '__main__':
    sys.exit(main())
