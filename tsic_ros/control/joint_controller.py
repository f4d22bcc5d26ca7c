"""The composed joint controller: one `step()` per control period (SPEC §3, steps 1–8)."""

import math
from typing import NamedTuple

from tsic_ros.exceptions import ConfigError
from tsic_ros.control.backlash import AteEstimator
from tsic_ros.control.collision import CollisionDetector, CollisionParams
from tsic_ros.control.dob import DisturbanceObserver
from tsic_ros.control.feedback import JointFeedback
from tsic_ros.control.filters import PseudoDerivative
from tsic_ros.control.friction import FrictionModel
from tsic_ros.control.gravity import GravityModel
from tsic_ros.control.impedance import Impedance
from tsic_ros.control.kf_schedule import FixedKf, KfSchedule
from tsic_ros.control.medob import MultiEncoderObserver


# Parameters that size the filters' state: changing them needs a fresh controller.
STRUCTURAL = ('ts_s', 'n', 'jm_kgm2', 'jl_kgm2', 'g_pd_rad_s', 'g_dob_rad_s', 'g_medob_rad_s',
              'omega_tau_rad_s', 'zeta_tau', 'feedback', 'blend_rad_s')
_INPUTS = ('theta_m_rad', 'theta_l_rad', 'theta_cmd_rad', 'omega_cmd_rad_s', 'alpha_cmd_rad_s2')


def _input_fault(*values):
    """The fault reason for inputs whose sum is not finite, naming the bad ones."""
    bad = ', '.join(f'{name} = {value!r}' for name, value in zip(_INPUTS, values)
                    if not math.isfinite(value))
    return f'non-finite controller input: {bad or "inputs beyond the float range"}'


class ControllerState(NamedTuple):
    """The controller's internals after a step (for logging and tests); SI units."""

    omega_m_rad_s: float
    omega_l_rad_s: float
    tau_f_nm: float
    tau_ext_nm: float
    tau_bl_nm: float
    ate_rad: float
    kf_kgm2: float
    theta_c_rad: float
    omega_c_rad_s: float
    alpha_c_rad_s2: float
    alpha_ref_rad_s2: float
    tau_dis_nm: float
    tau_m_ref_nm: float
    tau_m_nm: float
    saturated: bool
    fault: bool
    tau_g_nm: float
    holding: bool
    collision: bool = False
    """The collision reflex holds the command (comply or stop) until a new one."""


