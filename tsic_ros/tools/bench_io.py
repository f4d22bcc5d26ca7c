"""I/O figures of `tsic-bench`: recording throughput and offline-analysis throughput.

Recorder: `tsic-recorder --ros-args -p bag:=PATH` runs as a subprocess; a publisher in a
second process (``python -m tsic_ros.tools.bench_io publish CONFIG``) publishes the
controller's four topics with the controller node's QoS (reliable, depth 1000), in stages
of increasing rate paced by absolute deadlines, with a pause after each stage so that the
recorder can catch up. Every message carries its stage in its header stamp (sec = stage + 1,
nanosec = cycle), so that the bag, read back with `BagReader`, tells what each stage lost.
The figure is the highest rate a stage was offered with nothing lost (its nominal rate
where the publisher kept within 0.1 % of it, else what it achieved: :func:`lossless_rate`).

Analysis: a bag of the five topics the recorder records by default at 1 kHz each (the
controller's four + the plant's ground truth), written with `BagWriter` from serialized
messages (templates serialized once by rclpy, values patched in), its values a simulated
closed-loop run tiled over the duration; then `tsic-analyze --json BAG` as a subprocess,
its wall time and its own peak RSS (`os.wait4`: this child's rusage, not the largest of all
children).
"""

import json
import math
import os
import shutil
import signal
import struct
import subprocess
import sys
import time

from tsic_ros import topics

# What the publisher stands in for: the controller's four topics.
PUBLISHED = (topics.JOINT_STATES, topics.TORQUE_SENSOR, topics.EXTERNAL_TORQUE,
             topics.CONTROLLER_STATE)
T0_NS = 1_700_000_000 * 1_000_000_000
# A stage whose publisher came this close to its nominal rate was offered that rate.
PACING_TOLERANCE = 0.001
_STAMP = struct.Struct('<iI')


def executable(name):
    """A console script of this environment (beside the running Python)."""
    path = os.path.join(os.path.dirname(sys.executable), name)
    if os.path.exists(path):
        return [path]
    entry = name.replace('tsic-', '')
    return [sys.executable, '-c', f'import sys; from tsic_ros import cli; sys.exit(cli.{entry}())']


# -- a child's own resource usage ---------------------------------------------------------

# ru_maxrss survives execve: a child forked from this (large, possibly mlockall'ed) process
# starts its life with our resident set, and os.wait4 on it would report ours. So each
# measured command is started by a small fresh Python, which waits for it and writes the
# command's own rusage to a file; SIGINT / SIGTERM sent to it are passed on.
_WRAPPER = r"""
import json, os, signal, subprocess, sys, time
out = sys.argv[1]
start = time.monotonic()
child = subprocess.Popen(sys.argv[2:])
for sig in (signal.SIGINT, signal.SIGTERM):
    signal.signal(sig, lambda s, f: child.send_signal(s))
_, status, ru = os.wait4(child.pid, 0)
child.returncode = os.waitstatus_to_exitcode(status)
with open(out, 'w') as f:
    json.dump({'code': child.returncode, 'wall_s': time.monotonic() - start,
               'maxrss_kb': ru.ru_maxrss, 'cpu_s': ru.ru_utime + ru.ru_stime}, f)
sys.exit(0)
"""


class Measured:
    """A command run under the rusage wrapper; `wait()` returns its own usage."""

    def __init__(self, command, usage_path, **popen_kwargs):
        self._usage_path = usage_path
        if os.path.exists(usage_path):
            os.remove(usage_path)
        self.proc = subprocess.Popen([sys.executable, '-c', _WRAPPER, usage_path] + command,
                                     **popen_kwargs)

    def send_signal(self, sig):
        self.proc.send_signal(sig)

    def wait(self, timeout=None):
        """{'code', 'wall_s', 'maxrss_kb', 'cpu_s'}; kills it after `timeout` seconds."""
        try:
            self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        try:
            with open(self._usage_path, encoding='utf-8') as f:
                return json.load(f)
        except (OSError, ValueError):
            return {'code': self.proc.returncode, 'wall_s': math.nan, 'maxrss_kb': 0,
                    'cpu_s': math.nan}


# -- serialized message templates ---------------------------------------------------------

