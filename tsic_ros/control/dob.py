"""Disturbance observer on the motor side (paper eqs. 4–5, SPEC §3.8)."""

from tsic_ros.control.filters import LowPass


class DisturbanceObserver:
    """`τ̂dis = LPF_g(τm + g·Jm·ω̂m) − g·Jm·ω̂m`.

    :param jm_kgm2: nominal motor inertia Jm, kg·m²
    :param g_rad_s: observer cut-off g_dob, rad/s
    :param ts_s: control period, s
    """

    def __init__(self, jm_kgm2, g_rad_s, ts_s):
        self._gj = g_rad_s * jm_kgm2
        self._lpf = LowPass(g_rad_s, ts_s)

    def step(self, tau_m_applied_nm, omega_m_rad_s):
        """One update from the torque in force and the motor speed; returns τ̂dis in N·m."""
        q = self._gj * omega_m_rad_s
        return self._lpf.step(tau_m_applied_nm + q) - q

    def reset(self):
        self._lpf.reset()
