"""`tsic-bench`: how fast the package runs here — a benchmark, not a timed test.

    tsic-bench [--json] [--quick] [--only SECTIONS] [--timer-duration S]
               [--analyze-duration S] [--workdir DIR] [--no-realtime] [--rig-stall-ms MS]

It measures and reports; it never fails because a figure misses its target (exit 0; 1 only
when a section could not run, 2 for bad arguments). Each figure is measured after a warm-up
in repeated blocks and given as {"median", "p99"}: for a cost the 99th percentile, for a
rate the rate of the 1 % slowest blocks (the worse tail either way). A short table is
printed by default, `--json` prints one JSON object on stdout (progress goes to stderr).

Figures (JSON keys): calibration_ns (pure-Python float loop, measured at the start and at
the end of this run, to compare machines), step_us (JointController with every feature
on, fed a recorded closed-loop run), plant_step_us (Actuator.step, one period with its
sub-steps), sim_rtf (simulate at Ts = 100 µs), lockstep_hz (controller + virtual drive
over python-can's virtual bus, one thread), timer (1 and 2 kHz timer-mode lateness next to
a bare loop's, blocks alternating A B A B), recorder_msgs_per_s (highest no-drop rate of
tsic-recorder), analyze_msgs_per_s / analyze_peak_rss_mb (tsic-analyze on a generated
one-hour 1 kHz bag; 60 s with --quick), lockstep_ros_hz (section `ros`: the plant and
controller nodes in one process as tsic-demo runs them — InProcessRig, executor, /clock,
every topic, tsic-recorder subscribed), lockstep_ros_2proc_hz (`ros`: tsic-plant and
tsic-controller as two processes over udp_multicast, with tsic-recorder), demo_s
(section `demo`: the whole tsic-demo; not run at test scale), rig_timer (section `rig`:
tsic-rig as three processes in timer mode at 1 kHz for 60 s, its missed replies next to a
bare python-can echo's between two processes, 30 s before and 30 s after it, and whether
the rig's exceed twice the echo's beyond counting noise; `bench_rig`; `--rig-stall-ms`
stops both far ends that long every second, a noisy host's stalls emulated). `targets` says
which figure meets its reference target, `profiles` where the controller, plant and loop
time goes (cProfile), `details` how each figure was obtained (for the `ros` and `demo`
figures the CPU time of every process and thread per cycle too, and the calibration loop
just before).
The machines are shared VMs with hypervisor stalls (SPEC §9): trust medians, compare timer
figures only with their floor, and read `host.steal_pct`.

`TSIC_BENCH_SCALE=test` (or the hidden `--scale test`) runs every piece in a few seconds,
for the test suite.
"""

import dataclasses
import json
import math
import os
import platform
import shutil
import sys
import tempfile
import time
import traceback
from argparse import SUPPRESS

from tsic_ros.console import ArgumentParser, run_cli
from tsic_ros.exceptions import UsageError
from tsic_ros.tools.bench_rig import SIGNIFICANCE, STALL_EVERY_S, STALL_MAX_MS

PROG = 'tsic-bench'
SECTIONS = ('calibration', 'step', 'plant', 'sim', 'lockstep', 'profile', 'timer',
            'loop_busy', 'recorder', 'analyze', 'ros', 'demo', 'rig')


@dataclasses.dataclass(frozen=True)
class Scale:
    """How long each section runs."""

    name: str
    calibration_reps: int
    calibration_iters: int
    inputs_s: float          # closed-loop run recorded as the controller's / plant's inputs
    step_passes: int
    plant_passes: int
    sim_runs: int
    sim_s: float
    lockstep_cycles: int
    profile_steps: int
    timer_s: float           # per rate, for the real loop and for the floor each
    timer_block_s: float
    timer_warmup_s: float
    timer_profile_cycles: int
    recorder_rates: tuple    # msgs/s per stage; 0 = as fast as the publisher can
    recorder_stage_s: float
    recorder_pause_s: float
    analyze_s: float         # simulated duration of the generated bag
    ros_warmup_s: float      # ros: after the nodes run and the recorder subscribed
    ros_blocks: int          # ros: wall-clock blocks per figure
    ros_block_s: float
    ros_profile_s: float     # ros: the one-process rig again under cProfile
    demo_runs: int           # demo: whole tsic-demo runs (0: not measured)
    loop_busy_s: float       # loop_busy: per rate
    loop_busy_record: bool   # loop_busy: with a recorder process counting the samples
    # rig: the bare echo's seconds at 1 kHz, as long as the rig's: it misses a few replies
    # a minute (1-2 in 15 s), and a ratio to a count that small is mostly noise.
    rig_echo_s: float = 60.0
    rig_s: float = 60.0       # rig: tsic-rig's seconds in timer mode at 1 kHz


