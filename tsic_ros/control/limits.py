"""Joint limits: what a command may ask of the joint, checked when it arrives.

As ros2_control's joint limits and Franka's do it, the `limits.*` parameters:

- `position_min_rad`, `position_max_rad`: the load's soft limits. A setpoint or trajectory
  point outside them is rejected (`on_violation: reject`, the default) or moved to the
  limit, at rest there (`clip`). Whatever still runs past (a trajectory going on at its
  last velocity, a quintic overshooting between its points) is stopped there: each period
  the command the loop samples is clamped to them (:class:`~tsic_ros.control.command.
  CommandSource`), with the impedance still active.
- `velocity_max_rad_s`, `acceleration_max_rad_s2`: the peak |v| and |a| of a trajectory's
  quintics (computed, not sampled), checked when it arrives; beyond them it is rejected in
  either mode (a trajectory is not retimed). So is a setpoint whose velocity exceeds
  `velocity_max_rad_s`.
- `setpoint_step_max_rad`: the largest step from the command in force that a setpoint on
  `~/setpoint` may make at once. A larger one is rejected (`reject`) or joined by the
  shortest quintic within the velocity and acceleration limits (`clip`): `on_violation`
  says for each limit whether an input beyond it is refused or made to fit. A trajectory
  whose first point is at time 0 steps there at once: beyond this, it is rejected.
- `hard_*`: fixed at configure; the soft limits (and `control.tau_m_max_nm`, the motor
  torque limit) must lie within them, so that they cannot be raised at run time beyond.

Each rejection is a ValueError whose message names the parameter of the limit.
"""

import dataclasses
import math

from tsic_ros.control.trajectory import QuinticSegment
from tsic_ros.exceptions import ConfigError
from tsic_ros.validation import check_ranges, ranged

__all__ = ['ON_VIOLATION', 'JointLimits', 'SetpointJoin', 'segment_peaks']

ON_VIOLATION = ('reject', 'clip')
# A rest-to-rest quintic over h in T peaks at 15/8·h/T in velocity, 10/√3·h/T² in
# acceleration: the shortest join within both limits follows from them.
_PEAK_V = 15.0 / 8.0
_PEAK_A = 10.0 / 3.0 ** 0.5
# Tries at lengthening a join that leaves a moving command before it goes rest to rest.
_JOIN_TRIES = 4
_JOIN_STRETCH = 1.3
# A root in s ∈ [0, 1] to 1e-9 (a peak's value is off by its square), in at most this many
# steps.
_ROOT_TOLERANCE = 1e-9
_ROOT_STEPS = 60
# Room for rounding in the peak checks (a join made at the limit peaks exactly there).
_ROUNDING = 1e-9

_POSITION = (-1000.0, 1000.0)


