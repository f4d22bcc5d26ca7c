"""Controller and plant nodes closing the loop over python-can's in-process `virtual` bus.

Quick coverage of the nodes; the same loop over real SocketCAN runs in the vcan suite.
"""

import math

import numpy as np
import pytest
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from nodes_harness import Rig, rmse, trajectory_msg, wait_for
from tsic_ros.sim.simulate import simulate
from tsic_ros.control.params import ControllerParams
from tsic_ros.control.trajectory import point_to_point
from tsic_ros.plant.params import PlantParams, Scenario


@pytest.fixture
def rig():
    rig = Rig()
    rig.wait_running()
    yield rig
    rig.close()


def test_trajectory_is_tracked_like_offline(rig):
    def started():
        return rig.states and max(s['theta_cmd_rad'] for _, s in rig.states[-200:]) > 0.0

    # A message sent before discovery matched the subscriber is lost: send until it runs.
    for _ in range(30):
        rig.traj_pub.publish(trajectory_msg('tsic_joint', [(2.0, 1.0)]))
        try:
            wait_for(started, 2.0, 'the trajectory to start')
            break
        except TimeoutError:
            continue
    wait_for(lambda: rig.states and rig.states[-1][1]['theta_cmd_rad'] > 0.5, 600,
             'the trajectory to pass half way')
    # Judge by what the probe received (it may lag the loop): the end, then 0.5 s more.
    wait_for(lambda: rig.states[-1][1]['theta_cmd_rad'] >= 1.0 - 1e-9, 600,
             'the trajectory to end')
    t_end = rig.states[-1][0]
    wait_for(lambda: rig.states[-1][0] >= t_end + 0.5, 600, 'the joint to settle')
    moving = [s for _, s in rig.states if 0.0 < s['theta_cmd_rad'] < 1.0 - 1e-9]
    assert len(moving) > 200
    over_can = rmse([(s['theta_cmd_rad'], s['theta_l_rad']) for s in moving])
    offline = simulate(ControllerParams(ts_s=1e-3), PlantParams(), Scenario(),
                       point_to_point(0.5, 2.5, 0.0, 1.0), 3.0)
    err = (offline['theta_cmd_rad'] - offline['theta_l_rad'])[
        (offline['t_s'] > 0.5) & (offline['t_s'] < 2.5)]
    offline_rmse = float(np.sqrt(np.mean(err ** 2)))
    assert over_can < 2.0 * offline_rmse
    assert abs(rig.states[-1][1]['theta_l_rad'] - 1.0) < 0.01
    assert not rig.loop.faulted


def test_bad_setpoints_and_trajectories_are_rejected(rig):
    before = rig.controller.rejected_inputs
    bad = JointState(name=['tsic_joint'], position=[math.nan])
    rig.setpoint_pub.publish(bad)
    rig.setpoint_pub.publish(JointState(name=['tsic_joint'], position=[math.inf]))
    rig.setpoint_pub.publish(JointState(name=['other_joint'], position=[0.1]))
    rig.traj_pub.publish(trajectory_msg('tsic_joint', [(1.0, 0.2), (0.5, 0.3)]))
    rig.traj_pub.publish(trajectory_msg('wrong_joint', [(1.0, 0.2)]))
    wait_for(lambda: rig.controller.rejected_inputs - before >= 5, 20, 'five rejections')
    rig.run_cycles(200)
    assert not rig.loop.faulted
    assert all(abs(s['theta_cmd_rad']) < 1e-9 for _, s in rig.states[-50:])
    assert all(math.isfinite(s['tau_m_nm']) for _, s in rig.states)


def test_parameter_out_of_range_is_rejected_and_old_value_kept(rig):
    result = rig.controller.set_parameters([Parameter('control.jc_min_kgm2', value=5000.0)])
    assert not result[0].successful
    assert 'jc_min_kgm2' in result[0].reason
    assert rig.controller.get_parameter('control.jc_min_kgm2').value == 0.0225
    result = rig.controller.set_parameters([Parameter('control.g_dob_rad_s', value=-1.0)])
    assert not result[0].successful and 'g_dob_rad_s' in result[0].reason
    # A gain is live-tunable: accepted and handed to the running loop.
    result = rig.controller.set_parameters([Parameter('control.kp', value=120.0)])
    assert result[0].successful
    wait_for(lambda: rig.loop.controller.params.kp == 120.0, 10, 'the retune')
    # So are the gravity model and its payload; the feedback law is not.
    result = rig.controller.set_parameters([Parameter('control.gravity_model', value=True),
                                            Parameter('control.payload_mass_kg', value=0.3)])
    assert all(r.successful for r in result)
    # At rest near 0 rad (horizontal): g·(0.5 kg·0.1 m + 0.3 kg·0.2 m) = 1.08 N·m.
    wait_for(lambda: abs(rig.loop.controller.snapshot().tau_g_nm - 1.079) < 0.01, 10,
             'the modelled weight with its payload')
    result = rig.controller.set_parameters([Parameter('control.feedback', value='paper')])
    assert not result[0].successful and 'feedback' in result[0].reason
    result = rig.controller.set_parameters([Parameter('control.feedback', value='bogus')])
    assert not result[0].successful and 'feedback' in result[0].reason


