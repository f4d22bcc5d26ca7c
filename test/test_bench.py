"""tsic-bench runs and reports well-formed figures (a benchmark: no timing assertions).

The whole benchmark runs once at test scale (`--scale test`: every section in a few
seconds, rclpy, the recorder and the analysis as subprocesses included, and the `ros`
section's node processes; the whole `tsic-demo` is not run at that scale, its measurement
is checked on a stand-in); the checks are on the JSON's shape and that every figure is a
positive, finite number.
"""

import copy
import ipaddress
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tsic_ros.tools import bench, bench_io, bench_rig, bench_ros
from tsic_ros.tools import rig as rig_tool

EXE = Path(sys.executable).with_name('tsic-bench')
SPREAD_FIGURES = ('calibration_ns', 'step_us', 'plant_step_us', 'sim_rtf', 'lockstep_hz',
                  'lockstep_ros_hz', 'lockstep_ros_2proc_hz')
LATENESS_KEYS = ('p50_us', 'p99_us', 'p999_us', 'missed', 'cycles')
TARGET_KEYS = ('step_us', 'sim_rtf', 'lockstep_hz', 'timer_1000_p99', 'timer_1000_missed',
               'timer_2000_p99', 'timer_2000_missed', 'recorder_msgs_per_s',
               'analyze_msgs_per_s', 'analyze_peak_rss_mb', 'lockstep_ros_hz',
               'lockstep_ros_2proc_hz', 'demo_s', 'loop_busy_1000_us', 'loop_busy_2000_us',
               'rig_timer')
NOT_AT_TEST_SCALE = ('demo_s',)


def _positive(value):
    return isinstance(value, (int, float)) and not isinstance(value, bool) \
        and math.isfinite(value) and value > 0


def _non_negative(value):
    return isinstance(value, (int, float)) and math.isfinite(value) and value >= 0


@pytest.fixture(scope='module')
def report(tmp_path_factory):
    env = dict(os.environ, TSIC_BENCH_SCALE='test')
    work = tmp_path_factory.mktemp('bench')
    command = [str(EXE)] if EXE.exists() else [sys.executable, '-m', 'tsic_ros.tools.bench']
    proc = subprocess.run(command + ['--json', '--workdir', str(work)], env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout)


def test_the_rig_ran_as_processes_next_to_the_bare_echo(report):
    fig = report['rig_timer']
    echo, rig = fig['echo'], fig['rig']
    assert echo['sent'] == round(bench.SCALES['test'].rig_echo_s * 1000)
    assert 0 <= echo['missed'] <= echo['sent'] and _positive(echo['rtt_p50_us'])
    assert rig['exit_code'] == 0 and rig['rate_hz'] == 1000.0
    # The controller ran: past its boot (the drive up), cycles controlled.
    assert rig['cycles'] > rig['boot_cycles'] >= 100
    assert 0 <= rig['missed'] <= rig['cycles']
    assert 0 <= rig['longest_missed_run'] <= rig['missed']
    # Each phase's own minute of the host: its steal, from /proc/stat.
    assert 0.0 <= echo['steal_pct'] <= 100.0 and 0.0 <= rig['steal_pct'] <= 100.0
    assert 0.0 <= fig['excess_p'] <= 1.0
    assert fig['met'] == (not rig['fault'] and fig['excess_p'] >= bench_rig.SIGNIFICANCE)
    line = next(line for line in bench.table(report).splitlines()
                if 'rig as processes, 1000 Hz timer' in line)
    assert line.count('steal') == 2 and 'tsic-rig exit' not in line


def test_a_rig_that_did_not_exit_0_says_so_on_its_failed_line(report):
    failed = copy.deepcopy(report)
    how = 'recorder (pid 7) was killed by SIGKILL; stopping the others'
    failed['rig_timer']['rig'].update(exit_code=1, how_it_ended=how)
    failed['rig_timer']['met'] = False
    failed['targets'] = bench.targets(failed)
    line = next(line for line in bench.table(failed).splitlines()
                if 'rig as processes, 1000 Hz timer' in line)
    assert f', tsic-rig exit 1 ({how}); bare echo' in line and line.endswith('FAIL')


