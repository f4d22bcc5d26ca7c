"""The loop's faults (issue 11, item 3): detected, torque zero, still seen, reset or not."""

import math

import pytest

from tsic_ros.control.collision import CollisionParams
from tsic_ros.control.limits import JointLimits
from tsic_ros.hal.faults import DriveState
from tsic_ros.hal.transport import (CAN_ERR_BUSOFF, CAN_ERR_CRTL, CAN_ERR_CRTL_ACTIVE,
                                    CAN_ERR_CRTL_RX_PASSIVE, CAN_ERR_CRTL_RX_WARNING,
                                    CAN_ERR_CRTL_TX_WARNING, CAN_ERR_RESTARTED, error_frame)
from tsic_ros.hal.virtual_drive import InjectConfig
from tsic_ros.plant.params import Scenario
from tsic_ros.runtime.control_loop import Hold, ResetFault
from tsic_ros.runtime.pacing import SteppedClock
from tsic_ros.tools.loop_rig import LoopRig


@pytest.fixture
def rigs():
    made = []

    def make(**kwargs):
        made.append(LoopRig(**kwargs))
        return made[-1]
    yield make
    for rig in made:
        rig.close()


def _after_fault(rig):
    return [s for s in rig.samples if s.state.fault]


def test_encoders_that_disagree_fault_and_the_reset_is_refused_while_they_do(rigs):
    """A load encoder configured backwards: moving, θm/n − θl drifts; past the limit the
    loop faults, sends zero torque, and keeps publishing the joint flagged as faulted."""
    rig = rigs(encoder={'direction_l': -1}, loop={'max_encoder_disagreement_rad': 0.05})
    rig.run(0.02)
    rig.move([1.0], [0.3])
    rig.run(1.0)
    assert rig.loop.faulted and 'encoders disagree' in rig.loop.fault_reason
    faulted = _after_fault(rig)
    assert faulted and all(s.tau_m_nm == 0.0 for s in faulted)
    assert rig.drive.state == DriveState.DISABLED  # the loop disabled it
    ok, reason = rig.reset_fault()
    assert not ok and 'the cause persists' in reason and 'encoders disagree' in reason
    assert rig.loop.faulted


def test_a_collision_fault_resets_and_the_joint_holds_then_moves(rigs):
    rig = rigs(collision=CollisionParams(reaction='fault', torque_nm=1.0),
               scenario=Scenario(wall=True, wall_angle_rad=0.2))
    rig.run(0.02)
    rig.move([1.0], [0.5])
    rig.run(1.5)
    assert rig.loop.faulted and 'collision' in rig.loop.fault_reason
    ok, reason = rig.reset_fault()
    assert ok and 'collision' in reason
    assert not rig.loop.faulted and rig.loop.fault_reason == ''
    rig.run(0.5)
    assert rig.drive.state == DriveState.ENABLED
    held = rig.samples[-1].theta_cmd_rad
    assert abs(held - rig.plant.theta_l_rad) < 0.02  # holds where it was, by the wall
    rig.move([1.0], [0.0])
    rig.run(2.0)
    assert not rig.loop.faulted and abs(rig.plant.theta_l_rad) < 0.01
    assert all(math.isfinite(s.tau_m_nm) and abs(s.tau_m_nm) <= 0.64 for s in rig.samples)


def test_setpoints_are_ignored_while_faulted_and_the_recovery_holds_the_joint(rigs):
    rig = rigs()
    rig.run(0.05)
    rig.drive.inject = InjectConfig(mode='emcy')
    rig.run(0.01)
    assert rig.loop.faulted
    rig.drive.inject = InjectConfig()
    before = rig.loop.stats.ignored_commands
    for position_rad in (0.3, 0.4):
        rig.loop.submit(Hold(position_rad))
    rig.move([1.0], [0.5])
    rig.run(0.05)
    assert rig.loop.stats.ignored_commands - before == 3
    assert sum('ignored while faulted' in text for _, text in rig.logs) == 1
    assert all(abs(s.theta_cmd_rad) < 1e-3 and s.tau_m_nm == 0.0 for s in _after_fault(rig))
    for _ in range(3):  # the drive clears the fault it latched at the first reset
        ok, _reason = rig.reset_fault()
        if ok:
            break
    assert ok
    rig.run(0.5)
    # None of them took effect: the joint holds where it was.
    assert abs(rig.samples[-1].theta_cmd_rad) < 1e-3 and abs(rig.plant.theta_l_rad) < 1e-3
    rig.loop.submit(Hold(0.05))
    rig.run(1.0)
    assert rig.loop.stats.ignored_commands - before == 3
    assert abs(rig.plant.theta_l_rad - 0.05) < 5e-3


