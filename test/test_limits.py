"""Joint limits (issue 11, item 1): validation, the checks on arrival, the setpoint join,
the clamp, and the joint stopping at a limit in the loop."""

import math
import random

import pytest

from tsic_ros.control.command import CommandSource, JointPoints, trajectory_from_points
from tsic_ros.control.limits import JointLimits, segment_peaks
from tsic_ros.control.trajectory import QuinticSegment, Trajectory
from tsic_ros.exceptions import ConfigError
from tsic_ros.runtime.control_loop import Follow, Hold, Retune
from tsic_ros.runtime.sections import joint_parameters
from tsic_ros.tools.loop_rig import LoopRig

CLIP = JointLimits(on_violation='clip')


def points(*rows):
    """JointPoints from (t s, position rad[, velocity rad/s[, acceleration rad/s²]])."""
    rows = [(*r, 0.0, 0.0)[:4] for r in rows]
    return JointPoints(*(list(column) for column in zip(*rows)))


# -- the dataclass -------------------------------------------------------------------------

@pytest.mark.parametrize('changes, named', [
    ({'on_violation': 'wrap'}, ['on_violation']),
    ({'position_min_rad': 1.0, 'position_max_rad': 0.5}, ['position_min_rad',
                                                          'position_max_rad']),
    ({'position_max_rad': 12.0}, ['position_max_rad', 'hard_position_max_rad']),
    ({'position_min_rad': -11.0}, ['position_min_rad', 'hard_position_min_rad']),
    ({'velocity_max_rad_s': 20.0}, ['velocity_max_rad_s', 'hard_velocity_max_rad_s']),
    ({'hard_position_min_rad': 5.0, 'hard_position_max_rad': 4.0, 'position_min_rad': 4.2,
      'position_max_rad': 4.8}, ['hard_position_min_rad', 'hard_position_max_rad']),
    ({'velocity_max_rad_s': 0.0}, ['velocity_max_rad_s']),
    ({'setpoint_step_max_rad': -0.1}, ['setpoint_step_max_rad']),
])
def test_params_are_validated_naming_the_fields(changes, named):
    with pytest.raises(ConfigError) as info:
        JointLimits(**changes)
    assert all(name in str(info.value) for name in named), str(info.value)


def test_within_the_hard_limits_the_soft_ones_may_be_anything():
    limits = JointLimits(position_min_rad=-0.5, position_max_rad=20.0, velocity_max_rad_s=30.0,
                         hard_position_max_rad=20.0, hard_velocity_max_rad_s=30.0)
    assert limits.position_max_rad == 20.0 and limits.velocity_max_rad_s == 30.0


def test_the_motor_torque_limit_must_lie_within_its_hard_value():
    with pytest.raises(ConfigError) as info:
        joint_parameters({'control': {'tau_m_max_nm': 0.8}})
    assert 'control.tau_m_max_nm' in str(info.value)
    assert 'limits.hard_tau_m_max_nm' in str(info.value)
    joint = joint_parameters({'control': {'tau_m_max_nm': 0.8},
                              'limits': {'hard_tau_m_max_nm': 1.0}})
    assert joint.control.tau_m_max_nm == 0.8 and joint.limits.hard_tau_m_max_nm == 1.0
    with pytest.raises(ConfigError, match='limits.position_max_rad'):
        joint_parameters({'limits': {'position_max_rad': 11.0}})


def test_summary_shows_every_limit():
    summary = JointLimits().summary(0.64)
    assert summary['limits'] == ('[-10, 10] rad, |v| ≤ 10 rad/s, |a| ≤ 1000 rad/s², '
                                 'step ≤ 0.1 rad, |τm| ≤ 0.64 N·m, beyond: reject')
    assert summary['hard_limits'] == '[-10, 10] rad, |v| ≤ 10 rad/s, |τm| ≤ 0.64 N·m'


# -- the peaks of a quintic ------------------------------------------------------------------

