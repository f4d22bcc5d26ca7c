"""`rig_timer` (tsic-bench section `rig`): the rig as processes in timer mode, next to a
bare python-can echo between two processes measured in the same run (issue 11 item 6).

1. The echo: this process sends a frame every period at absolute deadlines (the loop's
   :class:`~tsic_ros.runtime.pacing.Pacer`) on python-can's `udp_multicast` bus, on an
   interface-local group and a port of its own (SPEC §9); a child process answers each
   one; a reply that is not back within 0.6 period (the controller's reply timeout) is a
   miss. Both run SCHED_FIFO where the OS allows it (80 and 70, as the controller's loop
   and the plant's bus thread), and the CPUs' wake-up latency is held as the controller's
   loop holds it (`loop.cpu_latency_us`), nothing else: no ROS, no codec, no plant.
2. The rig: `tsic-rig --duration S --rate R` (plant, recorder and controller as three
   processes on udp_multicast, the controller in timer mode), its `controller at the
   end:` line read back: the loop's missed replies (`missed_feedback`, cycles it ran
   without a current FEEDBACK, its boot excluded), the longest run of them, and whether
   it faulted.

The echo brackets the rig: half of its periods run before the rig, half after (its far
end waits between), so that the echo measures the host around the rig's minute, not only
the minute before it: the host is noisier in some minutes than in others, and a ratio to
the minute before failed where the host changed between the two. The figure compares the
miss fractions: the rig's should be at most twice the echo's (the issue's target) but for
counting noise (:attr:`RigTimer.excess_p`: a few misses a minute on each side make a
ratio that is mostly chance), and the rig must end without a fault. Each records the
hypervisor's steal over its own time (`steal_pct`).

A quiet host shows little of a noisy one's tail, and a hypervisor's stalls cannot be
ordered: `stall_ms` emulates them (:class:`Stalls`). Every :data:`STALL_EVERY_S` s the far
end then running (the echo's, or the rig's drive process) is stopped for `stall_ms` ms
(SIGSTOP, SIGCONT), as a vCPU the hypervisor takes away stops what runs on it; both far
ends get the same stalls, so that what the rig adds to them shows in its misses.
"""

import contextlib
import dataclasses
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time

__all__ = ['DRIVE_MARKER', 'SIGNIFICANCE', 'STALL_EVERY_S', 'STALL_MAX_MS', 'EchoResult',
           'RigRun', 'RigTimer', 'StallResult', 'Stalls', 'descendants', 'how_it_ended',
           'measure', 'run_echo', 'run_rig']

ECHO_ID = 0x7E0
REPLY_ID = 0x7E1
REPLY_TIMEOUT_PERIODS = 0.6
ECHO_PRIORITY = 80
SERVER_PRIORITY = 70
# The rig's misses beyond twice the echo's count against it only where chance (the test of
# RigTimer.excess_p) would give them less often than this.
SIGNIFICANCE = 0.05
STALL_EVERY_S = 1.0
# The longest stall `tsic-bench --rig-stall-ms` takes: half the interval between them.
STALL_MAX_MS = 500.0 * STALL_EVERY_S
# Above both far ends and the echo, so that the SIGCONT comes when it is due.
STALL_PRIORITY = 90
# The rig's far end: the plant node's drive process (its command line holds this).
DRIVE_MARKER = 'tsic_ros.runtime.drive_process'
_SUMMARY = re.compile(r'controller at the end: (.*); fault: (.*)$', re.MULTILINE)
_ENDED = re.compile(r'^tsic-rig: (failed|stopped): (.*)$', re.MULTILINE)


@dataclasses.dataclass(frozen=True)
class EchoResult:
    """The bare echo: frames sent, replies missed, the longest run of misses, round trip."""

    rate_hz: float
    sent: int
    missed: int
    longest_miss_streak: int
    rtt_p50_us: float
    rtt_p99_us: float
    steal_pct: float = None
    """The hypervisor's share of all CPUs' time over the echo, % (None: unknown)."""

    @property
    def miss_fraction(self):
        return self.missed / self.sent if self.sent else float('nan')


