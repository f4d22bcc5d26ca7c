"""The fault table of `make test-faults` (tsic_ros.tools.fault_table), row by row."""

import dataclasses
import math
import subprocess
import sys

import pytest

from tsic_ros.tools.fault_table import (SCENARIOS, Outcome, format_table, largest,
                                        run_scenario)


@pytest.mark.parametrize('scenario', SCENARIOS, ids=[s.name for s in SCENARIOS])
def test_each_fault_is_detected_with_zero_torque_and_recovered(scenario):
    out = run_scenario(scenario)
    print('\n'.join(format_table([out])))
    assert (out.detected_cycles is not None) == scenario.faults, out
    assert out.max_torque_after_nm == 0.0
    # The bus carried commands, none beyond the controller's limit.
    assert 0.0 < out.max_command_nm <= out.torque_limit_nm == 0.64
    assert out.recovered == scenario.recovers, out.reset_answer
    if scenario.faults:
        assert out.reason
    if scenario.within_cycles is not None:
        assert out.detected_cycles <= scenario.within_cycles
    if not scenario.unseen:
        assert out.silent_cycles == 0  # the joint stays published, faulted or not
    assert out.right(scenario)


def test_a_row_is_wrong_when_its_figures_are():
    emcy = next(s for s in SCENARIOS if s.within_cycles is not None)
    good = Outcome(emcy.name, detected_cycles=0, max_command_nm=0.5, torque_limit_nm=0.64,
                   recovered=True)
    assert good.right(emcy)
    for bad in (dict(max_torque_after_nm=math.nan), dict(max_torque_after_nm=0.1),
                dict(max_command_nm=math.nan), dict(max_command_nm=0.65),
                dict(detected_cycles=emcy.within_cycles + 1), dict(detected_cycles=None),
                dict(silent_cycles=1), dict(recovered=False)):
        assert not dataclasses.replace(good, **bad).right(emcy), bad


def test_largest_keeps_a_nan_wherever_it_stands():
    assert largest(0.0, 0.5) == 0.5 and largest(0.5, 0.0) == 0.5
    assert math.isnan(largest(math.nan, 1.0)) and math.isnan(largest(1.0, math.nan))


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
