"""ROS figures of `tsic-bench`: the nodes as `tsic-demo` and the vcan suite run them.

- `lockstep_ros_hz`: :class:`~tsic_ros.nodes.inprocess.InProcessRig` — the plant and
  controller nodes in one process on python-can's `virtual` bus, lockstep (`free_run`),
  the plant answering in the loop's thread, one SingleThreadedExecutor, `/clock`, every
  topic published — with `tsic-recorder` (a process of its own, bag in a temporary
  folder) subscribed. Loop cycles (`rig.cycles()`) per wall second, in blocks after a
  warm-up. The rig runs in a fresh Python process (``python -m tsic_ros.tools.bench_ros
  inprocess CONFIG``) whose environment carries the benchmark's ROS domain: InProcessRig
  takes its domain from the environment, and the benchmark's own is left as it is.
  Its profile: the CPU time of each thread of that process and of the recorder per cycle
  (`/proc/<pid>/task/<tid>/stat`), then a second window with cProfile (on each thread's
  CPU clock) in the loop thread and in the executor's thread.
- `lockstep_ros_2proc_hz`: `tsic-plant` and `tsic-controller` as two processes over
  python-can's `udp_multicast` interface (an interface-local IPv6 group derived from the
  pid, `ff11::7473:…`; never python-can's default group, whose packets leave the host),
  the controller in `free_run` with `use_sim_time`, and `tsic-recorder`, all started by a
  fresh Python process (``… two_process CONFIG``) that counts the plant's periods from
  `/clock` (each tick carries the simulated time, one period per SYNC) over wall-clock
  blocks. Its profile: each process's CPU time per cycle (`/proc/<pid>/stat`), its share
  of one core, and its busiest thread's share.
- `demo_s`: the wall time of the whole `tsic-demo --out TMP` (exit code 0 required), its
  phases from its progress lines, and the CPU time of the demo process and of its
  recorder processes.

Every child gets the benchmark's ROS domain and `ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`
(unless the user set a range) and is stopped with SIGINT, then killed after a timeout,
whatever happened.
"""

import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time

from tsic_ros import topics
from tsic_ros.tools.bench_core import percentile, spread

CLK_TCK = os.sysconf('SC_CLK_TCK') if hasattr(os, 'sysconf') else 100
MODULE = 'tsic_ros.tools.bench_ros'
STOP_TIMEOUT_S = 20.0  # SIGINT, then this long before SIGKILL


# -- processes ----------------------------------------------------------------------------

def _executable(name):
    from tsic_ros.tools.bench_io import executable
    return executable(name)


def stop(proc, timeout_s=STOP_TIMEOUT_S):
    """SIGINT, wait, then SIGKILL: the exit code (None if it was never started)."""
    if proc is None:
        return None
    if proc.poll() is None:
        try:
            proc.send_signal(signal.SIGINT)
            return proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
        except OSError:
            pass
    return proc.wait()


class Children:
    """Child processes started with their output in log files, stopped in reverse order."""

    def __init__(self, logdir, env=None):
        self.logdir = logdir
        self.env = env
        self.procs = []   # (name, Popen, log file)
        self.codes = {}

    def start(self, name, command):
        log = open(os.path.join(self.logdir, f'{name}.log'), 'wb')  # noqa: SIM115
        proc = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=log,
                                stderr=subprocess.STDOUT, env=self.env)
        self.procs.append((name, proc, log))
        return proc

    def check(self):
        """Raise if a child has exited (it should be running)."""
        for name, proc, _ in self.procs:
            if proc.poll() is not None:
                raise RuntimeError(f'{name} exited with {proc.returncode}: '
                                   f'{self.tail(name)}')

    def tail(self, name, chars=1500):
        try:
            with open(os.path.join(self.logdir, f'{name}.log'), 'rb') as f:
                return f.read().decode('utf-8', 'replace')[-chars:]
        except OSError:
            return ''

    def stop(self, name):
        for entry in list(self.procs):
            if entry[0] == name:
                self._stop(entry)

    def _stop(self, entry):
        name, proc, log = entry
        self.codes[name] = stop(proc)
        log.close()
        self.procs.remove(entry)

    def stop_all(self):
        for entry in reversed(list(self.procs)):
            self._stop(entry)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop_all()