def test_segment_peaks_are_exact():
    (low, high), v, a = segment_peaks(QuinticSegment(2.0, 3.0, 0.0, 1.0))
    assert (low, high) == pytest.approx((0.0, 1.0), abs=1e-12)
    assert v == pytest.approx(15.0 / 8.0, rel=1e-12)  # rest to rest over 1 rad in 1 s
    assert a == pytest.approx(10.0 / math.sqrt(3.0), rel=1e-12)
    rng = random.Random(11)
    for _ in range(50):
        t1 = 10.0 ** rng.uniform(-2.0, 1.0)
        segment = QuinticSegment(1.0, 1.0 + t1, *(rng.uniform(-2.0, 2.0) for _ in range(6)))
        dense = [segment.sample(1.0 + t1 * i / 2000) for i in range(2001)]
        (low, high), v, a = segment_peaks(segment)
        # never below what sampling finds, and no further above it than sampling misses
        for exact, sampled in ((high, max(p for p, _, _ in dense)),
                               (-low, -min(p for p, _, _ in dense)),
                               (v, max(abs(x) for _, x, _ in dense)),
                               (a, max(abs(x) for _, _, x in dense))):
            assert sampled - 1e-9 <= exact <= sampled + 1e-5 * max(1.0, abs(sampled))


# -- what arrives --------------------------------------------------------------------------

def test_a_setpoint_outside_is_rejected_or_clipped():
    limits = JointLimits(position_min_rad=-1.0, position_max_rad=1.0)
    assert limits.setpoint(0.5, 0.2) == (0.5, 0.2, False)
    with pytest.raises(ValueError, match=r'limits\.position_max_rad = 1 rad'):
        limits.setpoint(1.5, 0.0)
    with pytest.raises(ValueError, match=r'limits\.position_min_rad = -1 rad'):
        limits.setpoint(-1.5, 0.0)
    clip = JointLimits(position_min_rad=-1.0, position_max_rad=1.0, on_violation='clip')
    assert clip.setpoint(1.5, 0.3) == (1.0, 0.0, True)  # at the limit, at rest there
    with pytest.raises(ValueError, match=r'limits\.velocity_max_rad_s'):
        clip.setpoint(0.0, 11.0)


def test_a_trajectory_past_the_position_limit_is_rejected_or_clipped():
    limits = JointLimits(position_max_rad=1.0)
    with pytest.raises(ValueError, match=r'point 1 position 1\.5 rad is beyond '
                                         r'limits\.position_max_rad = 1 rad'):
        limits.trajectory_points(points((1.0, 0.5), (2.0, 1.5)))
    # points inside, but the quintic between them overshoots the limit
    with pytest.raises(ValueError, match=r'between points 0 and 1 .*position_max_rad'):
        limits.trajectory_points(points((1.0, 0.9, 1.0), (2.0, 0.95)))  # up to 1.109 rad
    clip = JointLimits(position_max_rad=1.0, on_violation='clip')
    clipped, count = clip.trajectory_points(points((1.0, 0.5, 0.5), (2.0, 1.5, 0.5)))
    assert count == 1
    assert clipped == points((1.0, 0.5, 0.5), (2.0, 1.0, 0.0))  # at rest at the limit


def test_a_too_fast_or_too_accelerating_trajectory_is_rejected_in_either_mode():
    for mode in ('reject', 'clip'):
        limits = JointLimits(velocity_max_rad_s=2.0, acceleration_max_rad_s2=20.0,
                             on_violation=mode)
        # 1 rad in 0.5 s rest to rest peaks at 3.75 rad/s
        with pytest.raises(ValueError, match=r'between points 0 and 1 it reaches 3\.75 rad/s'
                                             r', beyond limits\.velocity_max_rad_s = 2'):
            limits.trajectory_points(points((1.0, 0.0), (1.5, 1.0)))
        # 0.2 rad in 0.2 s: 1.875 rad/s, but 28.9 rad/s²
        with pytest.raises(ValueError, match=r'limits\.acceleration_max_rad_s2 = 20'):
            limits.trajectory_points(points((1.0, 0.0), (1.2, 0.2)))
        with pytest.raises(ValueError, match=r'point 0 .*velocity_max_rad_s'):
            limits.trajectory_points(points((1.0, 0.0, 3.0)))
        ok, count = limits.trajectory_points(points((1.0, 0.0), (2.0, 1.0)))
        assert count == 0 and ok.positions_rad == [0.0, 1.0]


def test_how_a_trajectory_leaves_the_command_in_force_is_checked():
    limits = JointLimits(velocity_max_rad_s=2.0)
    limits.check_start((0.0, 0.0, 0.0), points((1.0, 1.0)))  # 1.875 rad/s
    with pytest.raises(ValueError, match=r'from the command in force to point 0 .*'
                                         r'velocity_max_rad_s'):
        limits.check_start((0.0, 0.0, 0.0), points((0.5, 1.0)))
    limits.check_start((0.0, 0.0, 0.0), points((0.0, 0.05), (1.0, 0.5)))
    with pytest.raises(ValueError, match=r'first point is at time 0, a step of 0\.5 rad.*'
                                         r'setpoint_step_max_rad = 0\.1'):
        limits.check_start((0.0, 0.0, 0.0), points((0.0, 0.5), (1.0, 0.5)))


