"""A motor-side position servo with the DOB: what the calibration moves the joint with.

The joint controller closes its loop on the load encoder and needs the friction, the load
inertia and a right load encoder to do so. Calibration finds those out, so it cannot use
them: this servo closes on the motor encoder alone, nominalised by the DOB (paper eqs.
4–5), and follows a command given at the load side (θm/n):

    θ̈ref = n·θ̈cmd + kp·(n·θcmd − θm) + kd·(n·θ̇cmd − ω̂m)
    τm = sat(Jm·θ̈ref + τ̂dis)

With the DOB the motor behaves as Jm whatever the gear, the load and the friction do, so
the PD's poles are those of s² + kd·s + kp. The load encoder is read but not used, so a
reversed or mis-scaled one cannot make the loop unstable. It has the joint controller's
interface (`reset`, `step`, `fault`, `snapshot`, `retune`), so the controller's loop runs
it unchanged.
"""

import dataclasses
import math
from typing import NamedTuple

from tsic_ros.control.dob import DisturbanceObserver
from tsic_ros.control.filters import PseudoDerivative
from tsic_ros.exceptions import ConfigError
from tsic_ros.validation import check_ranges, ranged, require_positive

__all__ = ['MotorServo', 'ServoParams', 'ServoState']


@dataclasses.dataclass(frozen=True)
class ServoParams:
    """The servo's constants; the plant-side ones come from the controller's parameters.

    Default gains: ωp = 40 rad/s, ζ = 1 at the motor (kp = ωp², kd = 2ζωp).
    """

    ts_s: float = 1e-3
    n: float = 75.8
    jm_kgm2: float = 3.33e-6
    g_pd_rad_s: float = 1000.0
    g_dob_rad_s: float = 300.0
    kp: float = ranged(1600.0, 0.0, 1e7, 'motor position gain, 1/s^2')
    kd: float = ranged(80.0, 0.0, 1e5, 'motor velocity gain, 1/s')
    tau_m_max_nm: float = 0.64
    travel_rad: float = ranged(3.5, 0.0, 1000.0, 'largest travel from the start, rad (load)')
    max_error_rad: float = ranged(0.02, 0.0, 100.0, 'largest |θcmd − θm/n|, rad (load side)')

    def __post_init__(self):
        for name in ('ts_s', 'n', 'jm_kgm2', 'g_pd_rad_s', 'g_dob_rad_s', 'tau_m_max_nm'):
            require_positive(name, getattr(self, name))
        check_ranges(self)

    @classmethod
    def from_controller(cls, params, **changes):
        """The servo for a joint whose controller has `params` (ControllerParams)."""
        return cls(ts_s=params.ts_s, n=params.n, jm_kgm2=params.jm_kgm2,
                   g_pd_rad_s=params.g_pd_rad_s, g_dob_rad_s=params.g_dob_rad_s,
                   tau_m_max_nm=params.tau_m_max_nm, **changes)


class ServoState(NamedTuple):
    """The servo's internals after a step (SI units)."""

    omega_m_rad_s: float
    omega_l_rad_s: float
    tau_dis_nm: float
    tau_m_nm: float
    fault: bool


class MotorServo:
    """Motor-side PD + DOB following a load-side command; see the module's derivation.

    :param params: :class:`ServoParams`
    """

    def __init__(self, params):
        self.params = p = params
        self._pd_m = PseudoDerivative(p.g_pd_rad_s, p.ts_s)
        self._pd_l = PseudoDerivative(p.g_pd_rad_s, p.ts_s)
        self._dob = DisturbanceObserver(p.jm_kgm2, p.g_dob_rad_s, p.ts_s)
        self.reset()

    def reset(self, theta_m_rad=None, theta_l_rad=None):
        """Forget the history; the angles given are where the travel is measured from."""
        self._pd_m.reset(theta_m_rad)
        self._pd_l.reset(theta_l_rad)
        self._dob.reset()
        self._start = (theta_m_rad, theta_l_rad)
        self._tau = 0.0
        self._tau_dis = 0.0
        self._error_rad = 0.0
        self._fault = False
        self.fault_reason = ''

    reflex_hold_rad = None
    """The servo has no collision reflex (the loop asks every law)."""
    collision = None

    def clear_reflex(self):
        """Nothing to clear: see :attr:`reflex_hold_rad`."""

    def rest_command_rad(self, theta_m_rad, theta_l_rad):
        """The command that holds the joint where it is: θm/n, rad (load side)."""
        return theta_m_rad / self.params.n

    @property
    def fault(self):
        """True once a step was refused (travel, a non-finite value); latched until reset."""
        return self._fault

    def retune(self, params):
        """:raises ConfigError: always; the servo's gains are fixed for a calibration."""
        raise ConfigError('the calibration servo cannot be retuned while it runs')

    def step(self, theta_m_rad, theta_l_rad, theta_cmd_rad, omega_cmd_rad_s=0.0,
             alpha_cmd_rad_s2=0.0):
        """One period: the motor torque in N·m (0 once faulted) for a load-side command."""
        if self._fault:
            return 0.0
        p = self.params
        n = p.n
        omega_m = self._pd_m.step(theta_m_rad)
        self._pd_l.step(theta_l_rad)
        self._tau_dis = self._dob.step(self._tau, omega_m)
        self._error_rad = theta_cmd_rad - theta_m_rad / n
        alpha = (n * alpha_cmd_rad_s2 + p.kp * (n * theta_cmd_rad - theta_m_rad)
                 + p.kd * (n * omega_cmd_rad_s - omega_m))
        tau = p.jm_kgm2 * alpha + self._tau_dis
        limit = p.tau_m_max_nm
        tau = min(max(tau, -limit), limit)
        reason = self._refusal(theta_m_rad, theta_l_rad, tau)
        if reason:
            self._fault = True
            self.fault_reason = reason
            self._tau = 0.0
            return 0.0
        self._tau = tau
        return tau

    def _refusal(self, theta_m_rad, theta_l_rad, tau):
        if not math.isfinite(tau):
            return 'the calibration servo produced a non-finite torque'
        error = abs(self._error_rad)
        if error > self.params.max_error_rad:
            return (f'the motor does not follow its command ({error:.4f} rad behind, '
                    f'max_error_rad = {self.params.max_error_rad}): encoder.direction_m or '
                    "the drive's torque sign")
        m0, l0 = self._start
        travel = self.params.travel_rad
        if m0 is not None and abs(theta_m_rad - m0) / self.params.n > travel:
            return (f'the motor moved {abs(theta_m_rad - m0) / self.params.n:.3f} rad '
                    f'(load side) from the start, beyond travel_rad = {travel} rad')
        if l0 is not None and abs(theta_l_rad - l0) > travel:
            return (f'the load moved {abs(theta_l_rad - l0):.3f} rad from the start, beyond '
                    f'travel_rad = {travel} rad')
        return ''

    def snapshot(self):
        """:class:`ServoState` after the last step."""
        return ServoState(self._pd_m.output, self._pd_l.output, self._tau_dis, self._tau,
                          self._fault)