def _wait(condition, timeout_s, what, children=None, step_s=0.02):
    deadline = time.monotonic() + timeout_s
    while not condition():
        if children is not None:
            children.check()
        if time.monotonic() > deadline:
            raise TimeoutError(f'timed out after {timeout_s:g} s waiting for {what}')
        time.sleep(step_s)


# -- CPU accounting from /proc ------------------------------------------------------------

def stat_fields(path):
    """The fields of a /proc/<pid>[/task/<tid>]/stat after its `(comm)`, from `state` on
    (None if gone): comm may hold spaces and parentheses, so it is cut at the last ')'."""
    try:
        with open(path, encoding='ascii', errors='replace') as f:
            data = f.read()
    except OSError:
        return None
    return data[data.rindex(')') + 2:].split()


def _stat_cpu_s(path):
    """utime + stime of a /proc/<pid>[/task/<tid>]/stat, s (None if gone)."""
    fields = stat_fields(path)
    if fields is None:
        return None
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def process_cpu_s(pid):
    return _stat_cpu_s(f'/proc/{pid}/stat')


def thread_cpu_s(pid):
    """{tid: CPU s} of every thread of `pid`."""
    try:
        tids = os.listdir(f'/proc/{pid}/task')
    except OSError:
        return {}
    out = {}
    for tid in tids:
        value = _stat_cpu_s(f'/proc/{pid}/task/{tid}/stat')
        if value is not None:
            out[int(tid)] = value
    return out