@dataclasses.dataclass(frozen=True)
class RigRun:
    """The rig's controller at the end of a run (its /diagnostics, up to 1 s old)."""

    rate_hz: float
    duration_s: float
    cycles: int
    boot_cycles: int
    missed: int
    longest_missed_run: int
    """The most replies in a row it missed (`loop.max_missed_cycles` latches the fault)."""
    fault: str
    """The fault's reason, '' for none."""
    lateness_p99_us: float
    exit_code: int
    steal_pct: float = None
    """The hypervisor's share of all CPUs' time over the rig's run, % (None: unknown)."""
    how_it_ended: str = ''
    """tsic-rig's own account when it did not exit 0: its `failed:` line, else its
    `stopped:` line (each process's exit)."""

    @property
    def miss_fraction(self):
        controlled = self.cycles - self.boot_cycles
        return self.missed / controlled if controlled > 0 else float('nan')


@dataclasses.dataclass(frozen=True)
class StallResult:
    """The stalls emulated (:class:`Stalls`): how long, how often, how many each far end
    got, and how long the longest held."""

    stall_ms: float
    every_s: float
    echo: int
    """Stalls of the echo's far end during the echo's periods."""
    rig: int
    """Stalls of the rig's drive process during the rig's run."""
    longest_ms: float
    """The longest a far end was held, SIGSTOP to SIGCONT, ms."""


