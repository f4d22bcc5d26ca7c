"""Angular-transmission-error (backlash) estimator (paper eqs. 14–15, SPEC §3.4)."""

from tsic_ros.control.filters import PseudoDerivative


class AteEstimator:
    """`τ̂bl = Jl·d²e/dt²`, `e = θm/n − θl`, by two cascaded pseudo-derivatives.

    At contact the link stops while the motor runs on through the gear's backlash and
    compliance, so ë (and τ̂bl) rises before the MEDOB's filtered estimate does.

    :param n: reduction ratio
    :param jl_kgm2: load inertia Jl, kg·m²
    :param g_rad_s: pseudo-derivative cut-off g_pd, rad/s
    :param ts_s: control period, s
    """

    def __init__(self, n, jl_kgm2, g_rad_s, ts_s):
        self._inv_n = 1.0 / n
        self._jl = jl_kgm2
        self._d1 = PseudoDerivative(g_rad_s, ts_s)
        self._d2 = PseudoDerivative(g_rad_s, ts_s)
        self.error_rad = 0.0

    def step(self, theta_m_rad, theta_l_rad):
        """One update from both encoder angles; returns τ̂bl in N·m at the load."""
        self.error_rad = e = theta_m_rad * self._inv_n - theta_l_rad
        return self._jl * self._d2.step(self._d1.step(e))

    def reset(self, theta_m_rad=None, theta_l_rad=None):
        e0 = None
        if theta_m_rad is not None and theta_l_rad is not None:
            e0 = theta_m_rad * self._inv_n - theta_l_rad
        self.error_rad = e0 or 0.0
        self._d1.reset(e0)
        self._d2.reset(None if e0 is None else 0.0)