def templates():
    """{topic: (type, MessageTemplate)} of the five recorded topics, built by the nodes'
    own message builders (the controller's SamplePublisher publishes the same way)."""
    from tsic_ros.nodes.messages import MessageTemplate, joint_state, labelled, wrench_z

    cs, gt = topics.CONTROLLER_STATE_LABELS, topics.GROUND_TRUTH_LABELS
    joint = 'tsic_joint'
    return {
        topics.JOINT_STATES: ('sensor_msgs/msg/JointState', MessageTemplate(
            lambda stamp, v: joint_state(stamp, joint, *v), 3, 987654.0)),
        topics.TORQUE_SENSOR: ('geometry_msgs/msg/WrenchStamped', MessageTemplate(
            lambda stamp, v: wrench_z(stamp, joint, v[0]), 1, 876543.0)),
        topics.EXTERNAL_TORQUE: ('geometry_msgs/msg/WrenchStamped', MessageTemplate(
            lambda stamp, v: wrench_z(stamp, joint, v[0]), 1, 765432.0)),
        topics.CONTROLLER_STATE: ('sensor_msgs/msg/JointState', MessageTemplate(
            lambda stamp, v: labelled(stamp, cs, v), len(cs), 654321.0)),
        topics.GROUND_TRUTH: ('sensor_msgs/msg/JointState', MessageTemplate(
            lambda stamp, v: labelled(stamp, gt, v), len(gt), 543210.0)),
    }


# -- recorder -----------------------------------------------------------------------------

def _publisher_main(config):
    """The publishing process: stages of paced publishing; prints their JSON on stdout."""
    import rclpy
    from geometry_msgs.msg import WrenchStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    rclpy.init()
    node = rclpy.create_node('tsic_bench_publisher')
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    kinds = {'sensor_msgs/msg/JointState': JointState,
             'geometry_msgs/msg/WrenchStamped': WrenchStamped}
    built = templates()
    pubs = []
    for topic in PUBLISHED:
        type_name, template = built[topic]
        pubs.append((node.create_publisher(kinds[type_name], topic, qos), template.buffer))
    deadline = time.monotonic() + config['match_timeout_s']
    while any(p.get_subscription_count() < 1 for p, _ in pubs):
        if time.monotonic() > deadline:
            print(json.dumps({'error': 'the recorder did not subscribe in time'}))
            return 3
        time.sleep(0.05)
    time.sleep(config['settle_s'])
    stages = []
    per_cycle = len(pubs)
    pack = _STAMP.pack_into
    monotonic = time.monotonic
    for index, rate in enumerate(config['rates']):
        cycle_hz = rate / per_cycle if rate > 0 else 0.0
        sec = index + 1
        k = 0
        start = monotonic()
        end = start + config['stage_s']
        while True:
            now = monotonic()
            if now >= end:
                break
            if cycle_hz:
                due = start + k / cycle_hz
                if due > now:
                    time.sleep(due - now)
                    continue
            for pub, buf in pubs:
                pack(buf, 4, sec, k)
                pub.publish(bytes(buf))
            k += 1
        elapsed = monotonic() - start
        stages.append({'target_msgs_per_s': rate, 'published': k * per_cycle,
                       'elapsed_s': elapsed})
        time.sleep(config['pause_s'])
    print(json.dumps({'stages': stages}))
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def _bag_counts_by_stage(path):
    from tsic_ros.bag.reader import BagReader

    counts = {}
    wanted = frozenset(PUBLISHED)
    reader = BagReader(path)
    for topic, _, data in reader.messages(raw=True):
        if topic in wanted and len(data) >= 12:
            sec = struct.unpack_from('<i' if data[1] else '>i', data, 4)[0]
            counts[sec] = counts.get(sec, 0) + 1
    return counts, list(reader.truncated)


