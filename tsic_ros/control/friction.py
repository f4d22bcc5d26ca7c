"""The controller's friction model, motor side (paper eq. 7, SPEC §3.2), and its fit."""

from typing import NamedTuple

__all__ = ['FrictionFit', 'FrictionModel', 'fit_friction']


class FrictionModel:
    """`τf = Dv·ω + τfc·sgn(ω)`, and 0 inside the dead zone |ω| ≤ ω_dz (against chattering).

    :param dv_nms_rad: viscous coefficient Dv, N·m·s/rad (motor side)
    :param tau_fc_nm: Coulomb torque τfc, N·m (motor side)
    :param omega_dz_rad_s: dead zone half-width, rad/s at the motor (paper: 3.0)
    """

    def __init__(self, dv_nms_rad, tau_fc_nm, omega_dz_rad_s):
        self.dv_nms_rad = dv_nms_rad
        self.tau_fc_nm = tau_fc_nm
        self.omega_dz_rad_s = omega_dz_rad_s

    def torque(self, omega_m_rad_s):
        """Modelled friction torque in N·m at motor speed `omega_m_rad_s`."""
        if omega_m_rad_s > self.omega_dz_rad_s:
            return self.dv_nms_rad * omega_m_rad_s + self.tau_fc_nm
        if omega_m_rad_s < -self.omega_dz_rad_s:
            return self.dv_nms_rad * omega_m_rad_s - self.tau_fc_nm
        return 0.0


class FrictionFit(NamedTuple):
    """Dv and τfc fitted to torques measured at constant speeds (motor side)."""

    dv_nms_rad: float
    tau_fc_nm: float
    offset_nm: float
    """The part that does not depend on the direction (a load's weight averaged over the
    same travel, a torque bias): fitted so that it does not bias Dv and τfc."""
    residual_rms_nm: float
    dv_spread_nms_rad: float
    """Standard error of Dv from the residuals."""
    tau_fc_spread_nm: float
    """Standard error of τfc from the residuals."""


def fit_friction(omega_m_rad_s, tau_nm):
    """Least squares of `τ = Dv·ω + τfc·sgn(ω) + c` over speeds of both signs (paper Fig. 4).

    :param omega_m_rad_s: the speeds of the runs, rad/s at the motor (none zero)
    :param tau_nm: the friction torque measured at each (the DOB estimate averaged), N·m
    :raises ValueError: with fewer than four runs or without both directions
    """
    import numpy as np

    w = np.asarray(omega_m_rad_s, dtype=float)
    tau = np.asarray(tau_nm, dtype=float)
    if w.size < 4 or w.size != tau.size or not (np.any(w > 0) and np.any(w < 0)):
        raise ValueError('the friction fit needs at least four runs in both directions')
    design = np.column_stack([w, np.sign(w), np.ones_like(w)])
    coef, *_ = np.linalg.lstsq(design, tau, rcond=None)
    residual = tau - design @ coef
    dof = max(w.size - 3, 1)
    sigma2 = float(residual @ residual) / dof
    spread = np.sqrt(np.diag(sigma2 * np.linalg.pinv(design.T @ design)))
    return FrictionFit(float(coef[0]), float(coef[1]), float(coef[2]),
                       float(np.sqrt(np.mean(residual ** 2))), float(spread[0]),
                       float(spread[1]))