def test_unknown_ids_and_wrong_lengths_are_counted_not_fatal(rig):
    from tsic_ros.hal.transport import CanTransport
    with CanTransport('virtual', rig.channel) as intruder:
        intruder.send(0x123, b'\x01\x02')
        intruder.send(0x181, b'\x00\x01')  # FEEDBACK id with a wrong DLC
    rig.run_cycles(100)
    counters = rig.loop.link.diagnostics()
    assert counters['unknown_id'] >= 1
    assert counters['bad_dlc'] >= 1
    assert not rig.loop.faulted


def test_silent_drive_faults_with_zero_torque(rig):
    max_missed = rig.controller.get_parameter('loop.max_missed_cycles').value
    rig.plant.close()  # the drive stops answering
    wait_for(lambda: rig.loop.faulted, 30, 'the fault')
    assert 'silent' in rig.loop.fault_reason
    assert rig.loop.stats.missed_feedback <= max_missed + 1
    assert rig.loop.tau_m_nm == 0.0


def _reset_fault(rig):
    from std_srvs.srv import Trigger

    client = rig.probe.create_client(Trigger, '/controller/reset_fault')
    assert client.wait_for_service(timeout_sec=30)
    future = client.call_async(Trigger.Request())
    wait_for(future.done, 30, 'the reset_fault answer')
    rig.probe.destroy_client(client)
    return future.result()


def test_reset_fault_is_refused_while_the_drive_is_silent(rig):
    rig.plant.close()
    wait_for(lambda: rig.loop.faulted, 30, 'the fault')
    answer = _reset_fault(rig)
    assert not answer.success
    assert 'the cause persists' in answer.message and 'silent' in answer.message
    assert rig.loop.faulted


def test_a_collision_fault_is_published_and_reset_over_the_service():
    """Into a wall with collision.reaction fault: the joint is still published while
    faulted (controller_state `fault` 1, torque 0), and ~/reset_fault brings it back."""
    rig = Rig(controller={'collision.reaction': 'fault', 'collision.torque_nm': 1.0},
              plant={'scenario.wall': True, 'scenario.wall_angle_rad': 0.2})
    try:
        rig.wait_running()
        rig.follow([(1.0, 0.5)])
        wait_for(lambda: rig.loop.faulted, 60, 'the collision fault')
        assert 'collision' in rig.loop.fault_reason
        wait_for(lambda: any(v['fault'] == 1.0 for _, v in rig.states), 30,
                 'a state flagged as faulted')
        flagged = [v for _, v in rig.states if v['fault'] == 1.0]
        assert all(v['tau_m_nm'] == 0.0 for v in flagged)
        # Reset once the joint, unpowered, has come to rest: reset in its rebound off the
        # wall, it holds where it was and the rebound trips the reflex again (seen 2 in 12).
        target = rig.cycles() + 1000
        wait_for(lambda: rig.cycles() >= target, 60, '1000 faulted cycles')
        answer = _reset_fault(rig)
        assert answer.success and 'collision' in answer.message
        rig.run_cycles(200)
        assert not rig.loop.faulted
    finally:
        rig.close()


def test_a_drive_fault_recovers_by_deactivate_and_activate(rig):
    """EMCY from the drive (its code named), then the lifecycle way back: deactivate and
    activate send the drive a fault reset and start a new loop from where the joint is."""
    plant = rig.plant
    assert plant.set_parameters([Parameter('inject.emcy_code', value=7),
                                 Parameter('inject.mode', value='emcy')])[0].successful
    wait_for(lambda: rig.loop.faulted, 30, 'the EMCY fault')
    assert 'drive fault: load_encoder' in rig.loop.fault_reason
    assert plant.set_parameters([Parameter('inject.mode', value='none')])[0].successful
    faulted = rig.loop
    rig.controller.trigger_deactivate()
    rig.controller.trigger_activate()
    rig.wait_running()
    assert rig.loop is not faulted
    rig.run_cycles(200)
    assert not rig.loop.faulted, rig.loop.fault_reason
    rig.follow([(0.5, 0.1)])
    rig.run_cycles(1500)
    assert not rig.loop.faulted and abs(plant.actuator.theta_l_rad - 0.1) < 5e-3