def test_a_lost_heartbeat_faults(rigs):
    """The drive answers every SYNC but its DRIVE_STATUS stops coming (here: only once,
    when it is enabled): after heartbeat_timeout_cycles the loop faults."""
    rig = rigs(drive={'heartbeat_every': 1_000_000}, supervise_heartbeat=True,
               loop={'heartbeat_timeout_cycles': 50})
    rig.run(0.2)
    assert rig.loop.faulted and 'heartbeat lost' in rig.loop.fault_reason
    first = _after_fault(rig)[0].t_s  # the joint is still published, flagged
    assert 0.050 <= first <= 0.060
    ok, reason = rig.reset_fault()
    assert not ok and 'heartbeat lost' in reason


def test_reset_when_not_faulted_says_so(rigs):
    rig = rigs()
    rig.run(0.05)
    assert rig.reset_fault() == (True, 'not faulted')


# -- the CAN bus: error-passive and bus-off (error frames from a peer, as SocketCAN) ------

def test_bus_off_faults_at_once_and_the_reset_waits_for_the_restart(rigs):
    rig = rigs()
    rig.run(0.02)
    rig.move([1.0], [0.3])
    rig.run(0.2)
    assert not rig.loop.faulted
    cycles = len(rig.samples)
    rig.send_from_peer(error_frame(CAN_ERR_BUSOFF))
    rig.run(0.01)
    assert rig.loop.faulted and 'CAN bus-off' in rig.loop.fault_reason
    assert rig.loop.fault_reason.count(rig.ends[0].name) == 1  # names the bus
    faulted = _after_fault(rig)
    assert rig.samples[cycles] is faulted[0]  # the very next cycle: no sample unflagged
    assert all(s.tau_m_nm == 0.0 for s in faulted) and rig.loop.tau_m_nm == 0.0
    assert rig.drive.state == DriveState.DISABLED
    assert rig.link.diagnostics()['bus_state'] == 'BUS_OFF'
    ok, reason = rig.reset_fault()
    assert not ok and 'the cause persists' in reason and 'bus-off' in reason
    rig.send_from_peer(error_frame(CAN_ERR_RESTARTED))  # ip link … restart / restart-ms
    rig.run(0.01)
    ok, reason = rig.reset_fault()
    assert ok and 'bus-off' in reason and not rig.loop.faulted
    rig.run(0.1)
    assert rig.drive.state == DriveState.ENABLED and not rig.samples[-1].state.fault


def test_error_passive_faults_and_warning_is_only_a_diagnostic(rigs):
    rig = rigs()
    rig.run(0.05)
    rig.send_from_peer(error_frame(CAN_ERR_CRTL, CAN_ERR_CRTL_TX_WARNING, tx_errors=96))
    rig.run(0.1)
    assert not rig.loop.faulted  # a noisy bus, repaired by CAN's retransmission
    values = rig.link.diagnostics()
    assert values['bus_state'] == 'ERROR_WARNING' and values['error_warning'] == 1
    assert values['tx_error_counter'] == 96
    rig.send_from_peer(error_frame(CAN_ERR_CRTL, CAN_ERR_CRTL_RX_PASSIVE, rx_errors=128))
    rig.run(0.01)
    assert rig.loop.faulted and 'CAN error-passive' in rig.loop.fault_reason
    assert all(s.tau_m_nm == 0.0 for s in _after_fault(rig))
    ok, reason = rig.reset_fault()
    assert not ok and 'error-passive' in reason
    # Back below 128: error-warning (on the way down a driver may report only this),
    # which is not a fault: the reset is accepted.
    rig.send_from_peer(error_frame(CAN_ERR_CRTL, CAN_ERR_CRTL_RX_WARNING, rx_errors=100))
    rig.run(0.01)
    ok, reason = rig.reset_fault()
    assert ok and 'error-passive' in reason
    rig.send_from_peer(error_frame(CAN_ERR_CRTL, CAN_ERR_CRTL_ACTIVE))
    rig.run(0.05)
    assert not rig.loop.faulted and rig.link.diagnostics()['bus_state'] == 'ERROR_ACTIVE'


# -- the measured position beyond the hard limits -----------------------------------------

_NARROW = JointLimits(position_min_rad=-0.3, position_max_rad=0.3,
                      hard_position_min_rad=-0.3, hard_position_max_rad=0.3)