def test_an_echo_that_went_as_long_without_a_reply_as_a_fault_says_so(report):
    stalled = copy.deepcopy(report)
    stalled['rig_timer']['echo']['longest_miss_streak'] = 10
    line = next(line for line in bench.table(stalled).splitlines()
                if 'rig as processes, 1000 Hz timer' in line)
    assert '(longest run 10 >= loop.max_missed_cycles 10, steal' in line
    stalled['rig_timer']['echo']['longest_miss_streak'] = 9
    line = next(line for line in bench.table(stalled).splitlines()
                if 'rig as processes, 1000 Hz timer' in line)
    assert '(longest run 9, steal' in line


def test_a_run_with_stalls_says_so_on_its_line(report):
    assert report['rig_timer']['stalls'] is None  # none unless asked
    stalled = copy.deepcopy(report)
    stalled['rig_timer']['stalls'] = {'stall_ms': 5.0, 'every_s': 1.0, 'echo': 59, 'rig': 61,
                                      'longest_ms': 5.23}
    line = next(line for line in bench.table(stalled).splitlines()
                if 'rig as processes, 1000 Hz timer' in line)
    assert '; far ends stalled 5 ms every 1 s (echo 59, rig 61 times, longest 5.2 ms)' in line


def test_stalls_stop_the_echos_far_end_under_its_label():
    with bench_rig.Stalls(5.0, every_s=0.2) as stalls:
        echo = bench_rig.run_echo(1000.0, 1.0, stalls=stalls)
    stalled = stalls.result()
    assert stalled.echo >= 1 and stalled.rig == 0
    assert stalled.longest_ms >= 5.0  # it slept 5 ms between SIGSTOP and SIGCONT
    # A far end stopped for 5 ms cannot answer a frame sent in its first 4.4 ms: each stall
    # costs the echo at least one reply.
    assert echo.missed >= stalled.echo and echo.longest_miss_streak >= 1
    with pytest.raises(ValueError, match='0.0 ms every 1.0 s: both must be > 0'):
        bench_rig.Stalls(0.0, every_s=1.0)


