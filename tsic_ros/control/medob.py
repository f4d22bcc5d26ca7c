"""Multi-encoder disturbance observer: the load-side external torque (eq. 8, SPEC §3.3)."""

from tsic_ros.control.filters import LowPass


class MultiEncoderObserver:
    """`τ̂ext = LPF_g(n·τm − n·τf + p) − p`, with `p = g·(Jl·ω̂l + n·Jm·ω̂m)`.

    τ̂ext is in N·m at the load, positive when the environment pushes against positive
    link motion.

    :param n: reduction ratio
    :param jm_kgm2: motor inertia Jm, kg·m²
    :param jl_kgm2: load inertia Jl, kg·m²
    :param g_rad_s: observer cut-off g_medob, rad/s
    :param ts_s: control period, s
    """

    def __init__(self, n, jm_kgm2, jl_kgm2, g_rad_s, ts_s):
        self._n = n
        self._gjl = g_rad_s * jl_kgm2
        self._gnjm = g_rad_s * n * jm_kgm2
        self._lpf = LowPass(g_rad_s, ts_s)

    def step(self, tau_m_applied_nm, tau_f_model_nm, omega_m_rad_s, omega_l_rad_s):
        """One update; friction is the model's value at the motor; returns τ̂ext in N·m."""
        p = self._gjl * omega_l_rad_s + self._gnjm * omega_m_rad_s
        return self._lpf.step(self._n * (tau_m_applied_nm - tau_f_model_nm) + p) - p

    def reset(self):
        self._lpf.reset()