SCALES = {
    'full': Scale('full', 21, 200_000, 2.0, 10, 3, 15, 1.0, 20_000, 20_000, 30.0, 1.0, 1.0,
                  1000, (4000, 10000, 20000, 30000, 40000, 60000, 0), 5.0, 2.0, 3600.0,
                  2.0, 10, 1.0, 3.0, 3, 10.0, True),
    'quick': Scale('quick', 11, 200_000, 2.0, 3, 1, 5, 0.5, 5_000, 10_000, 5.0, 1.0, 0.5,
                   300, (4000, 10000, 20000, 40000, 0), 2.0, 1.0, 60.0,
                   1.0, 5, 1.0, 2.0, 1, 3.0, True, rig_echo_s=20.0, rig_s=20.0),
    'test': Scale('test', 3, 20_000, 0.2, 1, 1, 2, 0.05, 400, 500, 0.2, 0.1, 0.05,
                  20, (2000, 0), 0.3, 0.3, 1.0,
                  0.3, 3, 0.5, 0.3, 0, 0.3, False, rig_echo_s=1.0, rig_s=5.0),
}
TIMER_RATES = (1000, 2000)
RIG_RATE_HZ = 1000.0
TARGETS = {
    'step_us': 5.0, 'sim_rtf': 20.0, 'loop_busy_us': 30.0, 'lockstep_hz': 5000.0,
    'timer_p99_margin_us': 50.0,
    'timer_missed_margin': 0.001, 'recorder_msgs_per_s': 20000.0,
    'analyze_msgs_per_s': 200000.0, 'analyze_peak_rss_mb': 500.0,
    'lockstep_ros_hz': 2000.0, 'lockstep_ros_2proc_hz': 2000.0, 'demo_s': 30.0,
}


def _parser():
    p = ArgumentParser(prog=PROG, description='Measure and report the package\'s performance.')
    p.add_argument('--json', action='store_true', help='print one JSON object on stdout')
    p.add_argument('--quick', action='store_true',
                   help='shorter runs (timer 5 s per rate, 60 s analysis bag, 5 s per '
                        'ROS figure, one demo)')
    p.add_argument('--scale', choices=sorted(SCALES), help=SUPPRESS)
    p.add_argument('--only', metavar='SECTIONS',
                   help=f'comma-separated subset of: {",".join(SECTIONS)}')
    p.add_argument('--timer-duration', type=float, metavar='S',
                   help='seconds of the real loop (and as many of the floor) per rate '
                        '(default 30, --quick 5)')
    p.add_argument('--analyze-duration', type=float, metavar='S',
                   help='simulated seconds of the generated analysis bag (default 3600, '
                        '--quick 60)')
    p.add_argument('--workdir', metavar='DIR',
                   help='keep bags and logs here (the analysis bag is reused next time); '
                        'default: a temporary directory, removed')
    p.add_argument('--no-realtime', action='store_true',
                   help='do not apply SCHED_FIFO / mlockall to the timer thread')
    p.add_argument('--rig-stall-ms', type=float, default=0.0, metavar='MS',
                   help='rig: stop the far end (the echo\'s, the rig\'s drive process) for MS '
                        f'ms every {STALL_EVERY_S:g} s, a host\'s stalls emulated (default 0: '
                        'none)')
    return p


# -- helpers ------------------------------------------------------------------------------