def host_cpu():
    """The aggregate line of /proc/stat (ticks), or None."""
    try:
        with open('/proc/stat', encoding='ascii') as f:
            return [int(x) for x in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None


def host_window(before, after):
    """Busy and steal shares of all CPUs between two :func:`host_cpu` samples, %."""
    if not before or not after or len(before) < 8:
        return {}
    delta = [b - a for a, b in zip(before, after)]
    total = sum(delta[:8]) or 1
    idle = delta[3] + delta[4]
    out = {'busy_pct': 100.0 * (total - idle) / total, 'steal_pct': 100.0 * delta[7] / total}
    try:
        out['loadavg'] = list(os.getloadavg())
    except OSError:
        pass
    return out


class CpuWindow:
    """CPU time of processes and of their threads over a window (`start` … `stop`)."""

    def __init__(self, pids):
        self.pids = dict(pids)   # name -> pid
        self.start()

    def _sample(self):
        procs = {name: process_cpu_s(pid) for name, pid in self.pids.items()}
        tasks = {}
        for name, pid in self.pids.items():
            tasks[name] = thread_cpu_s(pid)
        return time.monotonic(), procs, tasks, host_cpu()

    def start(self):
        self._a = self._sample()

    def stop(self):
        self._b = self._sample()

    @property
    def wall_s(self):
        return self._b[0] - self._a[0]

    def process_s(self, name):
        a, b = self._a[1].get(name), self._b[1].get(name)
        return None if a is None or b is None else b - a

    def threads_s(self, name):
        """{tid: CPU s in the window} of process `name`'s threads (alive at both ends)."""
        a, b = self._a[2].get(name, {}), self._b[2].get(name, {})
        return {tid: b[tid] - a[tid] for tid in b if tid in a}

    def host(self):
        return host_window(self._a[3], self._b[3])

    def split(self, cycles):
        """{process: {cpu_s, cpu_us_per_cycle, core_pct, busiest_thread_pct}}."""
        out = {}
        wall = self.wall_s or 1e-9
        for name in self.pids:
            cpu = self.process_s(name)
            if cpu is None:
                out[name] = None
                continue
            threads = self.threads_s(name)
            out[name] = {'cpu_s': cpu,
                         'cpu_us_per_cycle': 1e6 * cpu / cycles if cycles else None,
                         'core_pct': 100.0 * cpu / wall,
                         'busiest_thread_pct': 100.0 * max(threads.values(), default=0.0)
                         / wall,
                         'threads': len(threads)}
        return out


def _rates(samples):
    """Block rates (Hz) from [(wall s, count)] samples taken at block boundaries."""
    rates = []
    for (t0, c0), (t1, c1) in zip(samples, samples[1:]):
        if t1 > t0:
            rates.append((c1 - c0) / (t1 - t0))
    return rates


def _figure(rates):
    return spread(rates, rate=True)


def _summary(values):
    if not values:
        return None
    return {'median': percentile(values, 0.5), 'min': min(values), 'max': max(values),
            'n': len(values)}


# -- profiling in the node's own threads -----------------------------------------------------

class ThreadProfiler:
    """cProfile inside a thread that is already running, entered through a method it calls
    again and again (`obj.name`, patched on the instance): the profiler is enabled in that
    thread at its first call after :meth:`start` and disabled at its first call after
    :meth:`stop`. Times are the thread's CPU time (`time.thread_time_ns`)."""

    def __init__(self, obj, name):
        import cProfile

        self.profile = cProfile.Profile(time.thread_time_ns, 1e-9)
        self.calls = 0
        self._obj, self._name = obj, name
        self._want = False
        self._on = False
        self._done = threading.Event()
        inner = getattr(obj, name)

        def wrapper(*args, **kwargs):
            if self._want != self._on:
                if self._want:
                    self.profile.enable()
                else:
                    self.profile.disable()
                    self._done.set()
                self._on = self._want
            if self._on:
                self.calls += 1
            return inner(*args, **kwargs)

        setattr(obj, name, wrapper)

    def start(self):
        self._want = True

    def stop(self, timeout_s=5.0):
        """Ask the thread to disable the profiler; True once it did."""
        self._want = False
        if not self._on:
            return True
        return self._done.wait(timeout_s)

    def restore(self):
        try:
            delattr(self._obj, self._name)
        except AttributeError:
            pass


def _profile_top(profile, per, n=12):
    from tsic_ros.tools.bench_core import _top
    return _top(profile, max(1, per), n=n)


# -- lockstep_ros_hz: the in-process rig, in a child process ---------------------------------

def _inprocess_main(config):
    """The child of :func:`inprocess_figures`: the rig, the recorder, the measurement."""
    from tsic_ros.nodes.inprocess import InProcessRig

    out = {}
    logdir = config['logdir']
    me = os.getpid()
    with Children(logdir) as children:
        recorder = children.start('recorder_1proc', _executable('tsic-recorder') + [
            '--ros-args', '-p', f'bag:={os.path.join(logdir, "bag_1proc")}',
            '-p', 'use_sim_time:=true', '--log-level', 'warn'])
        t_start = time.monotonic()
        rig = InProcessRig()
        try:
            rig.wait_running(config['start_timeout_s'])
            node = rig.controller
            _wait(lambda: node.count_subscribers(topics.CONTROLLER_STATE) > 0,
                  config['start_timeout_s'], 'the recorder to subscribe', children)
            out['startup_s'] = time.monotonic() - t_start
            time.sleep(config['warmup_s'])
            children.check()
            # Which thread is which: the loop, the executor's, this one; the rest are
            # native (Fast DDS, rcl logging).
            names = {}
            for thread in threading.enumerate():
                if thread.native_id is None:
                    continue
                if thread.name == 'tsic-control-loop':
                    names[thread.native_id] = 'loop_thread'
                elif thread is threading.main_thread():
                    names[thread.native_id] = 'main_thread'
                elif '(spin)' in thread.name:  # InProcessRig's executor thread
                    names[thread.native_id] = 'executor_thread'
                else:
                    names[thread.native_id] = 'other_python_threads'
            window = CpuWindow({'rig': me, 'recorder': recorder.pid})
            sim0, c0 = rig.sim_time_s(), rig.cycles()
            samples = [(time.perf_counter(), c0)]
            for _ in range(config['blocks']):
                time.sleep(config['block_s'])
                samples.append((time.perf_counter(), rig.cycles()))
            window.stop()
            cycles = samples[-1][1] - c0
            rates = _rates(samples)
            out['rates_hz'] = rates
            out['cycles'] = cycles
            out['wall_s'] = samples[-1][0] - samples[0][0]
            out['sim_s'] = rig.sim_time_s() - sim0
            out['host'] = window.host()
            out['cpu'] = window.split(cycles)
            threads = {}
            for tid, cpu in window.threads_s('rig').items():
                key = names.get(tid, 'native_threads')
                threads[key] = threads.get(key, 0.0) + cpu
            out['threads_cpu_us_per_cycle'] = {
                k: 1e6 * v / cycles if cycles else None for k, v in sorted(threads.items())}
            out['threads_core_pct'] = {k: 100.0 * v / window.wall_s
                                       for k, v in sorted(threads.items())}
            loop_cpu = threads.get('loop_thread')
            out['loop_cpu_bound_hz'] = cycles / loop_cpu if loop_cpu else None
            if config['profile_s'] > 0:
                out['profile'] = _profile_rig(rig, config['profile_s'])
            children.check()
            loop = rig.loop
            out['missed_feedback'] = loop.stats.missed_feedback
            out['controller_fault'] = loop.faulted
            out['fault_reason'] = loop.fault_reason
            out['recorder_subscribed'] = node.count_subscribers(topics.CONTROLLER_STATE)
        finally:
            rig.close()
        children.stop('recorder_1proc')
        out['recorder_exit_code'] = children.codes.get('recorder_1proc')
    return out


def _profile_rig(rig, seconds):
    """cProfile of the loop thread and of the executor's thread for `seconds`."""
    loop_prof = ThreadProfiler(rig.loop, 'run_cycle')
    exec_prof = ThreadProfiler(rig.executor, 'spin_once')
    try:
        c0 = rig.cycles()
        t0 = time.perf_counter()
        loop_prof.start()
        exec_prof.start()
        time.sleep(seconds)
        loop_stopped = loop_prof.stop()
        exec_stopped = exec_prof.stop(1.0)
        cycles = rig.cycles() - c0
        wall = time.perf_counter() - t0
    finally:
        loop_prof.restore()
        exec_prof.restore()
    out = {'cycles': cycles, 'rate_hz_under_profiler': cycles / wall if wall > 0 else None}
    if loop_stopped and loop_prof.calls:
        out['loop_thread'] = _profile_top(loop_prof.profile, loop_prof.calls, n=20)
    if exec_stopped and exec_prof.calls:
        # Per loop cycle, so that the two profiles add up to one cycle's cost.
        prof = _profile_top(exec_prof.profile, cycles)
        prof['spin_once_calls'] = exec_prof.calls
        out['executor_thread'] = prof
    return out


# -- lockstep_ros_2proc_hz: plant and controller processes over udp_multicast ----------------

def _two_process_main(config):
    """The child of :func:`two_process_figures`: three node processes and a probe."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rosgraph_msgs.msg import Clock

    from tsic_ros.config import package_share_dir
    from tsic_ros.tools.rig import free_port, multicast_group

    logdir = config['logdir']
    share = package_share_dir()
    group = config.get('channel') or multicast_group()
    node_id = config['node_id']
    can = ['-p', 'can.interface:=udp_multicast', '-p', f'can.channel:={group}',
           '-p', f'can.port:={free_port()}', '-p', f'can.node_id:={node_id}']
    rate_hz = 1000.0  # set on both command lines: one /clock period is one cycle
    out = {'channel': group, 'node_id': node_id, 'rate_hz': rate_hz}
    context = rclpy.Context()
    rclpy.init(context=context)
    probe = rclpy.create_node('tsic_bench_probe', context=context)
    last = {'clock': None, 'diag': None, 'diag_at': None}

    def on_clock(msg):
        last['clock'] = (time.perf_counter(), msg.clock.sec * 1_000_000_000 + msg.clock.nanosec)

    def on_diag(msg):
        for status in msg.status:
            if status.name.endswith(': controller'):
                last['diag'] = {kv.key: kv.value for kv in status.values}
                last['diag_level'] = int.from_bytes(status.level, 'little') \
                    if isinstance(status.level, bytes) else int(status.level)
                last['diag_at'] = time.perf_counter()

    probe.create_subscription(Clock, topics.CLOCK, on_clock, 100)
    probe.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, on_diag, 10)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(probe)

    def spin_until(condition, timeout_s, what, children):
        deadline = time.monotonic() + timeout_s
        while not condition():
            children.check()
            if time.monotonic() > deadline:
                raise TimeoutError(f'timed out after {timeout_s:g} s waiting for {what}')
            executor.spin_once(0.02)

    def spin_for(seconds):
        end = time.perf_counter() + seconds
        while True:
            left = end - time.perf_counter()
            if left <= 0:
                return
            executor.spin_once(min(left, 0.05))

    try:
        with Children(logdir) as children:
            t_start = time.monotonic()
            plant = children.start('plant', _executable('tsic-plant') + [
                '--ros-args', '--params-file', os.path.join(share, 'config', 'plant.yaml'),
                *can, '-p', f'rate_hz:={rate_hz}', '--log-level', 'warn'])
            spin_until(lambda: probe.count_publishers(topics.CLOCK) > 0,
                       config['start_timeout_s'], 'the plant', children)
            recorder = children.start('recorder_2proc', _executable('tsic-recorder') + [
                '--ros-args', '-p', f'bag:={os.path.join(logdir, "bag_2proc")}',
                '-p', 'use_sim_time:=true', '--log-level', 'warn'])
            spin_until(lambda: probe.count_subscribers(topics.CONTROLLER_STATE) > 0,
                       config['start_timeout_s'], 'the recorder to subscribe', children)
            controller = children.start('controller', _executable('tsic-controller') + [
                '--ros-args', '--params-file',
                os.path.join(share, 'config', 'controller.yaml'), *can,
                '-p', f'loop.rate_hz:={rate_hz}', '-p', 'loop.mode:=free_run',
                '-p', 'loop.realtime:=false',
                '-p', 'use_sim_time:=true', '--log-level', 'warn'])
            # Running: the simulated clock moves (each tick is 10 periods).
            spin_until(lambda: last['clock'] is not None and last['clock'][1] > 0.02e9,
                       config['start_timeout_s'], 'the loop to run', children)
            out['startup_s'] = time.monotonic() - t_start
            spin_for(config['warmup_s'])
            children.check()
            window = CpuWindow({'plant': plant.pid, 'controller': controller.pid,
                                'recorder': recorder.pid, 'bench_probe': os.getpid()})
            samples = [last['clock']]
            for _ in range(config['blocks']):
                spin_for(config['block_s'])
                samples.append(last['clock'])
            window.stop()
            periods = [(t, ns * 1e-9 * rate_hz) for t, ns in samples]
            rates = _rates(periods)
            cycles = int(round(periods[-1][1] - periods[0][1]))
            out['rates_hz'] = rates
            out['cycles'] = cycles
            out['wall_s'] = periods[-1][0] - periods[0][0]
            out['host'] = window.host()
            out['cpu'] = window.split(cycles)
            out['stalled_blocks'] = sum(1 for r in rates if r <= 0)
            children.check()
            out['controller_diagnostics'] = last['diag']
            out['controller_diagnostics_age_s'] = (time.perf_counter() - last['diag_at']
                                                   if last['diag_at'] else None)
            children.stop('controller')
            children.stop('recorder_2proc')
            children.stop('plant')
            out['exit_codes'] = dict(children.codes)
    finally:
        executor.shutdown()
        probe.destroy_node()
        rclpy.try_shutdown(context=context)
    return out


# -- running a child and the figures ------------------------------------------------------

def _run_child(mode, config, env, timeout_s):
    """Run ``python -m tsic_ros.tools.bench_ros MODE CONFIG``; its JSON result."""
    logdir = config['logdir']
    os.makedirs(logdir, exist_ok=True)
    config_path = os.path.join(logdir, f'{mode}_config.json')
    result_path = os.path.join(logdir, f'{mode}_result.json')
    config = dict(config, result=result_path)
    with open(config_path, 'w', encoding='utf-8') as f:
        json.dump(config, f)
    if os.path.exists(result_path):
        os.remove(result_path)
    log_path = os.path.join(logdir, f'{mode}.log')
    with open(log_path, 'wb') as log:
        proc = subprocess.Popen([sys.executable, '-m', MODULE, mode, config_path],
                                stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                                env=env)
        try:
            code = proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            code = stop(proc)  # SIGINT: it stops its own children on the way out
            raise RuntimeError(f'{mode} did not finish in {timeout_s:g} s') from None
        finally:
            if proc.poll() is None:
                stop(proc)
    try:
        with open(result_path, encoding='utf-8') as f:
            result = json.load(f)
    except (OSError, ValueError):
        result = None
    if code != 0 or result is None or 'error' in (result or {}):
        with open(log_path, 'rb') as f:
            tail = f.read().decode('utf-8', 'replace')[-2000:]
        what = (result or {}).get('error') or f'exit code {code}'
        raise RuntimeError(f'{mode} failed ({what}); its log ends:\n{tail}')
    return result


def inprocess_figures(workdir, env, warmup_s, blocks, block_s, profile_s,
                      start_timeout_s=120.0):
    """lockstep_ros_hz: (figure, details, profiles)."""
    logdir = tempfile.mkdtemp(prefix='ros1-', dir=workdir)
    budget = start_timeout_s + warmup_s + blocks * block_s + profile_s + 120.0
    raw = _run_child('inprocess', {'logdir': logdir, 'warmup_s': warmup_s, 'blocks': blocks,
                                   'block_s': block_s, 'profile_s': profile_s,
                                   'start_timeout_s': start_timeout_s}, env, budget)
    rates = raw.pop('rates_hz')
    if not rates or not any(r > 0 for r in rates):
        raise RuntimeError(f'the rig did not run: {rates}')
    profiles = {}
    prof = raw.pop('profile', None) or {}
    for key in ('loop_thread', 'executor_thread'):
        if key in prof:
            profiles[f'lockstep_ros_{key}'] = prof.pop(key)
    details = dict(raw, blocks=len(rates), block_s=block_s, warmup_s=warmup_s,
                   rates_summary=_summary(rates), profile_window=prof,
                   method='InProcessRig (virtual bus, lockstep) + tsic-recorder subscribed; '
                          'rig.cycles() per wall second in blocks, in a process of its own')
    return _figure(rates), details, profiles


def two_process_figures(workdir, env, warmup_s, blocks, block_s, start_timeout_s=120.0):
    """lockstep_ros_2proc_hz: (figure, details)."""
    logdir = tempfile.mkdtemp(prefix='ros2-', dir=workdir)
    budget = 3 * start_timeout_s + warmup_s + blocks * block_s + 4 * STOP_TIMEOUT_S + 60.0
    # A port (can.port) and a node id of this run: python-can's udp_multicast binds every
    # socket to its port on any address, so on Linux (IPV6_MULTICAST_ALL) a socket on
    # another group of this host and the same port receives these frames as well.
    node_id = 1 + os.getpid() % 31
    raw = _run_child('two_process', {'logdir': logdir, 'warmup_s': warmup_s, 'blocks': blocks,
                                     'block_s': block_s, 'node_id': node_id,
                                     'start_timeout_s': start_timeout_s}, env, budget)
    rates = raw.pop('rates_hz')
    if not rates or not any(r > 0 for r in rates):
        raise RuntimeError(f'the loop did not run: {rates}')
    details = dict(raw, blocks=len(rates), block_s=block_s, warmup_s=warmup_s,
                   rates_summary=_summary(rates),
                   method='tsic-plant + tsic-controller (free_run, use_sim_time) + '
                          'tsic-recorder as processes on udp_multicast; plant periods '
                          'counted from /clock per wall second in blocks')
    return _figure(rates), details


# -- demo_s -------------------------------------------------------------------------------

DEMO_PHASES = ('tracking', 'contact_without_ate', 'contact_with_ate')


class _DemoOutput:
    """Reads the demo's stdout as it comes and notes when each phase showed and ended."""

    def __init__(self, stream, t0):
        self._stream = stream
        self._t0 = t0
        self.first, self.last = {}, {}
        self.analysis_at = None
        self.text = []
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self):
        buffer = b''
        while True:
            chunk = os.read(self._stream.fileno(), 65536)
            if not chunk:
                break
            now = time.monotonic() - self._t0
            buffer += chunk
            *lines, buffer = buffer.replace(b'\r', b'\n').split(b'\n')
            for raw in lines:
                self._line(raw.decode('utf-8', 'replace').strip(), now)
        if buffer:
            self._line(buffer.decode('utf-8', 'replace').strip(), time.monotonic() - self._t0)

    def _line(self, line, now):
        if not line:
            return
        if len(self.text) < 400:
            self.text.append(line)
        label = line.split(':', 1)[0]
        if label in DEMO_PHASES and 'simulated' in line:
            self.first.setdefault(label, now)
            self.last[label] = now
        elif line.startswith('== ') and self.analysis_at is None:
            self.analysis_at = now

    def join(self, timeout_s=10.0):
        self._thread.join(timeout_s)

    def phases(self, total_s):
        """{phase: s}: start-up to the first progress line, each run's simulated part
        (first to last progress line) and the set-up between runs, the analysis."""
        out = {}
        previous_end = 0.0
        for name in DEMO_PHASES:
            if name not in self.first:
                continue
            out[f'{name}_setup_s'] = self.first[name] - previous_end
            out[f'{name}_run_s'] = self.last[name] - self.first[name]
            previous_end = self.last[name]
        if self.analysis_at is not None:
            out['teardown_s'] = self.analysis_at - previous_end
            out['analysis_s'] = total_s - self.analysis_at
        return out