def test_a_collision_reflex_is_reported_on_the_state_and_diagnostics():
    """collision.reaction comply into a wall: the `collision` label of
    /tsic/controller_state goes to 1, /diagnostics counts it and says what holds."""
    from diagnostic_msgs.msg import DiagnosticArray

    rig = Rig(controller={'collision.reaction': 'comply', 'collision.torque_nm': 1.0},
              plant={'scenario.wall': True, 'scenario.wall_angle_rad': 0.2})
    try:
        got = []
        rig.probe.create_subscription(DiagnosticArray, '/diagnostics',
                                      lambda m: got.append(_diagnostics_values(m)), 10)
        rig.wait_running()
        assert all(v['collision'] == 0.0 for _, v in rig.states)
        rig.follow([(1.0, 0.5)])
        wait_for(lambda: any(v['collision'] == 1.0 for _, v in rig.states), 60,
                 'a state flagged as colliding')
        wait_for(lambda: any(v.get('collisions') == '1' for v in got), 60,
                 'the collision on /diagnostics')
        values = next(v for v in got if v.get('collisions') == '1')
        assert values['collision_reflex'].startswith('comply holding since |tau_hat|')
        assert not rig.loop.faulted
    finally:
        rig.close()


# -- issue 10: per-topic rates, and the threaded publisher of timer mode ------------------

def test_publish_rates_are_parameters_with_ranges_and_change_live(rig):
    ctl = rig.controller
    for name in ('joint_states', 'torque_sensor', 'external_torque', 'controller_state'):
        assert ctl.get_parameter(f'publish.{name}_every').value == 1
    desc = ctl.describe_parameter('publish.controller_state_every')
    assert (desc.integer_range[0].from_value, desc.integer_range[0].to_value) == (1, 100000)
    result = ctl.set_parameters([Parameter('publish.controller_state_every', value=0)])
    assert not result[0].successful
    assert ctl.get_parameter('publish.controller_state_every').value == 1
    assert ctl.set_parameters([Parameter('publish.controller_state_every', value=10)])[0] \
        .successful
    # Applied when set_parameters returns; the probe lags the loop, so judge by the stamps
    # (loop time) of what it receives from a few cycles later on.
    after = rig.loop.cycle_time_s(rig.loop.stats.cycles + 5)

    def later():
        return [t for t, _ in rig.states if t > after]

    wait_for(lambda: len(later()) >= 30, 600, '30 controller states at the new rate')
    stamps = later()
    gaps = [b - a for a, b in zip(stamps, stamps[1:])]
    # Lockstep at 1 kHz: each state 10 cycles (10 ms of loop time) after the one before.
    assert all(abs(gap - 10e-3) < 1e-6 for gap in gaps), gaps
    assert not rig.loop.faulted


def _diagnostics_values(msg):
    return {kv.key: kv.value for kv in msg.status[0].values}


def test_free_run_publishes_inline_and_reports_the_mailbox(rig):
    from diagnostic_msgs.msg import DiagnosticArray

    got = []
    rig.probe.create_subscription(DiagnosticArray, '/diagnostics',
                                  lambda m: got.append(_diagnostics_values(m)), 10)
    wait_for(lambda: any('samples_put' in v for v in got), 120, 'a /diagnostics message')
    values = [v for v in got if 'samples_put' in v][-1]
    assert values['publisher'] == 'inline'  # lockstep: the loop publishes itself
    assert values['samples_put'] == '0' and values['samples_dropped'] == '0'
    assert int(values['samples_published']) > 0


def test_timer_mode_hands_samples_to_the_publisher_thread():
    """The loop puts, the thread publishes; deactivation publishes what was left."""
    from diagnostic_msgs.msg import DiagnosticArray

    rig = Rig(controller={'loop.mode': 'timer', 'loop.realtime': False})
    try:
        got = []
        rig.probe.create_subscription(DiagnosticArray, '/diagnostics',
                                      lambda m: got.append(_diagnostics_values(m)), 10)
        rig.wait_running(120)
        wait_for(lambda: len(rig.states) > 100, 120, 'controller states')
        wait_for(lambda: any(v.get('publisher') == 'thread' for v in got), 120,
                 'diagnostics of the running thread')
        # Not real time: the thread that spins the node is left as it is.
        assert [v for v in got if 'publisher' in v][-1]['executor_realtime'] == 'not applied'
        rig.controller.trigger_deactivate()
        samples = rig.controller.sample_publisher
        assert not samples.threaded
        counters = samples.diagnostics()
        assert counters['samples_put'] > 100
        # Everything the mailbox took was published before the thread ended.
        assert counters['samples_published'] == counters['samples_put']
        assert counters['samples_waiting'] == 0
        assert not rig.loop.faulted
        rig.controller.trigger_activate()  # and again: a new thread
        wait_for(lambda: samples.threaded and samples.mailbox.put_count
                 > counters['samples_put'], 120, 'the second activation')
    finally:
        rig.close()
