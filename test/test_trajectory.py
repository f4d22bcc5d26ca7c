"""Quintic command trajectories (the paper's fifth-order commands)."""

import math

import pytest

from tsic_ros.control.trajectory import QuinticSegment, Trajectory, point_to_point


def approx3(values, tol=1e-9):
    return pytest.approx(values, rel=tol, abs=tol)


@pytest.mark.parametrize('bc', [
    (0.0, 3.0, 0.0, math.pi, 0.0, 0.0, 0.0, 0.0),
    (1.0, 2.5, -0.4, 0.9, 0.3, -1.2, 2.0, -0.5),
    (-2.0, -1.9, 5.0, 5.0, 0.0, 0.0, 40.0, 0.0),
])
def test_quintic_meets_position_velocity_acceleration_at_both_ends(bc):
    t0, t1, p0, p1, v0, v1, a0, a1 = bc
    seg = QuinticSegment(t0, t1, p0, p1, v0, v1, a0, a1)
    assert seg.sample(t0) == approx3((p0, v0, a0))
    assert seg.sample(t1) == approx3((p1, v1, a1))
    assert seg.sample(t0 - 1.0) == seg.sample(t0)  # clamped to its ends
    assert seg.sample(t1 + 1.0) == seg.sample(t1)


def test_quintic_velocity_and_acceleration_are_the_derivatives():
    seg = QuinticSegment(0.0, 2.0, 0.1, 1.7, 0.5, -0.2, 1.0, 3.0)
    h = 1e-5
    for t in (0.3, 1.0, 1.77):
        (pm, vm, _), (p, v, a), (pp, vp, _) = (seg.sample(t - h), seg.sample(t),
                                              seg.sample(t + h))
        assert (pp - pm) / (2 * h) == pytest.approx(v, rel=1e-6, abs=1e-8)
        assert (vp - vm) / (2 * h) == pytest.approx(a, rel=1e-6, abs=1e-6)


def test_paper_zero_to_pi_point_to_point():
    T = 3.0
    traj = point_to_point(0.0, T, 0.0, math.pi)
    assert traj.sample(-1.0) == (0.0, 0.0, 0.0)
    assert traj.sample(0.0) == approx3((0.0, 0.0, 0.0))
    assert traj.sample(T) == approx3((math.pi, 0.0, 0.0))
    assert traj.sample(T + 5.0) == approx3((math.pi, 0.0, 0.0))
    # minimum-jerk profile: midpoint at half way, peak speed 15/8·h/T, zero acceleration
    assert traj.sample(T / 2) == approx3((math.pi / 2, 15 / 8 * math.pi / T, 0.0))
    # peak acceleration 10/√3·h/T² at t = T·(1/2 − √3/6)
    t_peak = T * (0.5 - math.sqrt(3) / 6)
    assert traj.sample(t_peak)[2] == pytest.approx(10 / math.sqrt(3) * math.pi / T ** 2)
    positions = [traj.sample(k * 0.01)[0] for k in range(301)]
    assert all(b >= a for a, b in zip(positions, positions[1:]))
    for s in (0.4, 1.1, 2.0):  # symmetric about the midpoint
        assert traj.sample(T / 2 + s)[0] == pytest.approx(math.pi - traj.sample(T / 2 - s)[0])


def test_waypoints_are_joined_smoothly():
    traj = Trajectory([0.0, 1.0, 2.5], [0.0, 1.0, 0.5], velocities=[0.0, 0.8, 0.0],
                      accelerations=[0.0, -1.0, 0.0])
    before, at, after = traj.sample(1.0 - 1e-9), traj.sample(1.0), traj.sample(1.0 + 1e-9)
    assert before == approx3(at, tol=1e-6) and after == approx3(at, tol=1e-6)
    assert at == approx3((1.0, 0.8, -1.0))
    assert traj.end_time_s == 2.5


def test_constant_velocity_continues_after_last_waypoint():
    traj = Trajectory([0.0, 1.0], [0.0, 1.0], velocities=[0.0, 2.0])
    assert traj.sample(1.0) == approx3((1.0, 2.0, 0.0))
    assert traj.sample(1.5) == approx3((2.0, 2.0, 0.0))
    assert traj.sample(11.0) == approx3((21.0, 2.0, 0.0))


def test_single_waypoint_holds():
    traj = Trajectory([2.0], [0.7])
    assert traj.sample(0.0) == traj.sample(2.0) == traj.sample(9.0) == (0.7, 0.0, 0.0)


@pytest.mark.parametrize('args', [
    ([0.0, 2.0, 1.0], [0.0, 1.0, 2.0]),          # non-monotone
    ([0.0, 1.0, 1.0], [0.0, 1.0, 2.0]),          # repeated time
    ([0.0, math.nan], [0.0, 1.0]),               # NaN time
    ([0.0, 1.0], [0.0, math.nan]),               # NaN position
    ([0.0, 1.0], [0.0, math.inf]),
    ([0.0, 1.0], [0.0, 1.0], [0.0, math.nan]),  # NaN velocity
    ([0.0, 1.0], [0.0]),                         # mismatched lengths
    ([], []),
])
def test_bad_waypoints_raise_value_error(args):
    with pytest.raises(ValueError):
        Trajectory(*args)


def test_segment_needs_positive_duration():
    with pytest.raises(ValueError):
        QuinticSegment(1.0, 1.0, 0.0, 1.0)
