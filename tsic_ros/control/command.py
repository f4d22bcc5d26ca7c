"""The command the joint follows: a held setpoint or a trajectory, sampled per period."""

from tsic_ros.control.trajectory import Trajectory


def trajectory_from_points(t_start_s, current, times_from_start_s, positions_rad,
                           velocities=None, accelerations=None):
    """A trajectory that starts from the command in force and runs through the points.

    The paper's commands are quintic; joining the current (p, v, a) to the first point by
    a quintic keeps the command smooth when a new trajectory replaces a running one.

    :param t_start_s: when time_from_start = 0 is, s (the loop's clock)
    :param current: (position, velocity, acceleration) of the command now
    :param times_from_start_s: strictly increasing point times relative to t_start_s
    :raises ValueError: on non-monotone times, mismatched lengths or non-finite values
    """
    n = len(times_from_start_s)
    velocities = [0.0] * n if velocities is None else list(velocities)
    accelerations = [0.0] * n if accelerations is None else list(accelerations)
    times = [t_start_s + t for t in times_from_start_s]
    positions = list(positions_rad)
    if n and times_from_start_s[0] > 0.0:
        times.insert(0, t_start_s)
        positions.insert(0, current[0])
        velocities.insert(0, current[1])
        accelerations.insert(0, current[2])
    return Trajectory(times, positions, velocities, accelerations)


class CommandSource:
    """What the loop samples each period: a setpoint held, or a trajectory in time.

    :param position_rad: the setpoint held until something else is given
    """

    def __init__(self, position_rad=0.0):
        self._trajectory = None
        self._setpoint = (position_rad, 0.0, 0.0)
        self.last = self._setpoint

    def hold(self, position_rad, velocity_rad_s=0.0):
        """Follow a streaming setpoint (held until the next one)."""
        self._trajectory = None
        self._setpoint = (position_rad, velocity_rad_s, 0.0)

    def follow(self, trajectory):
        """Follow `trajectory` (anything with `sample(t)`); it replaces the current command."""
        self._trajectory = trajectory

    def sample(self, t_s):
        """(position rad, velocity rad/s, acceleration rad/s²) at loop time `t_s`."""
        if self._trajectory is not None:
            self.last = self._trajectory.sample(t_s)
        else:
            self.last = self._setpoint
        return self.last
