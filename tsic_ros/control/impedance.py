"""Position-based impedance with Kf as the virtual inertia (eqs. 9–10, SPEC §3.6)."""


class Impedance:
    """`θ̈c = τ/Kf − 2ζτ·ωτ·θ̇c − ωτ²·θc`, integrated by semi-implicit Euler.

    So Jc = Kf, Dc = 2ζτωτ·Kf, Kc = ωτ²·Kf: the homogeneous part does not depend on Kf,
    any Kf schedule keeps it stable, and the static deflection is τ/Kc.

    :param omega_tau_rad_s: natural frequency ωτ of the correction, rad/s
    :param zeta_tau: damping ratio ζτ
    :param ts_s: control period, s
    """

    def __init__(self, omega_tau_rad_s, zeta_tau, ts_s):
        self._c1 = 2.0 * zeta_tau * omega_tau_rad_s
        self._c0 = omega_tau_rad_s * omega_tau_rad_s
        self._ts = ts_s
        self.acc = 0.0
        self.vel = 0.0
        self.pos = 0.0

    def step(self, tau_nm, kf_kgm2):
        """Advance one period; returns (θ̈c rad/s², θ̇c rad/s, θc rad)."""
        acc = tau_nm / kf_kgm2 - self._c1 * self.vel - self._c0 * self.pos
        self.vel = vel = self.vel + acc * self._ts
        self.pos = pos = self.pos + vel * self._ts
        self.acc = acc
        return acc, vel, pos

    def reset(self):
        self.acc = self.vel = self.pos = 0.0