def test_a_joint_found_beyond_its_hard_limits_is_not_started_and_is_still_seen(rigs):
    rig = rigs(limits=_NARROW, scenario=Scenario(theta_l0_rad=0.35))
    rig.run(0.05)
    assert rig.loop.faulted and 'beyond the hard limits' in rig.loop.fault_reason
    assert 'limits.hard_position_max_rad' in rig.loop.fault_reason
    assert len(rig.samples) == 50 and all(s.state.fault and s.tau_m_nm == 0.0
                                          for s in rig.samples)
    assert abs(rig.samples[-1].theta_l_rad - 0.35) < 1e-3  # where it is, for the operator
    assert rig.drive.state != DriveState.ENABLED
    ok, reason = rig.reset_fault()
    assert not ok and 'beyond the hard limits' in reason
    # Moved back inside by hand (drive disabled): both sides, the gear as it was.
    rig.plant.theta_m_rad -= 0.1 * rig.plant.params.n
    rig.plant.theta_l_rad -= 0.1
    rig.run(0.01)
    ok, reason = rig.reset_fault()
    assert ok and 'beyond the hard limits' in reason
    rig.run(0.2)
    assert not rig.loop.faulted and rig.drive.state == DriveState.ENABLED
    assert abs(rig.samples[-1].theta_cmd_rad - 0.25) < 2e-3  # holds where it was put


def test_a_joint_pushed_beyond_its_hard_limit_faults_on_the_first_cycle_beyond(rigs):
    """A push stronger than the motor (|τ| > n·τmax = 48.5 N·m at the load) carries the
    link past +0.3 rad against an end stop at 0.35 (it bounces there): the first sample
    beyond is the first one flagged, and so is every one beyond."""
    rig = rigs(limits=_NARROW)
    rig.run(0.05)
    rig.plant.scenario = Scenario(user_torque_nm=-80.0, wall=True, wall_angle_rad=0.35)
    rig.run(0.3)
    assert rig.loop.faulted and 'beyond the hard limits' in rig.loop.fault_reason
    beyond = [s for s in rig.samples if s.theta_l_rad > 0.3]
    assert beyond and all(s.state.fault and s.tau_m_nm == 0.0 for s in beyond)
    first = rig.samples.index(beyond[0])
    assert not any(s.state.fault for s in rig.samples[:first])  # faulted there, not before
    # A lighter push holds it at the end stop, beyond the limit, the drive off.
    rig.plant.scenario = Scenario(user_torque_nm=-2.0, wall=True, wall_angle_rad=0.35)
    rig.run(0.2)
    assert rig.plant.theta_l_rad > 0.3
    ok, reason = rig.reset_fault()
    assert not ok and 'beyond the hard limits' in reason


# -- a loop overrun streak in timer mode (an injected clock: no sleeps, no real time) ----

def _costed(rig, clock, cost_periods, at_sample=None):
    """Each published sample adds cost_periods(n) periods to the clock (n: its index);
    at_sample(n) runs too (a ROS callback handing the loop something)."""
    period = rig.loop.config.period_s

    def publish(sample):
        n = len(rig.samples)
        rig.samples.append(sample)
        clock.now_s += cost_periods(n) * period
        if at_sample is not None:
            at_sample(n)
    rig.loop.publish = publish


def test_an_overrun_streak_faults_and_the_reset_waits_for_it_to_end(rigs):
    clock = SteppedClock(100.0)
    rig = rigs(loop={'mode': 'timer', 'realtime': False, 'boot_cycles': 0,
                     'max_overrun_cycles': 5},
               clock=clock, waiter=clock.wait_until)
    # A cycle that costs more than a period always overruns; a cheap one right after may
    # overrun once (it starts late), never twice. Cycles 20-22: a streak of 3 or 4, short
    # of 5; from 28 on: the fifth in a row, cycle 32, faults.
    slow = set(range(20, 23)) | set(range(28, 41))
    asks = {35: ResetFault(), 50: ResetFault()}
    reasons = {}

    def at_sample(n):
        reasons[n] = rig.loop.fault_reason
        if n in asks:
            rig.loop.submit(asks[n])
    _costed(rig, clock, lambda n: 2.5 if n in slow else 0.05, at_sample)
    rig.loop.run(60)
    first_fault = next(i for i, s in enumerate(rig.samples) if s.state.fault)
    assert first_fault == 33  # faulted after cycle 32 (its torque was out already)
    assert reasons[32] == ''
    assert reasons[33].startswith('loop overrun: 5 cycles in a row ended past their '
                                  'deadline (loop.max_overrun_cycles = 5)')
    # Refused while the cycles still overrun (cycle 35 did) ...
    assert asks[35].done.is_set() and not asks[35].ok
    assert 'the cause persists: loop overrun: the last' in asks[35].reason
    # ... accepted once they keep their deadlines again.
    assert asks[50].ok and asks[50].reason.startswith('reset from: loop overrun')
    assert not rig.loop.faulted and not any(s.state.fault for s in rig.samples[52:])
    stats = rig.loop.stats.summary(rig.loop.config.period_s)
    assert stats['longest_overrun_streak'] >= 13 and stats['overruns'] >= 16
    assert stats['deadline_misses'] >= 13  # each 2.5-period cycle also loses the next