class JointController:
    """DOB + MEDOB + Kf-scheduled impedance + ATE compensation for one joint.

    `step()` takes the two encoder angles and the command, and returns the saturated motor
    torque to send. That value is also what the observers see as the applied torque next
    period, so saturation never winds anything up. No clock is read: the period is
    `params.ts_s`.

    :param params: a validated :class:`~tsic_ros.control.params.ControllerParams`
    :param collision: the collision reflex, :class:`~tsic_ros.control.collision.
        CollisionParams` (default: none)
    """

    def __init__(self, params, collision=None):
        self._collision = CollisionDetector(collision or CollisionParams())
        p = self.params = params
        ts = p.ts_s
        self._pd_m = PseudoDerivative(p.g_pd_rad_s, ts)
        self._pd_l = PseudoDerivative(p.g_pd_rad_s, ts)
        self._medob = MultiEncoderObserver(p.n, p.jm_kgm2, p.jl_kgm2, p.g_medob_rad_s, ts)
        self._dob = DisturbanceObserver(p.jm_kgm2, p.g_dob_rad_s, ts)
        self._ate = AteEstimator(p.n, p.jl_kgm2, p.g_pd_rad_s, ts)
        self._impedance = Impedance(p.omega_tau_rad_s, p.zeta_tau, ts)
        self._feedback = JointFeedback(p.feedback, p.n, p.blend_rad_s, p.hold_window_rad,
                                       p.hold_settle_s, p.hold_kd_scale, ts)
        self._njm = p.n * p.jm_kgm2
        self._apply_gains(p)
        self.reset()

    def _apply_gains(self, p):
        if p.kf_mode == 'fixed':
            self._kf = FixedKf(p.jc_fixed_kgm2)
        else:
            self._kf = KfSchedule(p.jc_max_kgm2, p.jc_min_kgm2, p.a_per_nm)
        self._friction = FrictionModel(p.dv_nms_rad, p.tau_fc_nm, p.omega_dz_rad_s)
        self._kp = p.kp_gain
        self._kd = p.kd_gain
        self._tau_max = p.tau_m_max_nm
        self._ate_gate = p.ate_gate_nm
        self._gravity = None
        if p.gravity_model:
            self._gravity = GravityModel(p.link_mass_kg, p.link_com_m, p.payload_mass_kg,
                                         p.payload_radius_m, p.horizontal_rad)
        self._feedback.retune(p.hold_window_rad, p.hold_settle_s, p.hold_kd_scale)

    def retune(self, params):
        """Switch to `params` without touching the observers' state (bumpless).

        Only gains, limits, the friction model and the Kf schedule can change this way;
        the period, inertias, ratio and filter bandwidths shape the state itself.

        :raises ConfigError: naming the first structural parameter that differs.
        """
        for name in STRUCTURAL:
            if getattr(params, name) != getattr(self.params, name):
                raise ConfigError(f'{name} cannot change while the loop runs; '
                                  'deactivate, change it, then activate')
        self.params = params
        self._apply_gains(params)

    def reset(self, theta_m_rad=None, theta_l_rad=None):
        """Forget all history; known starting angles prime the derivatives."""
        self._pd_m.reset(theta_m_rad)
        self._pd_l.reset(theta_l_rad)
        self._ate.reset(theta_m_rad, theta_l_rad)
        self._medob.reset()
        self._dob.reset()
        self._impedance.reset()
        self._feedback.reset(theta_m_rad, theta_l_rad)
        self._tau_applied = 0.0
        self._collision.reset()
        self._hold_cmd = None
        self._fault = False
        self._reason = ''
        self._last = None

    @property
    def fault(self):
        """True once a step had a non-finite input or torque; latched until `reset()`."""
        return self._fault

    # -- the collision reflex (control/collision.py) -------------------------------------

    @property
    def collision(self):
        """The :class:`~tsic_ros.control.collision.CollisionDetector` (count, peak_nm)."""
        return self._collision

    @property
    def reflex_hold_rad(self):
        """The command the reflex holds, rad (None while no reflex holds one)."""
        return self._hold_cmd

    def clear_reflex(self):
        """A new command arrived: the reflex lets go and the detector watches again."""
        self._hold_cmd = None
        self._collision.clear()

    def set_collision(self, params):
        """New `collision.*` parameters, live; a reflex in progress goes on."""
        self._collision.params = params

    @staticmethod
    def rest_command_rad(theta_m_rad, theta_l_rad):
        """The command that holds the joint where it is: the load angle, rad."""
        return theta_l_rad

    @property
    def fault_reason(self):
        """Why :attr:`fault` is set ('' while it is not)."""
        return self._reason

    def step(self, theta_m_rad, theta_l_rad, theta_cmd_rad, omega_cmd_rad_s=0.0,
             alpha_cmd_rad_s2=0.0):
        """One control period.

        :param theta_m_rad: motor-side angle, rad at the motor
        :param theta_l_rad: load-side angle, rad
        :param theta_cmd_rad: angle command, rad (load side)
        :param omega_cmd_rad_s: velocity command, rad/s
        :param alpha_cmd_rad_s2: acceleration command, used when `feedforward` is on
        :returns: the saturated motor torque command in N·m (0 after a fault)
        """
        # A non-finite input faults in its own period, also where the law would not pass it
        # on then (the first sample after a bare reset() only primes the derivatives; the
        # acceleration command is unused without feed-forward). The sum is not finite iff
        # an input is not (or the sum overflows, far beyond any angle): one test, no call.
        total = theta_m_rad + theta_l_rad + theta_cmd_rad + omega_cmd_rad_s + alpha_cmd_rad_s2
        if total - total != 0.0 and not self._fault:
            self._fault = True
            self._reason = _input_fault(theta_m_rad, theta_l_rad, theta_cmd_rad,
                                        omega_cmd_rad_s, alpha_cmd_rad_s2)
        p = self.params
        tau_applied = self._tau_applied
        omega_m = self._pd_m.step(theta_m_rad)
        omega_l = self._pd_l.step(theta_l_rad)
        tau_f = self._friction.torque(omega_m)
        tau_ext = self._medob.step(tau_applied, tau_f, omega_m, omega_l)
        # The modelled weight is not contact: what is left of τ̂ext is.
        tau_g = 0.0
        if self._gravity is not None:
            tau_g = self._gravity.torque(theta_l_rad)
            tau_ext -= tau_g
        tau_bl = self._ate.step(theta_m_rad, theta_l_rad)
        # The ATE term counts only once the MEDOB itself sees more than the free-motion
        # estimation error: the gear crossing its backlash at a torque reversal gives ATE
        # spikes as large as a contact's, which would soften the joint in free motion.
        tau_c = tau_ext
        if abs(tau_ext) >= self._ate_gate:
            tau_c += tau_bl
        tau_sched = tau_c if p.ate_compensation else tau_ext
        if self._collision.step(tau_sched):
            self._react(theta_l_rad)
        kf = self._kf.gain(tau_sched)
        if self._hold_cmd is not None:
            theta_cmd_rad, omega_cmd_rad_s, alpha_cmd_rad_s2 = self._hold_cmd, 0.0, 0.0
            if self._collision.params.reaction == 'comply':
                kf = p.jc_min_kgm2
        tau_imp = tau_c if p.ate_in_impedance else tau_ext
        alpha_c, omega_c, theta_c = self._impedance.step(tau_imp, kf)
        still = omega_cmd_rad_s == 0.0 and alpha_cmd_rad_s2 == 0.0
        pos, vel, kd_scale = self._feedback.step(theta_m_rad, omega_m, theta_l_rad, omega_l,
                                                 theta_cmd_rad - theta_c, still)
        alpha_ref = (-alpha_c + self._kp * (theta_cmd_rad - pos - theta_c)
                     + self._kd * kd_scale * (omega_cmd_rad_s - vel - omega_c))
        if p.feedforward:
            alpha_ref += alpha_cmd_rad_s2
        tau_dis = self._dob.step(tau_applied, omega_m)
        tau_ref = self._njm * alpha_ref + tau_dis
        tau_max = self._tau_max
        if tau_ref - tau_ref != 0.0:
            # NaN or infinity reached the law (bad input upstream): send nothing, say so.
            tau = 0.0
            if not self._fault:
                self._fault = True
                self._reason = 'controller produced a non-finite torque'
        elif tau_ref > tau_max:
            tau = tau_max
        elif tau_ref < -tau_max:
            tau = -tau_max
        else:
            tau = tau_ref
        if self._fault:
            tau = 0.0
        self._tau_applied = tau
        fault = self._fault
        # The fields of ControllerState in its order, as a bare tuple: this runs every
        # period, and the named record is made only when someone asks (snapshot).
        self._last = (omega_m, omega_l, tau_f, tau_ext, tau_bl, self._ate.error_rad, kf,
                      theta_c, omega_c, alpha_c, alpha_ref, tau_dis, tau_ref, tau,
                      tau != tau_ref and not fault, fault, tau_g, self._feedback.holding,
                      self._hold_cmd is not None)
        return tau

    def _react(self, theta_l_rad):
        c = self._collision
        if c.params.reaction == 'fault':
            if not self._fault:
                self._fault = True
                self._reason = (f'collision: |tau_hat| {c.peak_nm:.3g} N·m above '
                                f'collision.torque_nm = {c.params.torque_nm:g} for '
                                f'{c.params.cycles} periods')
        else:  # comply, stop: the present position becomes the command
            self._hold_cmd = theta_l_rad

    def snapshot(self):
        """The internals of the last step, a :class:`ControllerState` (None before one)."""
        last = self._last
        return None if last is None else ControllerState._make(last)