def recorder_figures(workdir, rates, stage_s, pause_s, env, match_timeout_s=60.0):
    """Highest no-drop recording rate (msgs/s) and the stages behind it."""
    bag = os.path.join(workdir, 'recorder_bag')
    if os.path.exists(bag):
        shutil.rmtree(bag)
    log_path = os.path.join(workdir, 'recorder.log')
    config = {'rates': list(rates), 'stage_s': stage_s, 'pause_s': pause_s,
              'match_timeout_s': match_timeout_s, 'settle_s': 0.5}
    budget = match_timeout_s + len(rates) * (stage_s + pause_s) + 60.0
    with open(log_path, 'wb') as log:
        recorder = Measured(executable('tsic-recorder') + ['--ros-args', '-p', f'bag:={bag}'],
                            os.path.join(workdir, 'recorder.usage.json'), env=env,
                            stdout=log, stderr=subprocess.STDOUT)
        try:
            pub = subprocess.run([sys.executable, '-m', 'tsic_ros.tools.bench_io',
                                  'publish', json.dumps(config)], env=env,
                                 capture_output=True, timeout=budget)
            time.sleep(max(pause_s, 0.5))  # let the last messages reach the bag
        finally:
            recorder.send_signal(signal.SIGINT)
            usage = recorder.wait(timeout=60)
    lines = [line for line in pub.stdout.decode(errors='replace').splitlines()
             if line.startswith('{')]
    result = json.loads(lines[-1]) if lines else {}
    if 'stages' not in result:
        raise RuntimeError(f'publisher failed (exit {pub.returncode}): '
                           f'{result.get("error") or pub.stderr.decode(errors="replace")[-500:]}')
    counts, truncated = _bag_counts_by_stage(bag)
    stages = []
    for index, stage in enumerate(result['stages']):
        recorded = counts.get(index + 1, 0)
        achieved = stage['published'] / stage['elapsed_s'] if stage['elapsed_s'] > 0 else 0.0
        lost = stage['published'] - recorded
        stages.append({'target_msgs_per_s': stage['target_msgs_per_s'] or 'max',
                       'achieved_msgs_per_s': achieved, 'published': stage['published'],
                       'recorded': recorded, 'lost': lost})
    recorded = sum(counts.values())
    details = {'stages': stages, 'stage_s': stage_s, 'pause_s': pause_s,
               'recorder_exit_code': usage['code'], 'recorder_cpu_s': usage['cpu_s'],
               'recorder_peak_rss_mb': usage['maxrss_kb'] / 1024.0,
               'recorded_messages': recorded,
               'recorder_msgs_per_cpu_s': recorded / usage['cpu_s']
               if usage['cpu_s'] and usage['cpu_s'] > 0 else math.nan,
               'note': 'the recorder CPU time includes its start-up and idle waits',
               'truncated_files': truncated,
               'topics': list(PUBLISHED), 'publisher_qos': 'reliable, keep last 1000'}
    return lossless_rate(stages), details


def lossless_rate(stages):
    """The highest rate recorded without loss, msgs/s (0.0 when every stage lost some).

    A stage's nominal rate where its publisher kept within :data:`PACING_TOLERANCE` of it:
    the recorder was offered that rate and kept all of it, and the publisher's pacing
    falling 0.0015 % short is no shortfall of the recorder's. Its achieved rate otherwise,
    and for the unpaced stage (`'max'`).

    :param stages: as `recorder_figures` records them (`target_msgs_per_s`,
        `achieved_msgs_per_s`, `published`, `lost`)
    """
    best = 0.0
    for stage in stages:
        if stage['lost'] or not stage['published']:
            continue
        nominal, achieved = stage['target_msgs_per_s'], stage['achieved_msgs_per_s']
        paced = nominal != 'max' and achieved >= (1.0 - PACING_TOLERANCE) * nominal
        best = max(best, nominal if paced else achieved)
    return best


def publisher_entry(argv):
    if len(argv) != 2 or argv[0] != 'publish':
        print('usage: python -m tsic_ros.tools.bench_io publish CONFIG_JSON', file=sys.stderr)
        return 2
    return _publisher_main(json.loads(argv[1]))


# -- analysis -----------------------------------------------------------------------------

def _series(rate_hz):
    """One period of the benchmark's move, closed loop, sampled at `rate_hz`."""
    import numpy as np

    from tsic_ros.tools.bench_core import (MOVE_TIMES_S, PeriodicMove, controller_params,
                                              scenario)
    from tsic_ros.sim.simulate import simulate
    from tsic_ros.plant.params import PlantParams

    params = controller_params()
    decimate = max(1, int(round(1.0 / (rate_hz * params.ts_s))))
    dt = decimate * params.ts_s
    move = PeriodicMove()
    run = simulate(params, PlantParams(), scenario(), move, MOVE_TIMES_S[-1], decimate)
    omega_cmd = np.array([move.sample(t)[1] for t in run['t_s'].tolist()])
    omega_l = np.gradient(run['theta_l_rad'], dt)
    n = params.n
    cs = np.column_stack([run['theta_cmd_rad'], omega_cmd, run['theta_l_rad'],
                          run['theta_m_rad'], run['kf'], run['theta_c_rad'],
                          run['tau_dis_nm'], run['tau_bl_nm'], run['tau_ext_hat_nm'],
                          run['tau_m_nm'], run['collision'], np.zeros(len(run['t_s']))])
    gt = np.column_stack([run['theta_m_rad'], run['theta_l_rad'], omega_l,
                          run['tau_ext_true_nm'], run['tau_contact_nm'], run['tau_s_nm']])
    js = np.column_stack([run['theta_l_rad'], omega_l, n * run['tau_m_nm']])
    return {
        topics.JOINT_STATES: [tuple(r) for r in js.tolist()],
        topics.TORQUE_SENSOR: [(x,) for x in run['tau_sensor_nm'].tolist()],
        topics.EXTERNAL_TORQUE: [(x,) for x in run['tau_ext_hat_nm'].tolist()],
        topics.CONTROLLER_STATE: [tuple(r) for r in cs.tolist()],
        topics.GROUND_TRUTH: [tuple(r) for r in gt.tolist()],
    }


