"""The command the joint follows: a held setpoint or a trajectory, sampled per period.

Also the checks of what arrives from outside (a trajectory's points, a setpoint) before it
reaches the loop: each rejection is a ValueError whose message says what was wrong.
"""

import math
from typing import List, NamedTuple, Sequence

from tsic_ros.control.limits import JointLimits
from tsic_ros.control.trajectory import Trajectory

__all__ = ['CommandSource', 'JointPoints', 'joint_index', 'joint_points', 'joint_setpoint',
           'trajectory_from_points']


class JointPoints(NamedTuple):
    """One joint's waypoints: times from start (s, strictly increasing), rad, rad/s, rad/s²."""

    times_from_start_s: List[float]
    positions_rad: List[float]
    velocities_rad_s: List[float]
    accelerations_rad_s2: List[float]


def joint_index(names, joint):
    """Where `joint` is in `names`.

    :raises ValueError: if it is not there.
    """
    names = list(names)
    if joint not in names:
        raise ValueError(f'joint names {names} do not include {joint!r}')
    return names.index(joint)


def _finite(values, index, what, default=None):
    if len(values) == 0 and default is not None:
        return default
    if index >= len(values):
        raise ValueError(f'{what} is missing')
    value = float(values[index])
    if not math.isfinite(value):
        raise ValueError(f'{what} is not finite ({value})')
    return value


def joint_points(names, joint, points):
    """The waypoints of `joint` from a multi-joint trajectory (as JointTrajectory holds it).

    :param points: (time_from_start_s, positions, velocities, accelerations) per point;
        empty velocities or accelerations mean 0
    :raises ValueError: if the joint is missing, there are no points, a value is missing
        or not finite, or the times do not increase strictly.
    """
    j = joint_index(names, joint)
    if not points:
        raise ValueError('it has no points')
    out = JointPoints([], [], [], [])
    for i, (t_s, pos, vel, acc) in enumerate(points):
        out.times_from_start_s.append(t_s)
        out.positions_rad.append(_finite(pos, j, f'point {i} position'))
        out.velocities_rad_s.append(_finite(vel, j, f'point {i} velocity', 0.0))
        out.accelerations_rad_s2.append(_finite(acc, j, f'point {i} acceleration', 0.0))
    times = out.times_from_start_s
    for a, b in zip(times, times[1:]):
        if not b > a:
            raise ValueError(f'time_from_start must increase strictly ({a} then {b})')
    return out


def joint_setpoint(names, joint, positions: Sequence[float], velocities: Sequence[float]):
    """(position rad, velocity rad/s) of `joint` in a streaming setpoint (velocity may be
    left empty: 0).

    :raises ValueError: if the joint or its position is missing or a value is not finite.
    """
    j = joint_index(names, joint)
    return _finite(positions, j, 'position'), _finite(velocities, j, 'velocity', 0.0)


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
    """What the loop samples each period: a setpoint held, or a trajectory in time, within
    the soft position limits.

    Each sample is clamped to [position_min_rad, position_max_rad] (at rest there: velocity
    and acceleration 0), so a command that would run past stops at the limit. The clamp
    never makes the command jump: where it is outside already (the joint started there,
    or the limits were narrowed under it), it stays where it is and may only move back in.

    :param position_rad: the setpoint held until something else is given
    :param limits: :class:`~tsic_ros.control.limits.JointLimits` (default: its defaults)
    """

    def __init__(self, position_rad=0.0, limits=None):
        self._trajectory = None
        self._setpoint = (position_rad, 0.0, 0.0)
        self.last = self._setpoint
        self.limits = limits if limits is not None else JointLimits()

    @property
    def limits(self):
        """The :class:`~tsic_ros.control.limits.JointLimits` the samples are clamped to."""
        return self._limits

    @limits.setter
    def limits(self, limits):
        self._limits = limits
        self._bound(self.last[0])

    def _bound(self, position_rad):
        """The clamp's bounds: the limits, widened to `position_rad` if it is outside."""
        low, high = self._limits.position_min_rad, self._limits.position_max_rad
        self._low = min(low, position_rad)
        self._high = max(high, position_rad)
        self._outside = self._low < low or self._high > high

    def hold(self, position_rad, velocity_rad_s=0.0):
        """Follow a streaming setpoint (held until the next one)."""
        self._trajectory = None
        self._setpoint = (position_rad, velocity_rad_s, 0.0)

    def follow(self, trajectory):
        """Follow `trajectory` (anything with `sample(t)`); it replaces the current command."""
        self._trajectory = trajectory

    def sample(self, t_s):
        """(position rad, velocity rad/s, acceleration rad/s²) at loop time `t_s`."""
        last = self._trajectory.sample(t_s) if self._trajectory is not None else self._setpoint
        position = last[0]
        if position > self._high:
            last = (self._high, 0.0, 0.0)
        elif position < self._low:
            last = (self._low, 0.0, 0.0)
        elif self._outside:
            self._bound(position)  # moving back in: the widened bound follows it
        self.last = last
        return last
