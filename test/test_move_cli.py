"""`tsic-move`'s command line and plan, without ROS: waypoint times, topics, bad input."""

import pytest

from tsic_ros.control.trajectory import Trajectory
from tsic_ros.exceptions import UsageError
from tsic_ros.nodes import move_cli


def test_duration_spaces_the_waypoints_equally_in_time():
    args = move_cli.parse_args(['0.5', '1.0', '0.2', '--duration', '3'])
    assert move_cli.waypoint_times(args, 0.0) == [1.0, 2.0, 3.0]


def test_times_are_taken_as_given():
    args = move_cli.parse_args(['0.5', '1.0', '--times', '0.5', '2'])
    assert move_cli.waypoint_times(args, 0.0) == [0.5, 2.0]


def test_velocity_is_the_peak_speed_of_each_segment():
    args = move_cli.parse_args(['1.0', '-1.0', '-1.0', '--velocity', '2'])
    times = move_cli.waypoint_times(args, 0.0)
    # 15/8 · |Δθ| / V per segment; a segment of zero length still takes MIN_SEGMENT_S.
    assert times == pytest.approx([0.9375, 0.9375 + 1.875, 0.9375 + 1.875 + 0.05])
    # The quintic of the first segment does peak at 2 rad/s.
    traj = Trajectory([0.0, times[0]], [0.0, 1.0])
    assert traj.sample(times[0] / 2)[1] == pytest.approx(2.0)


def test_default_is_one_rad_per_second_peak():
    args = move_cli.parse_args(['-0.5'])  # a negative angle is a position, not an option
    assert args.positions == [-0.5]
    assert move_cli.waypoint_times(args, 0.5) == pytest.approx([1.875])


def test_topics_follow_the_node_name():
    assert move_cli.node_topic('controller', '~/joint_trajectory') == \
        '/controller/joint_trajectory'
    assert move_cli.node_topic('/arm/controller', '~/setpoint') == '/arm/controller/setpoint'


def test_local_trajectory_rests_at_the_start_until_it_begins():
    traj = move_cli.local_trajectory(10.0, 0.2, [1.0, 2.0], [1.0, 0.0])
    assert traj.sample(9.0)[0] == 0.2
    assert traj.sample(11.0) == (1.0, 0.0, 0.0)
    assert traj.sample(13.0)[0] == 0.0


@pytest.mark.parametrize('argv, names', [
    (['nan'], 'POSITION'),
    (['1', 'inf'], 'POSITION'),
    (['1', '--duration', '-2'], '--duration'),
    (['1', '--duration', '0'], '--duration'),
    (['1', '--velocity', 'fast'], '--velocity'),
    (['1', '2', '--times', '1'], '--times'),
    (['1', '2', '--times', '2', '1'], '--times'),
    (['1', '--duration', '1', '--velocity', '1'], '--velocity'),
    (['1', '--node', '9controller'], '--node'),
    (['1', '--tolerance', '0'], '--tolerance'),
    (['1', '--settle', '-1'], '--settle'),
    (['1', '--bogus'], '--bogus'),
    ([], 'POSITION'),
])
def test_bad_input_names_the_argument(argv, names):
    with pytest.raises(UsageError, match=names.replace('-', r'\-')):
        move_cli.parse_args(argv)


def test_bad_input_is_one_line_and_exit_2(capsys):
    assert move_cli.main(['1.0', '--duration', '-1']) == 2
    out, err = capsys.readouterr()
    assert out == ''
    assert err.count('\n') == 1
    assert err.startswith('tsic-move: error: argument --duration:')