def test_overruns_are_counted_but_not_a_fault_when_off(rigs):
    clock = SteppedClock(100.0)
    rig = rigs(loop={'mode': 'timer', 'realtime': False, 'boot_cycles': 0,
                     'max_overrun_cycles': 0},
               clock=clock, waiter=clock.wait_until)
    _costed(rig, clock, lambda n: 1.2)  # every cycle 20 % too long
    rig.loop.run(100)
    assert not rig.loop.faulted
    assert rig.loop.stats.overruns == 100 and rig.loop.stats.longest_overrun_streak == 100
    # The skip rule alone would see one cycle in five:
    assert 15 <= rig.loop.stats.missed_deadlines <= 25


def test_the_longest_run_of_missed_replies_is_kept_and_ten_in_a_row_fault(rigs):
    clock = SteppedClock(100.0)
    rig = rigs(loop={'mode': 'timer', 'realtime': False, 'boot_cycles': 5},
               drive={'heartbeat_every': 5}, clock=clock, waiter=clock.wait_until)
    rig.loop.run(20)
    assert not rig.loop.booting  # misses in the boot are not the loop's
    for silent, answered in ((3, 5), (6, 5), (2, 5)):
        rig.drive.inject = InjectConfig(mode='silent')
        rig.loop.run(silent)
        rig.drive.inject = InjectConfig()
        rig.loop.run(answered)
    stats = rig.loop.stats
    assert not rig.loop.faulted
    assert (stats.missed_feedback, stats.longest_missed_run) == (11, 6)
    rig.drive.inject = InjectConfig(mode='silent')
    rig.loop.run(rig.loop.config.max_missed_cycles)
    assert rig.loop.fault_reason == 'drive silent for 10 cycles'
    summary = stats.summary(rig.loop.config.period_s)
    assert summary['longest_missed_run'] == 10 and summary['missed_feedback'] == 21


# -- the wait for the drive at start (timer mode) -------------------------------------------

def test_the_joint_is_controlled_once_the_drive_has_answered_and_said_its_state(rigs):
    clock = SteppedClock(100.0)
    rig = rigs(loop={'mode': 'timer', 'realtime': False, 'boot_cycles': 20},
               drive={'heartbeat_every': 50}, clock=clock, waiter=clock.wait_until)
    _costed(rig, clock, lambda n: 0.05)
    rig.loop.run(80)
    # The first DRIVE_STATUS comes after the replies of period 50, read with the next
    # cycle's: 20 answered cycles were not enough.
    assert rig.loop.stats.boot_cycles == 51
    assert len(rig.samples) == 29 and not rig.loop.faulted
    assert rig.drive.state == DriveState.ENABLED  # commanded only after the boot
    assert ('info', 'drive up after 51 cycles') in rig.logs


def test_a_drive_that_does_not_come_up_faults_and_the_reset_retries(rigs):
    clock = SteppedClock(100.0)
    rig = rigs(loop={'mode': 'timer', 'realtime': False, 'boot_cycles': 20,
                     'boot_timeout_s': 0.1}, clock=clock, waiter=clock.wait_until)
    rig.drive.inject = InjectConfig(mode='silent')
    rig.loop.run(100)
    assert rig.loop.stats.boot_cycles == 100 and rig.loop.faulted
    assert rig.loop.fault_reason == (
        'drive did not come up within loop.boot_timeout_s = 0.1 s: 0 cycles in a row '
        'answered of loop.boot_cycles = 20, no DRIVE_STATUS')
    assert rig.drive.state == DriveState.DISABLED
    rig.drive.inject = InjectConfig()
    ask = ResetFault()
    rig.loop.submit(ask)
    rig.loop.run(5)
    assert ask.ok, ask.reason
    rig.loop.run(5)
    assert not rig.loop.faulted, rig.loop.fault_reason
    assert rig.drive.state == DriveState.ENABLED
