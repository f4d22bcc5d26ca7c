"""The controller node's `limits.*` (issue 11, item 1): live changes within the hard limits,
the setpoint step, a trajectory beyond the position limit, /diagnostics. One rig."""

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from nodes_harness import Rig, wait_for

LIMITS = {'limits.position_min_rad': -1.0, 'limits.position_max_rad': 1.0,
          'limits.velocity_max_rad_s': 1.0}


@pytest.fixture(scope='module')
def rig():
    rig = Rig(controller=LIMITS)
    rig.diagnostics = []
    rig.probe.create_subscription(DiagnosticArray, '/diagnostics', lambda m: rig.diagnostics
                                  .append({kv.key: kv.value for kv in m.status[0].values}), 10)
    rig.wait_running()
    # A message sent before discovery matched the subscriber would be lost.
    wait_for(lambda: rig.traj_pub.get_subscription_count() > 0
             and rig.setpoint_pub.get_subscription_count() > 0, 30, 'the input topics')
    yield rig
    rig.close()


def _set(rig, name, value):
    return rig.controller.set_parameters([Parameter(name, value=value)])[0]


def test_a_live_change_beyond_a_hard_limit_is_rejected_naming_both(rig):
    for name, value, named in (
            ('limits.position_max_rad', 12.0, 'hard_position_max_rad'),
            ('limits.velocity_max_rad_s', 20.0, 'hard_velocity_max_rad_s'),
            ('control.tau_m_max_nm', 0.9, 'limits.hard_tau_m_max_nm')):
        old = rig.controller.get_parameter(name).value
        result = _set(rig, name, value)
        assert not result.successful
        assert name.split('.')[1] in result.reason and named in result.reason, result.reason
        assert rig.controller.get_parameter(name).value == old
    result = _set(rig, 'limits.hard_position_max_rad', 20.0)
    assert not result.successful and 'fixed at configure' in result.reason
    # within the hard limit: live, in the loop
    assert _set(rig, 'limits.position_max_rad', 5.0).successful
    wait_for(lambda: rig.loop.limits.position_max_rad == 5.0, 10, 'the new limit in the loop')
    assert _set(rig, 'limits.position_max_rad', 1.0).successful
    wait_for(lambda: any(d.get('limits', '').startswith('[-1, 1] rad, |v| ≤ 1 rad/s')
                         for d in rig.diagnostics[-3:]), 60, 'the limits on /diagnostics')
    hard = rig.diagnostics[-1]['hard_limits']
    assert hard == '[-10, 10] rad, |v| ≤ 10 rad/s, |τm| ≤ 0.64 N·m'


def test_a_trajectory_beyond_the_position_limit_is_rejected_and_counted(rig):
    before = rig.controller.rejected_inputs
    rig.follow([(0.5, 0.5), (1.0, 1.5)])
    wait_for(lambda: rig.controller.rejected_inputs > before, 30, 'the rejection')
    rig.run_cycles(100)
    assert all(abs(s['theta_cmd_rad']) < 1e-9 for _, s in rig.states[-50:])
    assert not rig.loop.faulted


def test_a_setpoint_step_is_rejected_or_joined_as_configured(rig):
    rejected = rig.loop.stats.rejected_commands
    rig.setpoint_pub.publish(JointState(name=['tsic_joint'], position=[0.5]))
    wait_for(lambda: rig.loop.stats.rejected_commands > rejected, 30, 'the rejection')
    assert rig.loop.setpoint_joins == 0
    assert _set(rig, 'limits.on_violation', 'clip').successful
    wait_for(lambda: rig.loop.limits.on_violation == 'clip', 10, 'clip in the loop')
    start = len(rig.states)
    rig.setpoint_pub.publish(JointState(name=['tsic_joint'], position=[0.5]))
    wait_for(lambda: rig.states and rig.states[-1][1]['theta_cmd_rad'] == 0.5, 60,
             'the joined setpoint')
    assert rig.loop.setpoint_joins == 1
    commands = [s['theta_cmd_rad'] for _, s in rig.states[start:]]
    steps = [b - a for a, b in zip(commands, commands[1:])]
    assert max(steps) <= 1.0e-3 * (1 + 1e-6)  # at most v_max (1 rad/s) per 1 ms period
    assert sum(0.0 < c < 0.5 for c in commands) > 400  # the 0.47 s quintic, not a jump
    assert not rig.loop.faulted