@dataclasses.dataclass(frozen=True)
class JointLimits:
    """The `limits.*` parameters: load rad, rad/s, rad/s²; motor N·m."""

    position_min_rad: float = ranged(-10.0, *_POSITION, 'load soft limit, low')
    position_max_rad: float = ranged(10.0, *_POSITION, 'load soft limit, high')
    on_violation: str = 'reject'
    velocity_max_rad_s: float = ranged(10.0, 1e-3, 1000.0, 'load velocity limit')
    acceleration_max_rad_s2: float = ranged(1000.0, 1e-3, 1e6,
                                            'load acceleration limit of trajectories')
    setpoint_step_max_rad: float = ranged(0.1, 0.0, 1000.0,
                                          'largest step a setpoint may make at once')
    hard_position_min_rad: float = ranged(-10.0, *_POSITION,
                                          'lowest position_min_rad (fixed at configure)')
    hard_position_max_rad: float = ranged(10.0, *_POSITION,
                                          'highest position_max_rad (fixed at configure)')
    hard_velocity_max_rad_s: float = ranged(10.0, 1e-3, 1000.0,
                                            'highest velocity_max_rad_s (fixed at configure)')
    hard_tau_m_max_nm: float = ranged(0.64, 0.0, 100.0,
                                      'highest control.tau_m_max_nm (fixed at configure)')

    def __post_init__(self):
        if self.on_violation not in ON_VIOLATION:
            raise ConfigError(f'on_violation must be one of {ON_VIOLATION}, '
                              f'got {self.on_violation!r}')
        check_ranges(self)
        _below('hard_position_min_rad', self.hard_position_min_rad,
               'hard_position_max_rad', self.hard_position_max_rad)
        _below('position_min_rad', self.position_min_rad,
               'position_max_rad', self.position_max_rad)
        _within('position_min_rad', self.position_min_rad, 'hard_position_min_rad',
                self.hard_position_min_rad, low=True)
        _within('position_max_rad', self.position_max_rad, 'hard_position_max_rad',
                self.hard_position_max_rad)
        _within('velocity_max_rad_s', self.velocity_max_rad_s, 'hard_velocity_max_rad_s',
                self.hard_velocity_max_rad_s)

    def check_torque(self, tau_m_max_nm):
        """:raises ConfigError: naming both parameters if the motor torque limit
        (`control.tau_m_max_nm`, N·m) exceeds `hard_tau_m_max_nm`."""
        if tau_m_max_nm > self.hard_tau_m_max_nm:
            raise ConfigError(
                f'control.tau_m_max_nm ({tau_m_max_nm:g} N·m) must not exceed '
                f'limits.hard_tau_m_max_nm ({self.hard_tau_m_max_nm:g} N·m), fixed at '
                'configure')

    # -- what arrives (the node checks it before the loop sees it) -----------------------

    def setpoint(self, position_rad, velocity_rad_s):
        """A streaming setpoint within the limits: (position rad, velocity rad/s, clipped).

        Clipped (`clip`): moved to the limit it was beyond, at rest there.

        :raises ValueError: naming the limit (a position beyond it with `reject`; a
            velocity beyond `velocity_max_rad_s`).
        """
        if abs(velocity_rad_s) > self.velocity_max_rad_s:
            raise ValueError(f'velocity {velocity_rad_s:.6g} rad/s exceeds '
                             f'limits.velocity_max_rad_s = {self.velocity_max_rad_s:g} rad/s')
        inside = self._position('position', position_rad)
        if inside != position_rad:
            return inside, 0.0, True
        return position_rad, velocity_rad_s, False

    def trajectory_points(self, points):
        """The waypoints within the limits: (JointPoints, how many were clipped).

        Each point's position is checked (`reject`) or clipped (`clip`: to the limit, at
        rest there); then each quintic between two points, as the trajectory will run it:
        its peak |v| and |a|, and with `reject` its positions between the points.

        :param points: :class:`~tsic_ros.control.command.JointPoints`
        :raises ValueError: naming the limit and the point or the points between which.
        """
        times, pos, vel, acc = (list(x) for x in points)
        clipped = 0
        for i, p in enumerate(pos):
            inside = self._position(f'point {i} position', p)
            if inside != p:
                pos[i], vel[i], acc[i] = inside, 0.0, 0.0
                clipped += 1
            self._peaks(f'at point {i}', abs(vel[i]), abs(acc[i]))
        for i in range(len(times) - 1):
            segment = QuinticSegment(times[i], times[i + 1], pos[i], pos[i + 1], vel[i],
                                     vel[i + 1], acc[i], acc[i + 1])
            reject = self.on_violation == 'reject'
            p_range, v_peak, a_peak = segment_peaks(segment, positions=reject)
            where = f'between points {i} and {i + 1}'
            self._peaks(where, v_peak, a_peak)
            if reject:
                for p in p_range:
                    self._position(f'{where} the position', p)
        return type(points)(times, pos, vel, acc), clipped

    # -- at the cycle it starts (the loop: from the command in force) -------------------

    def check_start(self, current, points):
        """How a trajectory leaves the command in force: the quintic joining it to the
        first point, or (first point at time 0) a step there.

        :param current: (position rad, velocity rad/s, acceleration rad/s²) now
        :param points: :class:`~tsic_ros.control.command.JointPoints` (checked already)
        :raises ValueError: naming the limit.
        """
        t1 = points.times_from_start_s[0]
        p1 = points.positions_rad[0]
        if t1 <= 0.0:
            step = abs(p1 - current[0])
            if step > self.setpoint_step_max_rad:
                raise ValueError(
                    f'its first point is at time 0, a step of {step:.6g} rad from the '
                    f'command in force, beyond limits.setpoint_step_max_rad = '
                    f'{self.setpoint_step_max_rad:g} rad (give it a time_from_start)')
            return
        segment = QuinticSegment(0.0, t1, current[0], p1, current[1],
                                 points.velocities_rad_s[0], current[2],
                                 points.accelerations_rad_s2[0])
        _, v_peak, a_peak = segment_peaks(segment, positions=False)
        self._peaks('from the command in force to point 0', v_peak, a_peak)

    def setpoint_join(self, t_s, current, position_rad, velocity_rad_s=0.0):
        """How the command in force goes to a setpoint: None (at once: a step within
        `setpoint_step_max_rad`), or the quintic that joins them (`clip`) in the shortest
        time within the velocity and acceleration limits.

        The join leaves the command's (p, v, a) and ends at the setpoint's velocity;
        where that cannot be done within the limits (a command still accelerating hard),
        it is lengthened, or in the end goes from rest to rest (the setpoint then held at
        rest).

        :param t_s: loop time now, s
        :param current: (position rad, velocity rad/s, acceleration rad/s²) now
        :raises ValueError: naming `setpoint_step_max_rad` (a larger step with `reject`).
        """
        p0, v0, a0 = current
        step = abs(position_rad - p0)
        if step <= self.setpoint_step_max_rad:
            return None
        if self.on_violation == 'reject':
            raise ValueError(
                f'setpoint {position_rad:.6g} rad is {step:.6g} rad from the command in '
                f'force ({p0:.6g} rad), beyond limits.setpoint_step_max_rad = '
                f'{self.setpoint_step_max_rad:g} rad (limits.on_violation clip joins it '
                'at the velocity limit)')
        duration = self.join_duration_s(step)
        if v0 or a0 or velocity_rad_s:
            # Leave the command as it moves; its acceleration only if the limits allow
            # (the law sees it with feed-forward only), else lengthened from its velocity.
            tries = ((a0, 1.0), *((0.0, _JOIN_STRETCH ** k) for k in range(_JOIN_TRIES)))
            for a_start, stretch in tries:
                join = SetpointJoin(t_s, t_s + stretch * duration, p0, position_rad, v0,
                                    velocity_rad_s, a_start, 0.0)
                _, v_peak, a_peak = segment_peaks(join, positions=False)
                if self._beyond(v_peak, a_peak) is None:
                    return join
        # From rest to rest: at the limits by construction.
        return SetpointJoin(t_s, t_s + duration, p0, position_rad)

    def join_duration_s(self, distance_rad):
        """The shortest rest-to-rest quintic over `distance_rad` within the velocity and
        acceleration limits, s."""
        distance = abs(distance_rad)
        return max(_PEAK_V * distance / self.velocity_max_rad_s,
                   (_PEAK_A * distance / self.acceleration_max_rad_s2) ** 0.5)

    # -- reporting ---------------------------------------------------------------------

    def summary(self, tau_m_max_nm):
        """{key: text} for /diagnostics; `tau_m_max_nm`: the motor torque limit in force."""
        return {
            'limits': (f'[{self.position_min_rad:g}, {self.position_max_rad:g}] rad, '
                       f'|v| ≤ {self.velocity_max_rad_s:g} rad/s, '
                       f'|a| ≤ {self.acceleration_max_rad_s2:g} rad/s², '
                       f'step ≤ {self.setpoint_step_max_rad:g} rad, '
                       f'|τm| ≤ {tau_m_max_nm:g} N·m, beyond: {self.on_violation}'),
            'hard_limits': (f'[{self.hard_position_min_rad:g}, '
                            f'{self.hard_position_max_rad:g}] rad, '
                            f'|v| ≤ {self.hard_velocity_max_rad_s:g} rad/s, '
                            f'|τm| ≤ {self.hard_tau_m_max_nm:g} N·m'),
        }

    # -- the checks --------------------------------------------------------------------

    def _position(self, what, position_rad):
        """`position_rad` if within the soft limits, else clipped (`clip`) or rejected."""
        if position_rad > self.position_max_rad:
            name, limit = 'position_max_rad', self.position_max_rad
        elif position_rad < self.position_min_rad:
            name, limit = 'position_min_rad', self.position_min_rad
        else:
            return position_rad
        if self.on_violation == 'clip':
            return limit
        raise ValueError(f'{what} {position_rad:.6g} rad is beyond limits.{name} = '
                         f'{limit:g} rad')

    def _beyond(self, v_peak, a_peak):
        """Which limit the peaks exceed, said (None: neither)."""
        if v_peak > self.velocity_max_rad_s * (1.0 + _ROUNDING):
            return (f'{v_peak:.4g} rad/s, beyond limits.velocity_max_rad_s = '
                    f'{self.velocity_max_rad_s:g} rad/s')
        if a_peak > self.acceleration_max_rad_s2 * (1.0 + _ROUNDING):
            return (f'{a_peak:.4g} rad/s², beyond limits.acceleration_max_rad_s2 = '
                    f'{self.acceleration_max_rad_s2:g} rad/s²')
        return None

    def _peaks(self, where, v_peak, a_peak):
        beyond = self._beyond(v_peak, a_peak)
        if beyond is not None:
            raise ValueError(f'{where} it reaches {beyond}')


