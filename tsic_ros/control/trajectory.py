"""Fifth-order (quintic) command trajectories, as the paper's experiments use."""

import bisect


class QuinticSegment:
    """A quintic from (p0, v0, a0) at t0 to (p1, v1, a1) at t1; rad, rad/s, rad/s², s."""

    def __init__(self, t0, t1, p0, p1, v0=0.0, v1=0.0, a0=0.0, a1=0.0):
        if not t1 > t0:
            raise ValueError(f'segment end time {t1} must be after its start {t0}')
        self.t0 = t0
        self.t1 = t1
        T = t1 - t0
        h = p1 - p0
        self._c = (
            p0, v0, a0 / 2.0,
            (20 * h - (8 * v1 + 12 * v0) * T - (3 * a0 - a1) * T * T) / (2 * T ** 3),
            (-30 * h + (14 * v1 + 16 * v0) * T + (3 * a0 - 2 * a1) * T * T) / (2 * T ** 4),
            (12 * h - 6 * (v1 + v0) * T + (a1 - a0) * T * T) / (2 * T ** 5),
        )

    def sample(self, t):
        """(position, velocity, acceleration) at time t, clamped to the segment's ends."""
        tau = min(max(t - self.t0, 0.0), self.t1 - self.t0)
        c0, c1, c2, c3, c4, c5 = self._c
        p = c0 + tau * (c1 + tau * (c2 + tau * (c3 + tau * (c4 + tau * c5))))
        v = c1 + tau * (2 * c2 + tau * (3 * c3 + tau * (4 * c4 + tau * 5 * c5)))
        a = 2 * c2 + tau * (6 * c3 + tau * (12 * c4 + tau * 20 * c5))
        return p, v, a


class Trajectory:
    """A chain of quintic segments through waypoints.

    Before the first waypoint it holds the first position; after the last it goes on at
    the last velocity (a constant-velocity move when that is non-zero).

    :param times_s: strictly increasing waypoint times, s
    :param positions_rad: waypoint positions, rad
    :param velocities: optional waypoint velocities (rad/s); zero when omitted
    :param accelerations: optional waypoint accelerations (rad/s²); zero when omitted
    :raises ValueError: on non-monotone times, mismatched lengths or non-finite values
    """

    def __init__(self, times_s, positions_rad, velocities=None, accelerations=None):
        n = len(times_s)
        velocities = [0.0] * n if velocities is None else list(velocities)
        accelerations = [0.0] * n if accelerations is None else list(accelerations)
        if n < 1 or len(positions_rad) != n or len(velocities) != n or len(accelerations) != n:
            raise ValueError('trajectory needs matching, non-empty times and positions')
        for value in (*times_s, *positions_rad, *velocities, *accelerations):
            if value != value or value in (float('inf'), float('-inf')):
                raise ValueError(f'trajectory has a non-finite value: {value!r}')
        for a, b in zip(times_s, times_s[1:]):
            if not b > a:
                raise ValueError(f'trajectory times must increase strictly: {a} then {b}')
        self.times_s = list(times_s)
        self._end = (positions_rad[-1], velocities[-1], 0.0)
        self._start = (positions_rad[0], 0.0, 0.0)
        self._segments = [
            QuinticSegment(times_s[i], times_s[i + 1], positions_rad[i], positions_rad[i + 1],
                           velocities[i], velocities[i + 1], accelerations[i],
                           accelerations[i + 1])
            for i in range(n - 1)]

    @property
    def end_time_s(self):
        return self.times_s[-1]

    def sample(self, t):
        """(position, velocity, acceleration) at time t (s)."""
        if t <= self.times_s[0]:
            return self._start
        if t >= self.times_s[-1]:
            p, v, _ = self._end
            return p + v * (t - self.times_s[-1]), v, 0.0
        i = bisect.bisect_right(self.times_s, t) - 1
        return self._segments[i].sample(t)


def point_to_point(t0_s, t1_s, p0_rad, p1_rad):
    """The paper's command: rest at p0 until t0, quintic to p1 at t1, rest after."""
    return Trajectory([t0_s, t1_s], [p0_rad, p1_rad])
