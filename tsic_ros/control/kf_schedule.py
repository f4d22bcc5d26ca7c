"""External-force feedback gain schedule (paper eq. 13, SPEC §3.5)."""

import math

# exp() overflows near 709.8; far below that the sigmoid term is already < 1e-300.
_EXP_LIMIT = 700.0


class KfSchedule:
    """`Kf = 2·Jc_max / (1 + exp(a·|τ|)) + Jc_min`, in kg·m² (Kf is the virtual inertia).

    No contact (τ = 0) gives Jc_max + Jc_min: stiff. A large |τ| gives Jc_min: soft.

    :param jc_max_kgm2: Jc_max, kg·m²
    :param jc_min_kgm2: Jc_min, kg·m²
    :param a_per_nm: gradient a, 1/(N·m)
    """

    def __init__(self, jc_max_kgm2, jc_min_kgm2, a_per_nm):
        self._two_jc_max = 2.0 * jc_max_kgm2
        self._jc_min = jc_min_kgm2
        self._a = a_per_nm

    def gain(self, tau_nm):
        """Kf in kg·m² for the torque `tau_nm` (its sign does not matter)."""
        x = self._a * abs(tau_nm)
        if x > _EXP_LIMIT:
            return self._jc_min
        return self._two_jc_max / (1.0 + math.exp(x)) + self._jc_min


class FixedKf:
    """Kf held at one value: the fixed-Jc cases of the paper's Table III."""

    def __init__(self, jc_kgm2):
        self._jc = jc_kgm2

    def gain(self, tau_nm):
        return self._jc