class SetpointJoin(QuinticSegment):
    """The quintic that joins the command to a setpoint; from its end on, the setpoint
    exactly (position rad, velocity rad/s), as a held setpoint is."""

    def __init__(self, t0, t1, p0, p1, v0=0.0, v1=0.0, a0=0.0, a1=0.0):
        super().__init__(t0, t1, p0, p1, v0, v1, a0, a1)
        self._end = (p1, v1, a1)

    def sample(self, t):
        if t >= self.t1:
            return self._end
        return super().sample(t)


def _below(low_name, low, high_name, high):
    if not low < high:
        raise ConfigError(f'{low_name} ({low:g}) must be below {high_name} ({high:g})')


def _within(name, value, hard_name, hard, low=False):
    if (value < hard) if low else (value > hard):
        side = 'below' if low else 'above'
        raise ConfigError(f'{name} ({value:g}) must not be {side} {hard_name} ({hard:g}), '
                          'the hard limit fixed at configure')


# -- the peaks of a quintic ------------------------------------------------------------

def segment_peaks(segment, positions=True):
    """((min, max) position rad, peak |velocity| rad/s, peak |acceleration| rad/s²) of a
    quintic `segment` over its span, exact to rounding (the position range None unless
    `positions`: it costs as much again).

    From its samples alone: its acceleration is a cubic, which four samples fix; velocity
    and position are its integrals. Extremes lie at the ends or where the next derivative
    is zero, found by bisection between that derivative's own extremes.
    """
    t0, span = segment.t0, segment.t1 - segment.t0
    samples = [segment.sample(t0 + span * s) for s in (0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0)]
    p0, v0, _ = samples[0]
    y0, y1, y2, y3 = (a for _, _, a in samples)
    # Newton's forward differences at x = 3s, expanded in s.
    d1, d2, d3 = y1 - y0, y2 - 2.0 * y1 + y0, y3 - 3.0 * y2 + 3.0 * y1 - y0
    acc = [y0, 3.0 * (d1 - d2 / 2.0 + d3 / 3.0), 4.5 * (d2 - d3), 4.5 * d3]
    vel = [v0] + [span * c / (k + 1) for k, c in enumerate(acc)]
    jerk_roots = _quadratic_roots(*_derivative(acc))
    acc_roots = _roots(acc, [0.0, *jerk_roots, 1.0])
    v_peak = max(abs(_value(vel, s)) for s in (0.0, 1.0, *acc_roots))
    a_peak = max(abs(_value(acc, s)) for s in (0.0, 1.0, *jerk_roots))
    if not positions:
        return None, v_peak, a_peak
    pos = [p0] + [span * c / (k + 1) for k, c in enumerate(vel)]
    p_values = [_value(pos, s) for s in (0.0, 1.0, *_roots(vel, [0.0, *acc_roots, 1.0]))]
    return (min(p_values), max(p_values)), v_peak, a_peak


