"""The fault table of `make test-faults` (tsic_ros.tools.fault_table), row by row."""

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
    if scenario.inject is None or scenario.inject.mode != 'silent':
        assert out.silent_cycles == 0  # the joint stays published, faulted or not
