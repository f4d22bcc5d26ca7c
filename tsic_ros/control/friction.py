"""The controller's friction model, motor side (paper eq. 7, SPEC §3.2)."""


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