class Stalls:
    """A stall of the far end every `every_s` s: the processes :meth:`aim` names are
    stopped (SIGSTOP) for `stall_ms` ms and continued, from a thread of this process at
    SCHED_FIFO :data:`STALL_PRIORITY` where the OS allows it. A context: the thread runs
    inside it, and nothing it stopped stays stopped after it.

    :param stall_ms: how long each stall holds, ms (> 0)
    :param every_s: s between stalls
    """

    def __init__(self, stall_ms, every_s=STALL_EVERY_S):
        if not stall_ms > 0 or not every_s > 0:
            raise ValueError(f'stalls of {stall_ms!r} ms every {every_s!r} s: both must be > 0')
        self.stall_ms = stall_ms
        self.every_s = every_s
        self._aim = (None, tuple)
        self._counts = {}
        self._longest_s = 0.0
        self._stop = threading.Event()
        self._thread = None

    def aim(self, label=None, pids=tuple):
        """Stall what `pids()` returns from now on, counted under `label` (None: nothing).

        :param pids: called at each stall: the process ids to stop then
        """
        self._aim = (label, pids)

    def count(self, label):
        """Stalls so far under `label`."""
        return self._counts.get(label, 0)

    def result(self):
        """The stalls so far: a :class:`StallResult`."""
        return StallResult(self.stall_ms, self.every_s, self.count('echo'), self.count('rig'),
                           self._longest_s * 1e3)

    def __enter__(self):
        self._thread = threading.Thread(target=self._run, name='stalls', daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self.aim()

    def _run(self):
        from tsic_ros.runtime import realtime

        while not self._stop.wait(self.every_s):
            label, pids = self._aim
            if label is None:
                continue
            # Named time-shared (a /proc scan may take milliseconds), held at SCHED_FIFO.
            named = pids()
            stopped = []
            realtime.fifo(STALL_PRIORITY)
            began = time.monotonic()
            try:
                for pid in named:
                    try:
                        os.kill(pid, signal.SIGSTOP)
                        stopped.append(pid)
                    except OSError:
                        pass  # gone since it was named
                if stopped:
                    time.sleep(self.stall_ms / 1e3)
            finally:
                for pid in stopped:
                    try:
                        os.kill(pid, signal.SIGCONT)
                    except OSError:
                        pass
                held = time.monotonic() - began
                realtime.time_shared()
            if stopped:
                self._longest_s = max(self._longest_s, held)
                self._counts[label] = self._counts.get(label, 0) + 1


def descendants(marker, root=None):
    """Ids of the processes below `root` (default: this one) whose command line holds
    `marker`, from /proc (empty where there is none)."""
    from tsic_ros.tools.bench_ros import stat_fields

    root = os.getpid() if root is None else root
    parents, lines = {}, {}
    try:
        names = os.listdir('/proc')
    except OSError:
        return []
    for name in names:
        if not name.isdigit():
            continue
        fields = stat_fields(f'/proc/{name}/stat')  # state, ppid, ...
        try:
            with open(f'/proc/{name}/cmdline', 'rb') as f:
                line = f.read().replace(b'\0', b' ').decode(errors='replace')
        except OSError:
            fields = None
        if fields is not None:  # else it ended meanwhile
            parents[int(name)], lines[int(name)] = int(fields[1]), line
    found = []
    for pid, line in lines.items():
        if marker not in line:
            continue
        up = parents.get(pid)
        while up is not None and up != root and up > 1:
            up = parents.get(up)
        if up == root:
            found.append(pid)
    return found


@dataclasses.dataclass(frozen=True)
class RigTimer:
    """Both, and whether the rig met the target."""

    echo: EchoResult
    rig: RigRun
    stalls: StallResult = None
    """The stalls emulated at both far ends (None: none)."""

    @property
    def ratio(self):
        """The rig's miss fraction over the echo's (inf when the echo missed none)."""
        echo = self.echo.miss_fraction
        rig = self.rig.miss_fraction
        if echo == 0:
            return 0.0 if rig == 0 else float('inf')
        return rig / echo

    @property
    def excess_p(self):
        """How likely the rig's share of the misses is, were its miss rate exactly twice
        the echo's: a one-sided exact binomial test (1.0 when neither missed).

        Misses are rare events, counted: of the n = r + e misses of rig and echo, each is
        the rig's with probability π = 2·Nr / (2·Nr + Ne) at twice the echo's rate (Nr, Ne
        the periods each ran), so P(R ≥ r) with R ~ Binomial(n, π). On a quiet host both
        miss a few replies a minute, and 4 against 1 (a ratio of 4) is what chance gives
        almost every other time (p 0.45); 8 against none is not chance (p 0.04).
        """
        from scipy.stats import binomtest

        r, e = self.rig.missed, self.echo.missed
        periods_rig = self.rig.cycles - self.rig.boot_cycles
        if r + e == 0 or periods_rig <= 0:
            return 1.0
        share = 2.0 * periods_rig / (2.0 * periods_rig + self.echo.sent)
        return float(binomtest(r, r + e, share, alternative='greater').pvalue)

    @property
    def met(self):
        """No fault, and the rig's misses at most twice the echo's (fractions) but for
        counting noise: :attr:`excess_p` ≥ SIGNIFICANCE."""
        return (not self.rig.fault and self.rig.exit_code == 0
                and self.excess_p >= SIGNIFICANCE)

    def as_dict(self):
        return {'echo': dataclasses.asdict(self.echo), 'rig': dataclasses.asdict(self.rig),
                'echo_miss_fraction': self.echo.miss_fraction,
                'rig_miss_fraction': self.rig.miss_fraction, 'ratio': self.ratio,
                'excess_p': self.excess_p, 'met': self.met,
                'stalls': None if self.stalls is None else dataclasses.asdict(self.stalls)}


def _steal_pct(before):
    """Steal over all CPUs since the :func:`~tsic_ros.tools.bench_ros.host_cpu` sample
    `before`, % (None where /proc/stat is not there)."""
    from tsic_ros.tools.bench_ros import host_cpu, host_window

    return host_window(before, host_cpu()).get('steal_pct')


def _fifo(priority):
    from tsic_ros.runtime import realtime

    return realtime.fifo(priority)


def _cpu_latency():
    """The CPU latency request the controller's loop holds by default (a context)."""
    from tsic_ros.runtime import realtime
    from tsic_ros.runtime.control_loop import LoopConfig

    return realtime.cpu_latency(LoopConfig().cpu_latency_us)


def _bus(group, port):
    import can

    return can.Bus(interface='udp_multicast', channel=group, port=port, ignore_config=True)


def serve_echo(group, port):
    """The echo's far end (a child process): answer every ECHO_ID frame with REPLY_ID until
    terminated (its parent ending included: however long what runs between the echo's
    halves takes, the far end is there for the second)."""
    import can

    _fifo(SERVER_PRIORITY)
    bus = _bus(group, port)
    try:
        while True:
            msg = bus.recv(0.1)
            if msg is not None and msg.arbitration_id == ECHO_ID:
                bus.send(can.Message(arbitration_id=REPLY_ID, data=msg.data,
                                     is_extended_id=False))
    finally:
        bus.shutdown()


def run_echo(rate_hz, duration_s, between=None, stalls=None):
    """The bare echo at `rate_hz` for `duration_s` s (after the far end first answered).

    :param between: called (no arguments) after the first half of the echo's periods;
        the second half runs after it returns (None: all of them at once)
    :param stalls: :class:`Stalls` running, aimed at the far end during the echo's periods
        (label `echo`)
    :raises RuntimeError: when the far end never answers.
    """
    import can

    from tsic_ros.console import die_with_parent
    from tsic_ros.runtime.pacing import Pacer
    from tsic_ros.tools.rig import free_port, multicast_group

    group, port = multicast_group(), free_port()
    # SIGKILL, not SIGTERM: a far end that a stall holds stopped takes only that one, and the
    # bench killed mid-stall must not leave it stopped for ever.
    child = subprocess.Popen([sys.executable, '-m', 'tsic_ros.tools.bench_rig', 'serve',
                              group, str(port)], preexec_fn=die_with_parent(signal.SIGKILL))
    bus = _bus(group, port)
    period = 1.0 / rate_hz
    timeout = REPLY_TIMEOUT_PERIODS * period
    cycles = int(round(duration_s * rate_hz))
    halves = [cycles] if between is None else [cycles // 2, cycles - cycles // 2]
    blocks = []
    try:
        deadline = time.monotonic() + 20.0
        while True:  # until the far end is up and answers
            bus.send(can.Message(arbitration_id=ECHO_ID, data=b'\xff\xff',
                                 is_extended_id=False))
            msg = bus.recv(0.1)
            if msg is not None and msg.arbitration_id == REPLY_ID:
                break
            if time.monotonic() > deadline or child.poll() is not None:
                raise RuntimeError('the echo process did not answer')
        for i, half in enumerate(halves):
            if i:
                between()
            if stalls is not None:
                stalls.aim('echo', lambda: (child.pid,))
            blocks.append(_echo_block(bus, Pacer(period), half, timeout))
            if stalls is not None:
                stalls.aim()
    finally:
        bus.shutdown()
        child.terminate()
        child.wait(10.0)
    rtts = sorted(rtt for block in blocks for rtt in block.rtts_s)
    steals = [block.steal_pct for block in blocks]

    def pct(q):
        return rtts[min(len(rtts) - 1, int(q * len(rtts)))] * 1e6 if rtts else float('nan')

    return EchoResult(rate_hz, cycles, sum(block.missed for block in blocks),
                      max(block.longest for block in blocks), pct(0.5), pct(0.99),
                      None if None in steals else sum(steals) / len(steals))


@dataclasses.dataclass(frozen=True)
class _EchoBlock:
    rtts_s: list
    missed: int
    longest: int
    steal_pct: float


def _echo_block(bus, pacer, cycles, timeout):
    """`cycles` periods of the echo in a thread of its own, the CPU latency held: SCHED_FIFO
    is per thread, and a process this one starts later (tsic-rig) would inherit it from
    the main thread."""
    from tsic_ros.tools.bench_ros import host_cpu

    out = []
    cpu = host_cpu()
    worker = threading.Thread(target=lambda: out.append(
        _echo_cycles(bus, pacer, cycles, timeout)))
    with _cpu_latency():
        worker.start()
        worker.join()
    return _EchoBlock(*out[0], _steal_pct(cpu))


def _echo_cycles(bus, pacer, cycles, timeout):
    """The echo's cycles, SCHED_FIFO: (round trips in s, missed, longest miss streak)."""
    import can

    _fifo(ECHO_PRIORITY)
    pacer.start()
    rtts, missed, streak, longest = [], 0, 0, 0
    for _ in range(cycles):
        k, _late = pacer.wait_next()
        data = (k & 0xFFFF).to_bytes(2, 'little')
        sent = time.perf_counter()
        bus.send(can.Message(arbitration_id=ECHO_ID, data=data, is_extended_id=False))
        got = None
        while True:
            left = sent + timeout - time.perf_counter()
            msg = bus.recv(max(0.0, left))
            if msg is None:
                break
            if msg.arbitration_id == REPLY_ID and bytes(msg.data) == data:
                got = time.perf_counter() - sent
                break
        if got is None:
            missed += 1
            streak += 1
            longest = max(longest, streak)
        else:
            rtts.append(got)
            streak = 0
        pacer.end_cycle()
    return rtts, missed, longest


def run_rig(rate_hz, duration_s, env=None):
    """`tsic-rig --duration duration_s --rate rate_hz` (timer mode) and its end figures.

    :raises RuntimeError: when the rig printed no `controller at the end:` line.
    """
    from tsic_ros.tools.bench_ros import host_cpu
    from tsic_ros.tools.rig import executable

    cpu = host_cpu()
    with tempfile.TemporaryDirectory(prefix='tsic_bench_rig_') as out:
        proc = subprocess.run(
            executable('rig') + ['--duration', f'{duration_s:g}', '--rate', f'{rate_hz:g}',
                                 '--out', out, '--log-level', 'warn'],
            capture_output=True, text=True, env=env, timeout=duration_s + 180.0)
    steal = _steal_pct(cpu)
    found = _SUMMARY.search(proc.stdout)
    if found is None:
        raise RuntimeError('tsic-rig printed no "controller at the end" line: '
                           + (proc.stderr.strip().splitlines() or ['(nothing)'])[-1])
    values = dict(item.split(' ', 1) for item in found.group(1).split(', '))
    fault = '' if found.group(2) == 'none' else found.group(2)
    return RigRun(rate_hz, duration_s, int(values.get('cycles', 0)),
                  int(values.get('boot_cycles', 0)), int(values.get('missed_feedback', 0)),
                  int(values.get('longest_missed_run', 0)), fault,
                  float(values.get('lateness_p99_us', 'nan')), proc.returncode, steal,
                  '' if proc.returncode == 0 else how_it_ended(proc.stdout + proc.stderr))


def how_it_ended(output):
    """tsic-rig's account of its end in `output`: its `failed:` line (the process that
    failed) if it printed one, else its `stopped:` line, '' for neither."""
    ended = dict(_ENDED.findall(output))
    return ended.get('failed') or ended.get('stopped', '')


def _drive_process():
    """A function naming the rig's drive process: looked for until found, then kept while
    it runs."""
    found = []

    def pids():
        if not found or not os.path.exists(f'/proc/{found[0]}'):
            found[:] = descendants(DRIVE_MARKER)
        return found

    return pids


def measure(rate_hz=1000.0, echo_s=60.0, rig_s=60.0, env=None, stall_ms=0.0):
    """The rig at `rate_hz`, bracketed by the echo (half of it before, half after): a
    :class:`RigTimer`.

    :param stall_ms: > 0: both far ends stalled that long every :data:`STALL_EVERY_S` s
        (:class:`Stalls`)
    """
    stalls = Stalls(stall_ms) if stall_ms else None
    rig = []

    def between():
        if stalls is not None:
            stalls.aim('rig', _drive_process())
        try:
            rig.append(run_rig(rate_hz, rig_s, env))
        finally:
            if stalls is not None:
                stalls.aim()

    with stalls or contextlib.nullcontext():
        echo = run_echo(rate_hz, echo_s, between=between, stalls=stalls)
    return RigTimer(echo, rig[0], None if stalls is None else stalls.result())


if __name__ == '__main__':
    if len(sys.argv) == 4 and sys.argv[1] == 'serve':
        serve_echo(sys.argv[2], int(sys.argv[3]))
    else:
        sys.exit(f'usage: {os.path.basename(sys.argv[0])} serve GROUP PORT')