def _demo_once(workdir, env, timeout_s, command=None):
    out_dir = tempfile.mkdtemp(prefix='demo-', dir=workdir)
    command = command or (_executable('tsic-demo') + ['--out', out_dir])
    env = dict(env, PYTHONUNBUFFERED='1')
    t0 = time.monotonic()
    proc = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, env=env)
    reader = _DemoOutput(proc.stdout, t0)
    own = children = None
    try:
        deadline = t0 + timeout_s
        while proc.poll() is None:
            if time.monotonic() > deadline:
                raise RuntimeError(f'tsic-demo did not finish in {timeout_s:g} s')
            # The last sample before it exits: its own CPU time and its reaped children's
            # (the recorders), which wait4 would add up.
            try:
                with open(f'/proc/{proc.pid}/stat', encoding='ascii') as f:
                    data = f.read()
                fields = data[data.rindex(')') + 2:].split()
                if fields[0] != 'Z':
                    own = (int(fields[11]) + int(fields[12])) / CLK_TCK
                    children = (int(fields[13]) + int(fields[14])) / CLK_TCK
            except (OSError, ValueError, IndexError):
                pass
            time.sleep(0.1)
        wall = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            stop(proc)
        reader.join()
        proc.stdout.close()
    if proc.returncode != 0:
        tail = '\n'.join(reader.text[-30:])
        raise RuntimeError(f'tsic-demo exited with {proc.returncode}:\n{tail}')
    return wall, {'wall_s': wall, 'phases_s': reader.phases(wall),
                  'cpu_s': {'demo_process': own, 'recorder_processes': children}}


def demo_figures(workdir, env, runs, timeout_s=600.0, command=None):
    """demo_s: (figure, details); `command` replaces `tsic-demo --out DIR` (tests)."""
    walls, each = [], []
    for _ in range(runs):
        wall, info = _demo_once(workdir, env, timeout_s, command)
        walls.append(wall)
        each.append(info)
    details = {'runs': each, 'method': 'wall time of the whole `tsic-demo --out TMP` as a '
               'child process (exit code 0); phases from its progress lines'}
    return spread(walls), details


# -- the child processes' entry point -----------------------------------------------------

def _child_main(argv):
    mode, config_path = argv
    with open(config_path, encoding='utf-8') as f:
        config = json.load(f)
    body = {'inprocess': _inprocess_main, 'two_process': _two_process_main}[mode]
    try:
        result = body(config)
        code = 0
    except BaseException as exc:  # noqa: BLE001 - reported to the benchmark
        import traceback
        traceback.print_exc()
        result = {'error': f'{exc.__class__.__name__}: {exc}'}
        code = 1
    with open(config['result'], 'w', encoding='utf-8') as f:
        json.dump(result, f)
    return code


if __name__ == '__main__':
    sys.exit(_child_main(sys.argv[1:]))