def _progress(text):
    print(f'[{PROG}] {text}', file=sys.stderr, flush=True)


def _loadavg():
    try:
        return list(os.getloadavg())
    except OSError:
        return None


def _ros_env():
    """The environment of the ROS subprocesses: a domain of the benchmark's own and
    discovery on this host only, so that other ROS processes here neither see its traffic
    nor add to it. This process's own environment is left as it is."""
    domain = os.environ.get('TSIC_BENCH_DOMAIN_ID') or str(50 + os.getpid() % 50)
    env = dict(os.environ, ROS_DOMAIN_ID=domain)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    prefixes = [p for p in env.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    if sys.prefix not in prefixes and os.path.isdir(
            os.path.join(sys.prefix, 'share', 'ament_index')):
        env['AMENT_PREFIX_PATH'] = os.pathsep.join(prefixes + [sys.prefix])
    return env


def _clean(value):
    """JSON-safe: non-finite floats become None."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


# -- the run ------------------------------------------------------------------------------

def run(scale, sections=SECTIONS, timer_s=None, analyze_s=None, workdir=None,
        realtime_on=True, rig_stall_ms=0.0):
    """Run the benchmark; returns the JSON-ready result dict."""
    from tsic_ros.tools import bench_core as core

    result = {'scale': scale.name, 'calibration_ns': None, 'step_us': None,
              'plant_step_us': None, 'sim_rtf': None, 'lockstep_hz': None, 'timer': None,
              'recorder_msgs_per_s': None, 'analyze_msgs_per_s': None,
              'analyze_peak_rss_mb': None, 'lockstep_ros_hz': None,
              'lockstep_ros_2proc_hz': None, 'demo_s': None, 'loop_busy_us': None,
              'rig_timer': None}
    details, profiles, errors = {}, {}, {}
    env = _ros_env()
    from tsic_ros.tools.bench_ros import host_cpu, host_window

    cpu0, t0 = host_cpu(), time.monotonic()
    host = {'python': platform.python_version(), 'machine': platform.machine(),
            'cpus': os.cpu_count(), 'loadavg_start': _loadavg(),
            'ros_domain_id': env['ROS_DOMAIN_ID']}
    own_dir = workdir is None
    workdir = tempfile.mkdtemp(prefix='tsic-bench-') if own_dir else workdir
    os.makedirs(workdir, exist_ok=True)
    calibration = []
    rec = None

    def section(name, body):
        if name not in sections:
            return
        _progress(f'{name} ...')
        start = time.monotonic()
        core.collect_garbage()
        try:
            body()
        except Exception as exc:  # noqa: BLE001 - report it, run the other sections
            errors[name] = f'{exc.__class__.__name__}: {exc}'
            details.setdefault('tracebacks', {})[name] = traceback.format_exc()
            _progress(f'{name} failed: {errors[name]}')
        _progress(f'{name} done in {time.monotonic() - start:.1f} s')

    def recording():
        nonlocal rec
        if rec is None:
            rec = core.Recording(scale.inputs_s)
            details['inputs'] = {'closed_loop_s': scale.inputs_s, 'steps': len(rec.inputs),
                                 'peak_contact_nm': rec.peak_contact_nm,
                                 'saturated_fraction': rec.saturated_fraction,
                                 'replay_reproduces_torques': rec.replay_matches(),
                                 'scenario': 'periodic move into a wall at 0.6 rad, gravity'}
        return rec

    def calibrate():
        calibration.extend(core.calibration_samples(scale.calibration_reps,
                                                    scale.calibration_iters))
        result['calibration_ns'] = core.spread(calibration)

    def step():
        fig = core.step_figures(recording(), scale.step_passes)
        result['step_us'] = fig.pop('step_us')
        details['step'] = fig

    def plant():
        fig = core.plant_figures(recording(), scale.plant_passes)
        result['plant_step_us'] = fig.pop('plant_step_us')
        details['plant'] = fig

    def sim():
        fig = core.sim_figures(scale.sim_s, scale.sim_runs)
        result['sim_rtf'] = fig.pop('sim_rtf')
        details['sim'] = fig

    def lockstep():
        fig = core.lockstep_figures(scale.lockstep_cycles)
        result['lockstep_hz'] = fig.pop('lockstep_hz')
        details['lockstep'] = fig

    def profile():
        profiles.update(core.profiles(recording(), scale.profile_steps))

    def timer():
        from tsic_ros.tools.bench_timer import timer_figures
        duration = scale.timer_s if timer_s is None else timer_s
        figures, info = timer_figures(TIMER_RATES, duration, min(scale.timer_block_s, duration),
                                      scale.timer_warmup_s, realtime_on,
                                      scale.timer_profile_cycles, int(env['ROS_DOMAIN_ID']))
        if 'profile_cycle' in info:
            profiles[f'timer_cycle_{TIMER_RATES[0]}hz'] = info.pop('profile_cycle')
        result['timer'] = figures
        details['timer'] = info

    def loop_busy():
        from tsic_ros.tools.bench_timer import loop_busy_figures
        figures, info = loop_busy_figures(TIMER_RATES, scale.loop_busy_s, realtime_on,
                                          int(env['ROS_DOMAIN_ID']),
                                          warmup_s=min(1.0, scale.loop_busy_s),
                                          record=scale.loop_busy_record, workdir=workdir)
        result['loop_busy_us'] = figures
        details['loop_busy'] = info

    def recorder():
        from tsic_ros.tools.bench_io import recorder_figures
        rate, info = recorder_figures(workdir, scale.recorder_rates, scale.recorder_stage_s,
                                      scale.recorder_pause_s, env)
        result['recorder_msgs_per_s'] = rate
        details['recorder'] = info

    def analyze():
        from tsic_ros.tools.bench_io import analyze_figures
        duration = scale.analyze_s if analyze_s is None else analyze_s
        rate, rss, info = analyze_figures(workdir, duration, env)
        result['analyze_msgs_per_s'] = rate
        result['analyze_peak_rss_mb'] = rss
        details['analyze'] = info

    def host_speed():
        # The float loop just before a figure measured in other processes: how slow the
        # (shared, loaded) host was then.
        return core.spread(core.calibration_samples(5, scale.calibration_iters))

    def ros():
        from tsic_ros.tools import bench_ros
        info, failed = details.setdefault('ros', {}), []
        for key, measure in (('lockstep_ros_hz', 'one_process'),
                             ('lockstep_ros_2proc_hz', 'two_process')):
            speed = host_speed()
            try:
                if measure == 'one_process':
                    fig, info[measure], profs = bench_ros.inprocess_figures(
                        workdir, env, scale.ros_warmup_s, scale.ros_blocks, scale.ros_block_s,
                        scale.ros_profile_s)
                    profiles.update(profs)
                else:
                    fig, info[measure] = bench_ros.two_process_figures(
                        workdir, env, scale.ros_warmup_s, scale.ros_blocks, scale.ros_block_s)
            except Exception as exc:  # noqa: BLE001 - measure the other one all the same
                failed.append(f'{key}: {exc.__class__.__name__}: {exc}')
                details.setdefault('tracebacks', {})[f'ros.{measure}'] = \
                    traceback.format_exc()
                continue
            info[measure]['calibration_ns_before'] = speed
            result[key] = fig
        if failed:
            raise RuntimeError('; '.join(failed))

    def demo():
        from tsic_ros.tools import bench_ros
        if scale.demo_runs < 1:
            details['demo'] = {'skipped': f'not run at {scale.name} scale'}
            return
        speed = host_speed()
        result['demo_s'], details['demo'] = bench_ros.demo_figures(workdir, env,
                                                                   scale.demo_runs)
        details['demo']['calibration_ns_before'] = speed

    def rig():
        from tsic_ros.tools import bench_rig
        speed = host_speed()
        measured = bench_rig.measure(RIG_RATE_HZ, scale.rig_echo_s, scale.rig_s, env,
                                     rig_stall_ms)
        result['rig_timer'] = measured.as_dict()
        details['rig'] = {'method': bench_rig.__doc__.split('\n\n')[0].replace('\n', ' '),
                          'calibration_ns_before': speed}

    try:
        section('calibration', calibrate)
        section('step', step)
        section('plant', plant)
        section('sim', sim)
        section('lockstep', lockstep)
        section('profile', profile)
        section('timer', timer)
        section('loop_busy', loop_busy)
        section('recorder', recorder)
        section('analyze', analyze)
        section('ros', ros)
        section('demo', demo)
        section('rig', rig)
        if 'calibration' in sections and not errors.get('calibration'):
            section('calibration', calibrate)  # again at the end: the load changes
            details['calibration'] = {'samples': len(calibration),
                                      'iterations_per_sample': scale.calibration_iters,
                                      'measured': 'at the start and at the end of the run'}
    finally:
        if own_dir:
            shutil.rmtree(workdir, ignore_errors=True)
    if result['calibration_ns'] and result['step_us']:
        details['step_in_calibration_loops'] = (result['step_us']['median'] * 1000.0
                                                / result['calibration_ns']['median'])
    host.update(loadavg_end=_loadavg(), steal_pct=host_window(cpu0, host_cpu()).get('steal_pct'),
                wall_s=time.monotonic() - t0)
    result['targets'] = targets(result)
    result['profiles'] = profiles
    result['host'] = host
    result['details'] = details
    result['errors'] = errors
    return _clean(result)


def _target(text, value, ok):
    return {'target': text, 'value': value, 'pass': None if value is None else bool(ok)}


def targets(result):
    """Reference targets, each {'target', 'value', 'pass'} (pass None: not measured)."""
    t = TARGETS
    out = {}
    med = (result.get('step_us') or {}).get('median')
    out['step_us'] = _target(f'median <= {t["step_us"]:g} us', med,
                             med is not None and med <= t['step_us'])
    med = (result.get('sim_rtf') or {}).get('median')
    out['sim_rtf'] = _target(f'median >= {t["sim_rtf"]:g}', med,
                             med is not None and med >= t['sim_rtf'])
    med = (result.get('lockstep_hz') or {}).get('median')
    out['lockstep_hz'] = _target(f'median >= {t["lockstep_hz"]:g} Hz', med,
                                 med is not None and med >= t['lockstep_hz'])
    for rate in TIMER_RATES:
        fig = (result.get('timer') or {}).get(str(rate))
        if fig is None:
            out[f'timer_{rate}_p99'] = _target('p99_us <= floor p99_us + 50', None, False)
            out[f'timer_{rate}_missed'] = _target('missed <= floor missed + 0.1 % of cycles',
                                                  None, False)
            continue
        floor = fig['floor']
        limit = floor['p99_us'] + t['timer_p99_margin_us']
        entry = _target(f'p99_us <= floor p99_us + {t["timer_p99_margin_us"]:g}',
                        fig['p99_us'], fig['p99_us'] <= limit)
        entry['limit'] = limit
        out[f'timer_{rate}_p99'] = entry
        # Compared as fractions: the two loops do not run exactly as many cycles.
        frac = fig['missed'] / fig['cycles'] if fig['cycles'] else 0.0
        floor_frac = floor['missed'] / floor['cycles'] if floor['cycles'] else 0.0
        limit = floor_frac + t['timer_missed_margin']
        entry = _target('missed <= floor missed + 0.1 % of cycles (as fractions)', frac,
                        frac <= limit + 1e-12)
        entry['limit'] = limit
        out[f'timer_{rate}_missed'] = entry
    value = result.get('recorder_msgs_per_s')
    out['recorder_msgs_per_s'] = _target(f'>= {t["recorder_msgs_per_s"]:g} msgs/s', value,
                                         value is not None
                                         and value >= t['recorder_msgs_per_s'])
    value = result.get('analyze_msgs_per_s')
    out['analyze_msgs_per_s'] = _target(f'>= {t["analyze_msgs_per_s"]:g} msgs/s', value,
                                        value is not None
                                        and value >= t['analyze_msgs_per_s'])
    value = result.get('analyze_peak_rss_mb')
    out['analyze_peak_rss_mb'] = _target(f'<= {t["analyze_peak_rss_mb"]:g} MB', value,
                                         value is not None
                                         and value <= t['analyze_peak_rss_mb'])
    for key in ('lockstep_ros_hz', 'lockstep_ros_2proc_hz'):
        med = (result.get(key) or {}).get('median')
        out[key] = _target(f'median >= {t[key]:g} Hz', med, med is not None and med >= t[key])
    med = (result.get('demo_s') or {}).get('median')
    out['demo_s'] = _target(f'median <= {t["demo_s"]:g} s', med,
                            med is not None and med <= t['demo_s'])
    rig = result.get('rig_timer')
    out['rig_timer'] = _target(f'no fault; missed <= 2 x echo (p >= {SIGNIFICANCE:g})',
                               None if rig is None else rig['rig_miss_fraction'],
                               rig is not None and rig['met'])
    if rig is not None:
        out['rig_timer']['limit'] = 2.0 * rig['echo_miss_fraction']
    for rate in TIMER_RATES:
        med = ((result.get('loop_busy_us') or {}).get(str(rate)) or {}).get('median_us')
        out[f'loop_busy_{rate}_us'] = _target(f'median <= {t["loop_busy_us"]:g} us', med,
                                              med is not None and med <= t['loop_busy_us'])
    return out


# -- the table ----------------------------------------------------------------------------

def _num(value, digits=3):
    if value is None:
        return '-'
    if abs(value) >= 10 ** digits:
        return f'{value:,.0f}'
    return f'{value:.{digits}g}'


def _as_long_as_a_fault(echo):
    """' >= loop.max_missed_cycles N' when the bare echo went as many periods without a
    reply as latch `drive silent` in the controller (the host stalled that long), else ''."""
    from tsic_ros.runtime.control_loop import LoopConfig

    limit = LoopConfig().max_missed_cycles
    return f' >= loop.max_missed_cycles {limit}' if echo['longest_miss_streak'] >= limit \
        else ''


def _stall_note(stalls):
    """'; far ends stalled ...' when the run emulated a host's stalls ('' when not)."""
    if not stalls:
        return ''
    return (f'; far ends stalled {stalls["stall_ms"]:g} ms every {stalls["every_s"]:g} s '
            f'(echo {stalls["echo"]}, rig {stalls["rig"]} times, longest '
            f'{stalls["longest_ms"]:.1f} ms)')


def _exit_note(rig):
    """', tsic-rig exit N (how it ended)' for a rig that did not exit 0 (which fails the
    target), else ''."""
    if rig['exit_code'] == 0:
        return ''
    how = rig.get('how_it_ended')
    return f', tsic-rig exit {rig["exit_code"]}' + (f' ({how})' if how else '')


def _verdict(entry):
    return {True: 'PASS', False: 'FAIL', None: '-'}[entry['pass']]


def table(result):
    tg = result['targets']
    host = result['host']
    lines = [f'{PROG} ({result["scale"]}): Python {host["python"]}, {host["cpus"]} CPUs, '
             f'load {_num((host.get("loadavg_start") or [None])[0])}, '
             f'steal {_num(host.get("steal_pct"))} %, {_num(host.get("wall_s"))} s']
    head = f'  {"figure":<26}{"median":>12}{"p99 (worse tail)":>18}   {"target":<34}result'
    lines += [head, '  ' + '-' * (len(head) - 2)]

    def row(label, fig, unit, key=None):
        fig = fig or {}
        entry = tg.get(key) if key else None
        lines.append(f'  {label:<26}{_num(fig.get("median")) + " " + unit:>12}'
                     f'{_num(fig.get("p99")) + " " + unit:>18}   '
                     f'{(entry or {}).get("target", ""):<34}'
                     f'{_verdict(entry) if entry else ""}')

    row('calibration loop', result.get('calibration_ns'), 'ns')
    row('controller step', result.get('step_us'), 'us', 'step_us')
    row('plant step (1 period)', result.get('plant_step_us'), 'us')
    row('simulation real-time', result.get('sim_rtf'), 'x', 'sim_rtf')
    row('lockstep over virtual CAN', result.get('lockstep_hz'), 'Hz', 'lockstep_hz')
    row('nodes, 1 process (virtual)', result.get('lockstep_ros_hz'), 'Hz', 'lockstep_ros_hz')
    row('nodes, 2 processes (udp)', result.get('lockstep_ros_2proc_hz'), 'Hz',
        'lockstep_ros_2proc_hz')
    row('tsic-demo, whole', result.get('demo_s'), 's', 'demo_s')
    rig = result.get('rig_timer')
    if rig is not None:
        r, e = rig['rig'], rig['echo']
        lines.append(
            f'  rig as processes, {r["rate_hz"]:g} Hz timer, {r["duration_s"]:g} s: missed '
            f'{r["missed"]}/{r["cycles"] - r["boot_cycles"]} (longest run '
            f'{r["longest_missed_run"]}, steal {_num(r.get("steal_pct"))} %), fault: '
            f'{r["fault"] or "none"}{_exit_note(r)}; bare echo {e["missed"]}/{e["sent"]} '
            f'(longest run {e["longest_miss_streak"]}{_as_long_as_a_fault(e)}, steal '
            f'{_num(e.get("steal_pct"))} %, round trip p50 {_num(e["rtt_p50_us"])} us, p99 '
            f'{_num(e["rtt_p99_us"])} us); rig / echo {_num(rig["ratio"])}x '
            f'(p {_num(rig["excess_p"], 2)}){_stall_note(rig.get("stalls"))}   '
            f'{_verdict(tg["rig_timer"])}')
    lines.extend(_ros_lines(result.get('details') or {}))
    lines.append('')
    timer = result.get('timer') or {}
    lines.append(f'  {"timer lateness":<18}{"p50 us":>9}{"p99 us":>10}{"p99.9 us":>10}'
                 f'{"missed/cycles":>16}   result (p99, missed)')
    for rate in TIMER_RATES:
        fig = timer.get(str(rate))
        if fig is None:
            lines.append(f'  {rate} Hz: not measured')
            continue
        for label, f in ((f'{rate} Hz loop', fig), (f'{rate} Hz floor', fig['floor'])):
            verdict = ''
            if f is fig:
                verdict = (f'{_verdict(tg[f"timer_{rate}_p99"])}, '
                           f'{_verdict(tg[f"timer_{rate}_missed"])}')
            missed = f'{f["missed"]}/{f["cycles"]}'
            lines.append(f'  {label:<18}{_num(f["p50_us"]):>9}{_num(f["p99_us"]):>10}'
                         f'{_num(f["p999_us"]):>10}{missed:>16}   {verdict}')
    for rate in TIMER_RATES:
        fig = (result.get('loop_busy_us') or {}).get(str(rate)) or {}
        row(f'loop busy at {rate} Hz', {'median': fig.get('median_us'),
                                        'p99': fig.get('p99_us')}, 'us',
            f'loop_busy_{rate}_us')
    lines.append('')
    for label, key, unit in (('recorder, no drop', 'recorder_msgs_per_s', 'msgs/s'),
                             ('analysis throughput', 'analyze_msgs_per_s', 'msgs/s'),
                             ('analysis peak RSS', 'analyze_peak_rss_mb', 'MB')):
        entry = tg[key]
        lines.append(f'  {label:<26}{_num(result.get(key)) + " " + unit:>16}   '
                     f'{entry["target"]:<30}{_verdict(entry)}')
    for name, prof in (result.get('profiles') or {}).items():
        lines.append('')
        lines.append(f'  profile {name} (cProfile, own time share; '
                     f'{_num(prof["profiled_us_per_call"])} us/call under the profiler)')
        for row_ in prof['top'][:6]:
            lines.append(f'    {row_["tottime_pct"]:5.1f} % own   {row_["function"]}')
        if name.startswith(('lockstep', 'timer')):
            for row_ in prof['top_cumulative'][1:7]:
                lines.append(f'    {row_["cumtime_pct"]:5.1f} % cum.  {row_["function"]}')
    for name, text in (result.get('errors') or {}).items():
        lines.append(f'  ERROR in {name}: {text}')
    return '\n'.join(lines)


def _us(value):
    return f'{_num(value)} us'


def _ros_lines(details):
    """CPU per cycle of each thread / process behind the `ros` and `demo` figures."""
    lines = []
    ros = details.get('ros') or {}
    one = ros.get('one_process')
    if one:
        threads = one.get('threads_cpu_us_per_cycle') or {}
        core = one.get('threads_core_pct') or {}
        rec = (one.get('cpu') or {}).get('recorder') or {}
        label = {'loop_thread': 'loop', 'executor_thread': 'executor', 'main_thread': 'main',
                 'native_threads': 'native (DDS)', 'other_python_threads': 'other'}
        parts = [f'{label.get(name, name)} {_us(value)} ({_num(core.get(name))} %)'
                 for name, value in threads.items()]
        parts.append(f'recorder {_us(rec.get("cpu_us_per_cycle"))} '
                     f'({_num(rec.get("core_pct"))} %)')
        lines.append('    1 process, CPU per cycle (% of a core): ' + ', '.join(parts))
    two = ros.get('two_process')
    if two:
        parts = [f'{name} {_us(cpu.get("cpu_us_per_cycle"))} ({_num(cpu.get("core_pct"))} %, '
                 f'busiest thread {_num(cpu.get("busiest_thread_pct"))} %)'
                 for name, cpu in (two.get('cpu') or {}).items() if cpu]
        lines.append('    2 processes, CPU per cycle: ' + ', '.join(parts))
    for run in (details.get('demo') or {}).get('runs') or []:
        phases = run.get('phases_s') or {}

        def joined(suffix):
            return '+'.join(_num(v, 2) for k, v in phases.items() if k.endswith(suffix))

        cpu = run.get('cpu_s') or {}
        lines.append(f'    demo {_num(run["wall_s"])} s = set-ups {joined("_setup_s") or "-"}'
                     f', runs {joined("_run_s") or "-"}, teardown '
                     f'{_num(phases.get("teardown_s"), 2)}, analysis '
                     f'{_num(phases.get("analysis_s"), 2)}; CPU: demo process '
                     f'{_num(cpu.get("demo_process"))} s, its recorders '
                     f'{_num(cpu.get("recorder_processes"))} s')
    return lines


def main(argv=None):
    """Entry point of `tsic-bench`; returns the exit code (1 if a figure failed)."""
    return run_cli(PROG, _main, sys.argv[1:] if argv is None else argv)


def _main(argv):
    args = _parser().parse_args(argv)
    name = args.scale or os.environ.get('TSIC_BENCH_SCALE') or (
        'quick' if args.quick else 'full')
    if name not in SCALES:
        raise UsageError(f'unknown scale {name!r} (TSIC_BENCH_SCALE)')
    sections = SECTIONS
    if args.only:
        sections = tuple(s.strip() for s in args.only.split(',') if s.strip())
        unknown = [s for s in sections if s not in SECTIONS]
        if unknown:
            raise UsageError(f'unknown section {unknown[0]!r} (known: {", ".join(SECTIONS)})')
    for value, what in ((args.timer_duration, '--timer-duration'),
                        (args.analyze_duration, '--analyze-duration')):
        if value is not None and not value > 0:
            raise UsageError(f'{what} must be > 0')
    if not 0.0 <= args.rig_stall_ms <= STALL_MAX_MS:
        raise UsageError(f'--rig-stall-ms must be 0..{STALL_MAX_MS:g} (ms), not '
                         f'{args.rig_stall_ms:g}')
    if args.rig_stall_ms and 'rig' not in sections:
        raise UsageError('--rig-stall-ms stalls the rig section, which --only leaves out')
    result = run(SCALES[name], sections, args.timer_duration, args.analyze_duration,
                 args.workdir, not args.no_realtime, args.rig_stall_ms)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(table(result))
    return 1 if result['errors'] else 0


if __name__ == '__main__':
    sys.exit(main())