def _value(coeffs, s):
    out = 0.0
    for c in reversed(coeffs):
        out = out * s + c
    return out


def _derivative(coeffs):
    return [k * c for k, c in enumerate(coeffs)][1:]


def _quadratic_roots(c0, c1, c2):
    """The roots in (0, 1) of c0 + c1·s + c2·s², increasing."""
    if abs(c2) <= 1e-12 * (abs(c1) + abs(c0)):
        root = -c0 / c1 if c1 else -1.0
        return [root] if 0.0 < root < 1.0 else []
    disc = c1 * c1 - 4.0 * c2 * c0
    if disc < 0.0:
        return []
    # The stable pair: no difference of nearly equal numbers.
    q = -0.5 * (c1 + math.copysign(math.sqrt(disc), c1))
    roots = sorted((q / c2, c0 / q) if q else (0.0,))
    return [r for r in roots if 0.0 < r < 1.0]


def _roots(coeffs, edges):
    """The roots in [0, 1] of a polynomial (lowest coefficient first) that is monotone
    between consecutive `edges`: one per sign change, by the Illinois method (regula falsi
    that halves a stuck end: a few steps where bisection needs thirty)."""
    if len(coeffs) == 2:  # a line: its root directly, no edges needed
        root = -coeffs[0] / coeffs[1] if coeffs[1] else -1.0
        return [root] if 0.0 < root < 1.0 else []
    out = []
    for lo, hi in zip(edges, edges[1:]):
        f_lo, f_hi = _value(coeffs, lo), _value(coeffs, hi)
        if (f_lo < 0.0) == (f_hi < 0.0) or f_lo == 0.0:
            continue
        side = 0
        for _ in range(_ROOT_STEPS):
            mid = (lo * f_hi - hi * f_lo) / (f_hi - f_lo)
            f_mid = _value(coeffs, mid)
            if (f_mid < 0.0) == (f_hi < 0.0):
                hi, f_hi = mid, f_mid
                if side == -1:
                    f_lo *= 0.5
                side = -1
            else:
                lo, f_lo = mid, f_mid
                if side == 1:
                    f_hi *= 0.5
                side = 1
            if hi - lo < _ROOT_TOLERANCE or f_mid == 0.0:
                break
        out.append(mid)
    return out
