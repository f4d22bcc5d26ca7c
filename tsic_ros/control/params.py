"""The controller's parameters: one typed, validated object (defaults: paper Tables I, II).

Field names carry their units. ωτ and ζτ were set experimentally in the paper and are not
given there; the defaults here are this package's choice (see README, "Control law").
"""

import dataclasses

from tsic_ros.control.feedback import FEEDBACKS
from tsic_ros.exceptions import ConfigError
from tsic_ros.validation import (build_dataclass, check_ranges, ranged, require_finite,
                                 require_non_negative, require_positive)

KF_MODES = ('schedule', 'fixed')


@dataclasses.dataclass(frozen=True)
class ControllerParams:
    """Every constant of the composed joint controller (SPEC §3)."""

    ts_s: float = 100e-6
    n: float = 75.8
    jm_kgm2: float = 3.33e-6
    jl_kgm2: float = 1.03e-2
    g_pd_rad_s: float = 1000.0
    g_dob_rad_s: float = 300.0
    g_medob_rad_s: float = 300.0
    tau_fc_nm: float = 0.0011
    dv_nms_rad: float = 0.00002
    omega_dz_rad_s: float = 3.0
    kp: float = ranged(150.0, 0.0, 1e6)
    kd: float = ranged(30.0, 0.0, 1e4)
    # Design helper of eq. 12: when omega_p_rad_s > 0, kp = ωp² and kd = 2ζp·ωp win.
    omega_p_rad_s: float = 0.0
    zeta_p: float = 0.0
    jc_max_kgm2: float = 1000.0
    jc_min_kgm2: float = 0.0225
    a_per_nm: float = ranged(17.0, 0.0, 1000.0)
    omega_tau_rad_s: float = 3.0
    zeta_tau: float = ranged(1.0, 0.0, 10.0)
    kf_mode: str = 'schedule'
    jc_fixed_kgm2: float = 0.03
    ate_compensation: bool = True
    # τ̂bl also into the impedance input: what makes the compensation lower the contact
    # peak in this model (README, "Why the paper's route gives little here").
    ate_in_impedance: bool = True
    # τ̂bl joins τ̂ext only while |τ̂ext| >= ate_gate_nm (0: always, as the paper writes it).
    ate_gate_nm: float = 0.2
    feedforward: bool = False
    # What the position loop closes on (control/feedback.py); 'paper' is eq. 11 as written.
    feedback: str = 'dual_hold'
    blend_rad_s: float = ranged(2.0, 0.01, 1000.0, 'cross-over of the blend, rad/s')
    hold_window_rad: float = ranged(0.2e-3, 0.0, 0.1, 'in-position window, rad')
    hold_settle_s: float = ranged(0.2, 0.0, 10.0, 'time inside the window before holding, s')
    hold_kd_scale: float = ranged(3.0, 0.1, 100.0, 'damping factor while held')
    # Gravity model (control/gravity.py): off for a balanced link, as in the paper.
    gravity_model: bool = False
    link_mass_kg: float = ranged(0.5, 0.0, 1000.0, 'link mass, kg')
    link_com_m: float = ranged(0.1, 0.0, 10.0, 'axis to the link centre of mass, m')
    horizontal_rad: float = ranged(0.0, -10.0, 10.0, 'load angle of the horizontal link, rad')
    payload_mass_kg: float = ranged(0.0, 0.0, 1000.0, 'payload mass, kg (may change live)')
    payload_radius_m: float = ranged(0.2, 0.0, 10.0, 'axis to the payload, m')
    tau_m_max_nm: float = ranged(0.64, 0.0, 100.0)

    def __post_init__(self):
        for name in ('ts_s', 'n', 'jm_kgm2', 'jl_kgm2', 'g_pd_rad_s', 'g_dob_rad_s',
                     'g_medob_rad_s', 'jc_max_kgm2', 'jc_min_kgm2', 'omega_tau_rad_s',
                     'zeta_tau', 'jc_fixed_kgm2', 'tau_m_max_nm'):
            require_positive(name, getattr(self, name))
        for name in ('tau_fc_nm', 'dv_nms_rad', 'omega_dz_rad_s', 'kp', 'kd',
                     'omega_p_rad_s', 'zeta_p', 'a_per_nm', 'ate_gate_nm'):
            require_non_negative(name, getattr(self, name))
        check_ranges(self)
        if self.jc_min_kgm2 > self.jc_max_kgm2:
            raise ConfigError(f'jc_min_kgm2 ({self.jc_min_kgm2}) must not exceed '
                              f'jc_max_kgm2 ({self.jc_max_kgm2})')
        if self.feedback not in FEEDBACKS:
            raise ConfigError(f'feedback must be one of {FEEDBACKS}, got {self.feedback!r}')
        if self.kf_mode not in KF_MODES:
            raise ConfigError(f'kf_mode must be one of {KF_MODES}, got {self.kf_mode!r}')
        if self.omega_p_rad_s > 0.0 and self.zeta_p <= 0.0:
            raise ConfigError('zeta_p must be > 0 when omega_p_rad_s is set')
        if self.kp_gain <= 0.0:
            raise ConfigError('kp must be > 0 (or omega_p_rad_s set)')
        # The filters are backward Euler and stay stable at any g·Ts; the impedance
        # integrator is semi-implicit Euler (stable while ωτ·Ts < 2): keep a wide margin.
        if self.omega_tau_rad_s * self.ts_s >= 1.0:
            raise ConfigError(f'omega_tau_rad_s ({self.omega_tau_rad_s}) is too high for '
                              f'ts_s ({self.ts_s}): need omega_tau_rad_s * ts_s < 1')
        require_finite('ts_s', self.ts_s)

    @property
    def kp_gain(self):
        """Proportional gain kp in 1/s² (eq. 12 when ωp is given)."""
        if self.omega_p_rad_s > 0.0:
            return self.omega_p_rad_s ** 2
        return self.kp

    @property
    def kd_gain(self):
        """Derivative gain kd in 1/s (eq. 12 when ωp is given)."""
        if self.omega_p_rad_s > 0.0:
            return 2.0 * self.zeta_p * self.omega_p_rad_s
        return self.kd

    @property
    def jn_kgm2(self):
        """Nominal inertia at the load, Jn = Jl + Jm·n² (eq. 16)."""
        return self.jl_kgm2 + self.jm_kgm2 * self.n ** 2

    @classmethod
    def from_mapping(cls, mapping, section='control'):
        """:raises ConfigError: naming `section.key` on any invalid or unknown value."""
        return build_dataclass(cls, mapping, section)

    def replace(self, **changes):
        """A copy with `changes` applied and validated."""
        return dataclasses.replace(self, **changes)