def generate_bag(path, duration_s, rate_hz=1000.0):
    """Write the analysis bag; returns (messages, seconds spent writing)."""
    from tsic_ros.bag.writer import BagWriter

    built = templates()
    series = _series(rate_hz)
    names = list(built)
    rows = [series[t] for t in names]
    renders = [built[t][1].render for t in names]
    period = len(rows[0])
    dt_ns = int(round(1e9 / rate_hz))
    cycles = int(round(duration_s * rate_hz))
    t0 = time.perf_counter()
    with BagWriter(path) as writer:
        for topic in names:
            writer.add_topic(topic, built[topic][0])
        write = writer.write
        jobs = list(zip(names, renders, rows))
        for k in range(cycles):
            stamp = T0_NS + k * dt_ns
            sec, nanosec = divmod(stamp, 1_000_000_000)
            log = stamp + 50_000
            j = k % period
            for topic, render, values in jobs:
                write(topic, render(sec, nanosec, values[j]), log, stamp, k & 0xFFFFFFFF)
        count = writer.message_count
    return count, time.perf_counter() - t0


def analyze_figures(workdir, duration_s, env, timeout_s=4 * 3600):
    """Throughput (msgs/s, wall) and peak RSS (MB) of `tsic-analyze --json` on the bag."""
    bag = os.path.join(workdir, f'analysis_bag_{duration_s:g}s')
    marker = os.path.join(workdir, f'.analysis_bag_{duration_s:g}s.json')
    reused = os.path.exists(marker) and os.path.isdir(bag)
    if reused:  # a kept --workdir: the same bag as last time
        with open(marker, encoding='utf-8') as f:
            messages, write_s = json.load(f)
    else:
        if os.path.exists(bag):
            shutil.rmtree(bag)
        messages, write_s = generate_bag(bag, duration_s)
        with open(marker, 'w', encoding='utf-8') as f:
            json.dump([messages, write_s], f)
    size = sum(os.path.getsize(os.path.join(bag, f)) for f in os.listdir(bag))
    out_path = os.path.join(workdir, 'analyze.json')
    err_path = os.path.join(workdir, 'analyze.err')
    with open(out_path, 'wb') as out, open(err_path, 'wb') as err:
        child = Measured(executable('tsic-analyze') + ['--json', bag],
                         os.path.join(workdir, 'analyze.usage.json'), env=env,
                         stdout=out, stderr=err)
        usage = child.wait(timeout=timeout_s)
    code, wall, cpu = usage['code'], usage['wall_s'], usage['cpu_s']
    with open(out_path, encoding='utf-8', errors='replace') as f:
        text = f.read()
    if code != 0:
        with open(err_path, encoding='utf-8', errors='replace') as f:
            raise RuntimeError(f'tsic-analyze exited {code}: {f.read()[-500:]}')
    result = json.loads(text)
    read = int(result.get('message_count', 0))
    details = {'bag_duration_s': duration_s, 'bag_messages': messages, 'bag_bytes': size,
               'bag_reused': reused, 'bag_topics_at_hz': 1000.0,
               'bag_write_msgs_per_s': messages / write_s if write_s > 0 else math.nan,
               'analyze_wall_s': wall, 'analyze_cpu_s': cpu,
               'analyze_msgs_per_cpu_s': read / cpu if cpu > 0 else math.nan,
               'messages_read': read, 'topics': sorted(result.get('message_counts', {}))}
    return read / wall if wall > 0 else 0.0, usage['maxrss_kb'] / 1024.0, details


if __name__ == '__main__':
    sys.exit(publisher_entry(sys.argv[1:]))