# -- the setpoint step ------------------------------------------------------------------------

def test_a_setpoint_step_beyond_the_limit_is_rejected_by_default():
    limits = JointLimits(setpoint_step_max_rad=0.1)
    assert limits.setpoint_join(0.0, (0.2, 0.0, 0.0), 0.29) is None  # taken at once
    with pytest.raises(ValueError, match=r'0\.5 rad from the command in force .*'
                                         r'limits\.setpoint_step_max_rad = 0\.1 rad'):
        limits.setpoint_join(0.0, (0.0, 0.0, 0.0), 0.5)


def test_a_setpoint_step_is_joined_by_a_quintic_at_the_velocity_limit():
    limits = JointLimits(on_violation='clip', velocity_max_rad_s=2.0,
                         acceleration_max_rad_s2=1000.0)
    join = limits.setpoint_join(3.0, (0.2, 0.0, 0.0), 1.2)
    assert (join.t0, join.t1) == (3.0, pytest.approx(3.0 + 15.0 / 8.0 * 1.0 / 2.0))
    assert join.sample(3.0) == (0.2, 0.0, 0.0) and join.sample(10.0) == (1.2, 0.0, 0.0)
    _, v_peak, a_peak = segment_peaks(join)
    assert v_peak == pytest.approx(2.0, rel=1e-9) and a_peak < 1000.0
    # where the acceleration limit is the tighter, it sets the time
    tight = JointLimits(on_violation='clip', velocity_max_rad_s=2.0,
                        acceleration_max_rad_s2=5.0)
    _, v_peak, a_peak = segment_peaks(tight.setpoint_join(0.0, (0.0, 0.0, 0.0), 1.0))
    assert a_peak == pytest.approx(5.0, rel=1e-9) and v_peak < 2.0
    # from a moving command: it leaves with the command's velocity, within the limits
    for current in ((0.0, 1.5, 0.0), (0.0, -2.0, 0.0), (0.0, 1.5, 20.0)):
        join = tight.setpoint_join(0.0, current, 1.0)
        assert join.sample(0.0)[:2] == current[:2]
        _, v_peak, a_peak = segment_peaks(join)
        assert v_peak <= 2.0 * (1 + 1e-9) and a_peak <= 5.0 * (1 + 1e-9)


# -- the clamp -------------------------------------------------------------------------------

def test_the_sampled_command_is_clamped_at_the_limit_at_rest():
    source = CommandSource(0.0, JointLimits(position_min_rad=-0.3, position_max_rad=0.3))
    source.follow(Trajectory([0.0, 1.0], [0.0, 1.0], [0.0, 1.0]))
    assert source.sample(0.1)[0] < 0.3
    assert source.sample(0.9) == (0.3, 0.0, 0.0)
    assert source.sample(5.0) == (0.3, 0.0, 0.0)  # the constant velocity after the end too
    source.hold(-2.0)
    assert source.sample(6.0) == (-0.3, 0.0, 0.0) and source.last == (-0.3, 0.0, 0.0)


def test_a_command_outside_stays_there_and_may_only_move_back_in():
    limits = JointLimits(position_max_rad=0.3)
    source = CommandSource(0.5, limits)  # the joint started beyond the limit
    assert source.sample(0.0) == (0.5, 0.0, 0.0)  # no jump to the limit
    source.follow(Trajectory([0.0, 1.0], [0.5, 0.8]))
    assert source.sample(0.5) == (0.5, 0.0, 0.0)  # not further out
    source.follow(Trajectory([0.0, 1.0], [0.5, 0.4]))
    inward = source.sample(0.5)[0]
    assert 0.4 < inward < 0.5
    source.follow(Trajectory([0.5, 1.5], [inward, 0.5]))
    assert source.sample(1.0) == (inward, 0.0, 0.0)  # the way out closed behind it
    source.follow(Trajectory([1.0, 2.0], [inward, 0.0]))
    assert source.sample(1.8)[0] < 0.3  # once inside, the limit is the limit
    source.follow(Trajectory([1.8, 2.8], [source.last[0], 0.5]))
    assert source.sample(2.8) == (0.3, 0.0, 0.0)
    # narrowed under it: the command stays where it is
    source.hold(0.2)
    source.sample(3.0)
    source.limits = JointLimits(position_max_rad=0.1)
    assert source.sample(3.1) == (0.2, 0.0, 0.0)
    source.hold(0.25)
    assert source.sample(3.2) == (0.2, 0.0, 0.0)


