"""The fault table of `make test-faults` (tsic_ros.tools.fault_table), row by row."""

import subprocess
import sys

import pytest

from tsic_ros.tools.fault_table import SCENARIOS, format_table, run_scenario


@pytest.mark.parametrize('scenario', SCENARIOS, ids=[s.name for s in SCENARIOS])
def test_each_fault_is_detected_with_zero_torque_and_recovered(scenario):
    out = run_scenario(scenario)
    print('\n'.join(format_table([out])))
    assert (out.detected_cycles is not None) == scenario.faults, out
    assert out.max_torque_after_nm == 0.0
    assert out.recovered == scenario.recovers, out.reset_answer
    if scenario.faults:
        assert out.reason
    if scenario.inject is None or scenario.inject.mode not in ('silent', 'stale'):
        assert out.silent_cycles == 0  # the joint stays published, faulted or not


def run_table(*args):
    return subprocess.run([sys.executable, '-m', 'tsic_ros.tools.fault_table', *args],
                          capture_output=True, text=True, timeout=120)


def test_only_runs_the_rows_asked_for():
    proc = run_table('--only', 'stale', '--only', 'EMCY')
    assert proc.returncode == 0, proc.stderr
    rows = [line.split('  ')[0] for line in proc.stdout.splitlines()[3:]]
    assert rows == ['EMCY (overcurrent)', 'drive replies stale']


@pytest.mark.parametrize('args, named', [
    (('--only', 'no such row'), '--only no such row'),
    (('--interface', 'no_such_interface', '--only', 'EMCY'), 'no_such_interface'),
])
def test_bad_options_are_one_line_and_exit_2(args, named):
    proc = run_table(*args)
    assert proc.returncode == 2
    assert proc.stdout == ''
    line, = proc.stderr.splitlines()
    assert line.startswith('fault_table: error: ') and named in line
