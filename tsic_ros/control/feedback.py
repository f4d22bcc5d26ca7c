"""What the position loop closes on: the load, the motor, or both (SPEC §3, step 7).

The paper's law (`paper`) closes position *and* damping on the load encoder. Through the
gear's backlash that loop hunts at rest: the DOB acts as an integrator on the load-side
error, and the load is cut off from the motor inside the gap, so the integral winds the
motor from one flank to the other (a limit cycle of ±1.5 mrad, 0.55 s, at the defaults).
The remedies servo drives with a second encoder ship, as selectable laws:

- `dual_loop`: position from the load encoder, damping from the motor encoder (θ̇m/n).
  The damping no longer sees the gap, but the integral still does: the motor wanders
  inside the gap while the load sticks.
- `blend`: a complementary blend, θ = θm/n + LPF(θl − θm/n) at `blend_rad_s`, and damping
  from the motor: below the blend the loop sees the load, above it the motor.
- `dual_hold` (default) and `blend_hold`: the same, plus an in-position hold. Once the
  command is still and |θcmd − θl − θc| has stayed inside `hold_window_rad` for
  `hold_settle_s`, the loop closes on the *motor* alone, at the motor angle it had then
  (plus any later change of the compliance θc), with the damping scaled by
  `hold_kd_scale`. The load is then held by the gear or rests by its own friction; the
  integral sees no dead zone. The hold ends when the command moves or the error leaves
  twice the window (a push on the link, a new setpoint), and the loop closes on the load
  again. Why the extra damping: inside the gap at near-zero speed the motor's friction is
  steep (smoothed Coulomb), and through the DOB's finite bandwidth it acts as extra
  inertia, ~25× Jm here, which leaves the motor-side PD at ζ ≈ 0.25; ×3 gives ζ ≈ 0.7.

Measured side by side (README, "Rest without hunting"; `tsic-experiment rest`).
"""

__all__ = ['FEEDBACKS', 'JointFeedback']

from tsic_ros.control.filters import LowPass

FEEDBACKS = ('paper', 'dual_loop', 'blend', 'dual_hold', 'blend_hold')
# The hold ends when the error leaves this many windows (hysteresis against chatter).
HOLD_EXIT_WINDOWS = 2.0


class JointFeedback:
    """Per period: the angle and speed the position loop uses, and the damping scale.

    :param feedback: one of :data:`FEEDBACKS`
    :param n: reduction ratio
    :param blend_rad_s: cross-over of the complementary blend, rad/s
    :param hold_window_rad: in-position window on |θcmd − θl − θc|, rad
    :param hold_settle_s: how long the error stays inside before the hold, s
    :param hold_kd_scale: damping gain factor while held
    :param ts_s: control period, s
    """

    def __init__(self, feedback, n, blend_rad_s, hold_window_rad, hold_settle_s,
                 hold_kd_scale, ts_s):
        self.feedback = feedback
        self._inv_n = 1.0 / n
        self._load_position = feedback in ('paper', 'dual_loop', 'dual_hold')
        self._load_speed = feedback == 'paper'
        self._holds = feedback.endswith('_hold')
        self._gap = LowPass(blend_rad_s, ts_s)
        self._ts = ts_s
        self.retune(hold_window_rad, hold_settle_s, hold_kd_scale)
        self.reset()

    def retune(self, hold_window_rad, hold_settle_s, hold_kd_scale):
        """New hold window, settle time and damping scale (the law itself is fixed)."""
        self._window = hold_window_rad
        self._exit = HOLD_EXIT_WINDOWS * hold_window_rad
        self._settle_cycles = max(1, round(hold_settle_s / self._ts))
        self._kd_scale = hold_kd_scale

    def reset(self, theta_m_rad=None, theta_l_rad=None):
        """Forget the hold; known angles start the blend at their offset."""
        if theta_m_rad is None or theta_l_rad is None:
            self._gap.reset()
        else:
            self._gap.reset(theta_l_rad - theta_m_rad * self._inv_n)
        self._inside = 0
        self._offset = None

    @property
    def holding(self):
        """True while the in-position hold closes the loop on the motor."""
        return self._offset is not None

    def step(self, theta_m_rad, omega_m_rad_s, theta_l_rad, omega_l_rad_s, target_rad,
             still):
        """One period.

        :param theta_m_rad: motor angle, rad at the motor (and its speed, rad/s)
        :param theta_l_rad: load angle, rad (and its speed, rad/s)
        :param target_rad: where the load should be, θcmd − θc, rad
        :param still: True while the command neither moves nor accelerates
        :returns: (angle rad, speed rad/s, damping scale), load side
        """
        theta_ml = theta_m_rad * self._inv_n
        if self._load_position:
            pos = theta_l_rad
        else:
            pos = theta_ml + self._gap.step(theta_l_rad - theta_ml)
        vel = omega_l_rad_s if self._load_speed else omega_m_rad_s * self._inv_n
        if not self._holds:
            return pos, vel, 1.0
        err = target_rad - theta_l_rad
        if not still or abs(err) >= (self._window if self._offset is None else self._exit):
            self._inside = 0
            self._offset = None
            return pos, vel, 1.0
        if self._offset is None:
            self._inside += 1
            if self._inside < self._settle_cycles:
                return pos, vel, 1.0
            # Hold the motor where it is now: the target stays where it was.
            self._offset = target_rad - theta_ml
        return theta_ml + self._offset, vel, self._kd_scale
