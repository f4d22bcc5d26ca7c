"""The loop's faults (issue 11, item 3): detected, torque zero, still seen, reset or not."""

import math

import pytest

from tsic_ros.control.collision import CollisionParams
from tsic_ros.hal.faults import DriveState
from tsic_ros.plant.params import Scenario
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


def test_a_lost_heartbeat_faults(rigs):
    """The drive answers every SYNC but its DRIVE_STATUS stops coming (here: only once,
    when it is enabled): after heartbeat_timeout_cycles the loop faults."""
    rig = rigs(drive={'heartbeat_every': 1_000_000}, heartbeat_cycles=50,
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