# -- the loop: the control law and the plant ----------------------------------------------

LIMITED = JointLimits(position_min_rad=-0.3, position_max_rad=0.3, velocity_max_rad_s=1.0,
                      on_violation='clip')


@pytest.fixture
def rig():
    rig = LoopRig()
    rig.loop.limits = LIMITED
    yield rig
    rig.close()


def _check_torque(rig):
    assert all(math.isfinite(s.tau_m_nm) and abs(s.tau_m_nm) <= 0.64 for s in rig.samples)
    assert not rig.loop.faulted and not any(s.state.fault for s in rig.samples)


def _follow_as_the_node_does(rig, rows):
    checked, _ = rig.loop.limits.trajectory_points(points(*rows))

    def build(t_now, current):
        rig.loop.limits.check_start(current, checked)
        return trajectory_from_points(t_now, current, *checked)

    rig.loop.submit(Follow(build))


def test_the_joint_commanded_past_the_limit_stops_at_it(rig):
    """Clipped on arrival, the move is the move to the limit; what still runs past (a
    trajectory going on at its last velocity) is stopped there by the clamp, the joint's
    momentum carrying it a little beyond before the impedance brings it back."""
    free = LoopRig()
    try:
        free.run(0.05)
        free.move([1.0], [0.3])
        free.run(2.0)
    finally:
        free.close()
    rig.run(0.05)
    _follow_as_the_node_does(rig, [(1.0, 0.6)])
    rig.run(2.0)
    assert max(s.theta_cmd_rad for s in rig.samples) == 0.3
    # the controller's own overshoot at the end of a move (10 mrad here), no more
    assert max(s.theta_l_rad for s in rig.samples) == pytest.approx(
        max(s.theta_l_rad for s in free.samples), abs=1e-9)
    assert abs(rig.plant.theta_l_rad - 0.3) < 2e-3, rig.plant.theta_l_rad
    rig.loop.submit(Follow(lambda t, current: trajectory_from_points(
        t, current, [0.5], [-0.2], [-0.5])))
    before = len(rig.samples)
    rig.run(2.5)
    after = rig.samples[before:]
    assert min(s.theta_cmd_rad for s in after) == -0.3
    # stopped from 0.5 rad/s at once: 20 mrad beyond here, about v/ωp (ωp = √kp)
    assert min(s.theta_l_rad for s in after) > -0.3 - 0.5 / math.sqrt(150.0)
    assert abs(rig.plant.theta_l_rad + 0.3) < 2e-3, rig.plant.theta_l_rad
    last = after[-1]
    assert last.omega_cmd_rad_s == 0.0
    assert last.state.kf_kgm2 > 100.0  # the impedance runs on, stiff in free motion
    _check_torque(rig)


def test_a_setpoint_step_in_the_loop_is_joined_at_the_velocity_limit(rig):
    rig.run(0.05)
    rig.loop.submit(Hold(0.25))
    rig.run(1.0)
    assert rig.loop.setpoint_joins == 1
    peak = max(abs(s.omega_cmd_rad_s) for s in rig.samples)
    assert peak == pytest.approx(1.0, rel=1e-3)
    steps = [b.theta_cmd_rad - a.theta_cmd_rad for a, b in zip(rig.samples, rig.samples[1:])]
    assert max(steps) <= 1.0 * 1e-3 * (1 + 1e-6)  # no jump: at most v_max per period
    assert rig.samples[-1].theta_cmd_rad == 0.25
    assert abs(rig.plant.theta_l_rad - 0.25) < 5e-3
    # rejected instead, once on_violation says so
    rig.loop.submit(Retune(rig.loop.controller.params,
                           limits=JointLimits(position_min_rad=-0.3, position_max_rad=0.3)))
    rig.loop.submit(Hold(-0.1))
    rig.run(0.1)
    assert rig.loop.stats.rejected_commands == 1
    assert 'limits.setpoint_step_max_rad' in rig.logs[-1][1]
    assert rig.samples[-1].theta_cmd_rad == 0.25
    _check_torque(rig)