def test_descendants_are_found_by_their_command_line():
    marker = 'tsic-test-marker-{}'.format(os.getpid())
    # The child's own command line must not hold the marker: it builds it.
    code = ('import subprocess, sys; p = subprocess.Popen([sys.executable, "-c", '
            '"import sys; sys.stdin.read()", "tsic-test-" + sys.argv[1]], '
            'stdin=subprocess.PIPE); print(p.pid, flush=True); sys.stdin.read(); '
            'p.stdin.close(); p.wait()')
    child = subprocess.Popen([sys.executable, '-c', code, f'marker-{os.getpid()}'],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        grandchild = int(child.stdout.readline())
        assert bench_rig.descendants(marker) == [grandchild]
        assert bench_rig.descendants(marker, root=grandchild) == []
        assert bench_rig.descendants(marker + '-not') == []
    finally:
        child.stdin.close()
        child.wait(10)


def test_the_echo_brackets_what_runs_between_its_halves():
    calls = []
    began = time.monotonic()
    echo = bench_rig.run_echo(1000.0, 0.3, between=lambda: calls.append(time.monotonic()))
    ended = time.monotonic()
    # 150 periods paced at absolute deadlines cannot take less than 0.15 s: a lower bound,
    # not a speed. The first half ran before the call, the second after it.
    assert len(calls) == 1 and calls[0] - began >= 0.14 and ended - calls[0] >= 0.14
    assert echo.sent == 300 and 0 <= echo.missed <= 300
    assert _positive(echo.rtt_p50_us) and 0.0 <= echo.steal_pct <= 100.0


def _rig_timer(rig_missed, echo_missed, fault=''):
    echo = bench_rig.EchoResult(1000.0, 60_000, echo_missed, 1, 150.0, 230.0)
    rig = bench_rig.RigRun(1000.0, 60.0, 60_500, 500, rig_missed, 1, fault, 60.0, 0)
    return bench_rig.RigTimer(echo, rig)


@pytest.mark.parametrize('rig_missed, echo_missed, met', [
    (0, 0, True), (100, 60, True),  # within twice the echo's
    (4, 1, True), (3, 0, True),     # beyond it, but by chance about as often as not
    (8, 0, False), (100, 20, False), (177, 40, False),  # beyond it by more than chance
])
def test_the_rig_is_judged_against_twice_the_echo_but_for_counting_noise(
        rig_missed, echo_missed, met):
    timer = _rig_timer(rig_missed, echo_missed)
    assert timer.met is met
    assert (timer.excess_p >= bench_rig.SIGNIFICANCE) is met


def test_the_counting_noise_is_an_exact_binomial_tail():
    # 3 against 0, the rig's periods 60 000 as the echo's: all three the rig's with
    # probability (2/3)^3.
    assert _rig_timer(3, 0).excess_p == pytest.approx((2 / 3) ** 3)
    assert _rig_timer(0, 5).excess_p == 1.0
    assert not _rig_timer(0, 0, fault='drive silent for 10 cycles').met


def test_how_the_rig_ended_is_its_failed_line_else_its_stopped_line():
    stopped = ('tsic-rig: stopping (60 s elapsed)\n'
               'tsic-rig: stopped: controller exited with 0, recorder exited with 1, '
               'plant exited with 0\n')
    assert bench_rig.how_it_ended(stopped) == ('controller exited with 0, recorder exited '
                                               'with 1, plant exited with 0')
    failed = 'tsic-rig: failed: plant (pid 9) exited with 1; stopping the others\n' + stopped
    assert bench_rig.how_it_ended(failed) == 'plant (pid 9) exited with 1; stopping the others'
    assert bench_rig.how_it_ended('[plant] stopped: nothing of the rig\n') == ''


def test_no_section_failed(report):
    assert report['errors'] == {}
    assert report['scale'] == 'test'


@pytest.mark.parametrize('key', SPREAD_FIGURES)
def test_spread_figures(report, key):
    figure = report[key]
    assert set(figure) == {'median', 'p99'}
    assert _positive(figure['median']) and _positive(figure['p99'])


def test_timer_shape(report):
    timer = report['timer']
    assert set(timer) == {'1000', '2000'}
    for rate in timer.values():
        assert set(rate) == set(LATENESS_KEYS) | {'floor'}
        assert set(rate['floor']) == set(LATENESS_KEYS)
        for figures in (rate, rate['floor']):
            for key in ('p50_us', 'p99_us', 'p999_us'):
                assert _non_negative(figures[key])
            assert figures['p50_us'] <= figures['p99_us'] <= figures['p999_us']
            assert isinstance(figures['cycles'], int) and figures['cycles'] > 0
            assert isinstance(figures['missed'], int) and 0 <= figures['missed'] \
                <= figures['cycles']
    for rate in ('1000', '2000'):
        info = report['details']['timer'][rate]
        assert info['messages_published'] > 0
        assert info['controller_fault'] is False


def test_io_figures(report):
    assert _positive(report['recorder_msgs_per_s'])
    assert _positive(report['analyze_msgs_per_s'])
    assert _positive(report['analyze_peak_rss_mb'])
    stages = report['details']['recorder']['stages']
    assert stages and all(s['published'] > 0 for s in stages)
    analysis = report['details']['analyze']
    assert analysis['messages_read'] == analysis['bag_messages'] > 0


def test_targets_and_profiles(report):
    targets = report['targets']
    assert set(targets) == set(TARGET_KEYS)
    for key, entry in targets.items():
        assert isinstance(entry['target'], str)
        if key in NOT_AT_TEST_SCALE:
            assert entry['pass'] is None and entry['value'] is None
            continue
        assert entry['pass'] in (True, False)
        assert _non_negative(entry['value'])
    for name in ('controller_step', 'plant_step', 'lockstep_cycle', 'timer_cycle_1000hz',
                 'lockstep_ros_loop_thread', 'lockstep_ros_executor_thread'):
        profile = report['profiles'][name]
        assert profile['top'] and all(_non_negative(r['tottime_pct']) for r in profile['top'])
    # The controller's inputs are a real closed-loop run, replayed exactly.
    assert report['details']['inputs']['replay_reproduces_torques'] is True


def test_loop_busy(report):
    for rate in ('1000', '2000'):
        fig = report['loop_busy_us'][rate]
        assert _positive(fig['median_us']) and fig['p99_us'] >= fig['median_us']
        assert fig['cycles'] > 0 and fig['dropped'] >= 0


def test_ros_details(report):
    one = report['details']['ros']['one_process']
    assert one['cycles'] > 0 and one['blocks'] >= 1
    assert one['controller_fault'] is False and one['recorder_exit_code'] == 0
    assert one['recorder_subscribed'] >= 1
    assert _positive(one['threads_cpu_us_per_cycle']['loop_thread'])
    assert _non_negative(one['cpu']['recorder']['cpu_us_per_cycle'])
    assert _positive(one['calibration_ns_before']['median'])
    two = report['details']['ros']['two_process']
    assert two['cycles'] > 0
    assert ipaddress.IPv6Address(two['channel']) in ipaddress.IPv6Network('ff11::/16')
    assert set(two['cpu']) == {'plant', 'controller', 'recorder', 'bench_probe'}
    for cpu in two['cpu'].values():
        assert _non_negative(cpu['cpu_us_per_cycle']) and _non_negative(cpu['core_pct'])
    assert set(two['exit_codes']) == {'plant', 'controller', 'recorder_2proc'}
    assert report['details']['demo'] == {'skipped': 'not run at test scale'}


# A stand-in for tsic-demo: its progress lines (carriage returns included), its analysis.
FAKE_DEMO = r"""
import sys, time
print('tsic-demo: CAN virtual:(private), bags in x', flush=True)
for label, total in (('tracking', 2.5), ('contact_without_ate', 2.3),
                     ('contact_with_ate', 2.3)):
    time.sleep(0.05)
    for i in range(3):
        print(f'\r  {label}: {i * total / 2:4.2f} / {total:.2f} s simulated', end='',
              flush=True)
        time.sleep(0.02)
    print()
print('\n== tracking')
print('  tracking RMSE 0.005 rad')
sys.exit(int(sys.argv[1]))
"""


def test_demo_figures_on_a_stand_in(tmp_path):
    command = [sys.executable, '-c', FAKE_DEMO, '0']
    figure, details = bench_ros.demo_figures(str(tmp_path), dict(os.environ), 2,
                                             command=command)
    assert set(figure) == {'median', 'p99'} and _positive(figure['median'])
    assert len(details['runs']) == 2
    phases = details['runs'][0]['phases_s']
    for name in bench_ros.DEMO_PHASES:
        assert _non_negative(phases[f'{name}_setup_s'])
        assert _positive(phases[f'{name}_run_s'])
    assert _non_negative(phases['analysis_s'])
    assert sum(phases.values()) <= details['runs'][0]['wall_s'] + 1e-6
    with pytest.raises(RuntimeError, match='exited with 3'):
        bench_ros.demo_figures(str(tmp_path), dict(os.environ), 1,
                               command=[sys.executable, '-c', FAKE_DEMO, '3'])


def test_stop_kills_a_child_that_ignores_sigint():
    proc = subprocess.Popen([sys.executable, '-c',
                             'import signal, time; signal.signal(signal.SIGINT, '
                             'signal.SIG_IGN); print(1, flush=True); time.sleep(60)'],
                            stdout=subprocess.PIPE)
    proc.stdout.readline()  # its handler is in place
    # Killed, not waited for: it would sleep 60 s and exit 0.
    assert bench_ros.stop(proc, 0.5) == -signal.SIGKILL
    proc.stdout.close()


def test_the_two_process_bus_stays_on_the_host_on_a_port_nobody_holds():
    for pid in (1, 0x7473, 0xffff, 0x10000, 4194304):
        group = ipaddress.IPv6Address(rig_tool.multicast_group(pid))
        assert group in ipaddress.IPv6Network('ff11::/16')  # interface-local scope
    assert rig_tool.multicast_group(5) != rig_tool.multicast_group(6)
    # Below the kernel's ephemeral ports, which DDS's sockets take at any moment.
    with open('/proc/sys/net/ipv4/ip_local_port_range') as f:
        ephemeral_low = int(f.read().split()[0])
    assert 1024 < rig_tool.PORT_BASE < rig_tool.PORT_BASE + rig_tool.PORT_SPAN <= ephemeral_low
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as held:  # IPv4 only, no reuse
        held.bind(('0.0.0.0', rig_tool.PORT_BASE + 7))
        assert rig_tool.free_port(pid=7) != held.getsockname()[1]


def test_table_in_process(capsys):
    domain = os.environ.get('ROS_DOMAIN_ID')
    assert bench.main(['--scale', 'test', '--only', 'calibration,step']) == 0
    out = capsys.readouterr().out
    assert 'controller step' in out and 'median <= 5 us' in out
    assert 'timer lateness' in out  # not measured, still listed
    assert os.environ.get('ROS_DOMAIN_ID') == domain  # the caller's environment is kept


def test_bad_arguments(capsys):
    assert bench.main(['--only', 'nonsense']) == 2
    assert bench.main(['--timer-duration', '0']) == 2
    assert bench.main(['--rig-stall-ms', '-1']) == 2
    assert bench.main(['--rig-stall-ms', 'nan']) == 2
    assert bench.main(['--only', 'step', '--rig-stall-ms', '5']) == 2
    err = capsys.readouterr().err
    assert err.count('tsic-bench:') == 5 and err.count('--rig-stall-ms must be 0..500') == 2
    assert 'stalls the rig section, which --only leaves out' in err


def _stage(target, achieved, lost=0, published=100_000):
    return {'target_msgs_per_s': target, 'achieved_msgs_per_s': achieved,
            'published': published, 'lost': lost}


def test_the_recorder_is_judged_on_the_rate_it_was_offered_and_kept():
    # stop 22's run: the 20 k stage kept all it was offered, its publisher 0.0015 % short
    assert bench_io.lossless_rate([_stage(10_000, 9_999.9), _stage(20_000, 19_999.7),
                                   _stage(30_000, 29_990.0, lost=1_064)]) == 20_000
    # a publisher that fell short by more than its tolerance: what it achieved
    assert bench_io.lossless_rate([_stage(40_000, 39_779.6)]) == 39_779.6
    assert bench_io.lossless_rate([_stage('max', 41_234.5)]) == 41_234.5
    assert bench_io.lossless_rate([_stage(4_000, 4_000.0, lost=1),
                                   _stage(8_000, 8_000.0, published=0)]) == 0.0


def test_targets_logic():
    fig = {'p50_us': 1.0, 'p99_us': 100.0, 'p999_us': 200.0, 'missed': 10, 'cycles': 1000}
    result = {'step_us': {'median': 4.0, 'p99': 9.0}, 'sim_rtf': {'median': 10.0, 'p99': 5.0},
              'lockstep_hz': None, 'recorder_msgs_per_s': 25000.0,
              'analyze_msgs_per_s': 1000.0, 'analyze_peak_rss_mb': 100.0,
              'timer': {'1000': dict(fig, floor=dict(fig, p99_us=60.0, missed=9)),
                        '2000': dict(fig, floor=dict(fig, p99_us=40.0, missed=0))}}
    t = bench.targets(result)
    assert t['step_us']['pass'] is True and t['sim_rtf']['pass'] is False
    assert t['lockstep_hz']['pass'] is None
    assert t['timer_1000_p99']['pass'] is True and t['timer_1000_missed']['pass'] is True
    assert t['timer_2000_p99']['pass'] is False and t['timer_2000_missed']['pass'] is False
    assert t['recorder_msgs_per_s']['pass'] is True
    assert t['analyze_msgs_per_s']['pass'] is False
    assert t['analyze_peak_rss_mb']['pass'] is True
    assert t['lockstep_ros_hz']['pass'] is None and t['demo_s']['pass'] is None
    t = bench.targets(dict(result, lockstep_ros_hz={'median': 2500.0, 'p99': 900.0},
                           lockstep_ros_2proc_hz={'median': 1500.0, 'p99': 900.0},
                           demo_s={'median': 29.0, 'p99': 31.0}))
    assert t['lockstep_ros_hz']['pass'] is True and t['lockstep_ros_2proc_hz']['pass'] is False
    assert t['demo_s']['pass'] is True
