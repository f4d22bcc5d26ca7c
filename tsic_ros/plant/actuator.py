"""The virtual actuator: two inertias, gear with backlash, true friction, environment."""

import dataclasses
import math
import random

GRAVITY_M_S2 = 9.81
TWO_PI = 2.0 * math.pi


@dataclasses.dataclass
class GroundTruth:
    """What really happened in the last period; for tests and recordings, never control."""

    t_s: float
    theta_m_rad: float
    omega_m_rad_s: float
    theta_l_rad: float
    omega_l_rad_s: float
    tau_m_nm: float
    tau_s_nm: float
    tau_ext_nm: float
    tau_contact_nm: float
    engaged: bool


class Actuator:
    """SPEC §4: `Jm·θ̈m = τm − τs/n − τf,m − τdis`, `Jl·θ̈l = τs − τext − τf,l`.

    `τs = Ks·dz(θm/n − θl) + Ds·(θ̇m/n − θ̇l)` while the gear is engaged, 0 in the gap; it
    never pulls (a flank can only push). Each `step()` advances one control period in
    `params.substeps` semi-implicit Euler sub-steps with the motor torque held.

    :param params: :class:`~tsic_ros.plant.params.PlantParams`
    :param scenario: :class:`~tsic_ros.plant.params.Scenario`
    :param ts_s: control period, s
    """

    def __init__(self, params, scenario, ts_s):
        if not ts_s > 0.0:
            raise ValueError(f'ts_s must be > 0, got {ts_s!r}')
        self.params = params
        self.scenario = scenario
        self.ts_s = ts_s
        self._h = ts_s / params.substeps
        self._half_b = 0.5 * params.backlash_rad
        self._rng = random.Random(params.seed)
        self._counts_per_rad_m = params.counts_per_rev_m / TWO_PI
        self._counts_per_rad_l = params.counts_per_rev_l / TWO_PI
        self.reset()

    def reset(self):
        """Rest at the scenario's starting angle, gear centred in its backlash."""
        theta_l0 = self.scenario.theta_l0_rad
        self.t_s = 0.0
        self.theta_m_rad = theta_l0 * self.params.n
        self.omega_m_rad_s = 0.0
        self.theta_l_rad = theta_l0
        self.omega_l_rad_s = 0.0
        self.tau_m_nm = 0.0
        self.tau_s_nm = 0.0
        self.tau_ext_nm = 0.0
        self.tau_contact_nm = 0.0

    # -- sensors -----------------------------------------------------------------------

    def motor_counts(self):
        """Motor-encoder reading, counts (quantised, floor)."""
        return math.floor(self.theta_m_rad * self._counts_per_rad_m)

    def load_counts(self):
        """Load-encoder reading, counts (quantised, floor)."""
        return math.floor(self.theta_l_rad * self._counts_per_rad_l)

    def sensor_torque_nm(self):
        """Reference torque-sensor reading of τs, N·m, with noise and resolution."""
        p = self.params
        value = self.tau_s_nm
        if p.sensor_noise_nm > 0.0:
            value += self._rng.gauss(0.0, p.sensor_noise_nm)
        return round(value / p.sensor_resolution_nm) * p.sensor_resolution_nm

    def ground_truth(self):
        return GroundTruth(
            t_s=self.t_s, theta_m_rad=self.theta_m_rad, omega_m_rad_s=self.omega_m_rad_s,
            theta_l_rad=self.theta_l_rad, omega_l_rad_s=self.omega_l_rad_s,
            tau_m_nm=self.tau_m_nm, tau_s_nm=self.tau_s_nm, tau_ext_nm=self.tau_ext_nm,
            tau_contact_nm=self.tau_contact_nm,
            engaged=abs(self.theta_m_rad / self.params.n - self.theta_l_rad) > self._half_b)

    # -- dynamics ----------------------------------------------------------------------

    def step(self, tau_m_nm):
        """Advance one control period with the motor torque `tau_m_nm` (N·m) held."""
        p = self.params
        sc = self.scenario
        h = self._h
        n = p.n
        inv_n = 1.0 / n
        half_b = self._half_b
        ks, ds = p.ks_nm_rad, p.ds_nms_rad
        jm = p.jm_kgm2
        tc_m, dv_m, eps = p.tau_c_m_nm, p.dv_m_nms_rad, p.coulomb_smoothing_rad_s
        st_m, st_w = p.stribeck_m_nm, p.stribeck_speed_rad_s
        tc_l, dv_l = p.tau_c_l_nm, p.dv_l_nms_rad
        tau_motor = tau_m_nm - p.tau_dis_m_nm
        # Environment constants for this period: the weight hangs from its time on and
        # adds its inertia to the link; its reaction is part of the true τext.
        hung = sc.weight_mass_kg > 0.0 and self.t_s >= sc.weight_time_s
        j_weight = sc.weight_mass_kg * sc.weight_radius_m ** 2 if hung else 0.0
        jl = p.jl_kgm2 + j_weight
        mgl = 0.0
        if sc.gravity:
            mgl += sc.link_mass_kg * GRAVITY_M_S2 * sc.link_com_m
        if hung:
            mgl += sc.weight_mass_kg * GRAVITY_M_S2 * sc.weight_radius_m
        wall = sc.wall
        k_w, d_w, th_w = sc.wall_stiffness_nm_rad, sc.wall_damping_nms_rad, sc.wall_angle_rad
        hunt = sc.wall_model == 'hunt_crossley'
        expo = sc.wall_exponent
        user = sc.user_torque_nm

        th_m, w_m = self.theta_m_rad, self.omega_m_rad_s
        th_l, w_l = self.theta_l_rad, self.omega_l_rad_s
        tau_s = tau_c = tau_env = alpha_l = 0.0
        for _ in range(p.substeps):
            e = th_m * inv_n - th_l
            if e > half_b:
                tau_s = ks * (e - half_b) + ds * (w_m * inv_n - w_l)
                if tau_s < 0.0:
                    tau_s = 0.0
            elif e < -half_b:
                tau_s = ks * (e + half_b) + ds * (w_m * inv_n - w_l)
                if tau_s > 0.0:
                    tau_s = 0.0
            else:
                tau_s = 0.0
            f_m = tc_m * math.tanh(w_m / eps) + dv_m * w_m
            if st_m > 0.0:
                f_m += st_m * math.tanh(w_m / eps) * math.exp(-(w_m / st_w) ** 2)
            f_l = tc_l * math.tanh(w_l / eps) + dv_l * w_l
            tau_env = user + (mgl * math.cos(th_l) if mgl else 0.0)
            tau_c = 0.0
            if wall:
                pen = th_l - th_w
                if pen > 0.0:
                    if hunt:
                        pe = pen ** expo
                        tau_c = k_w * pe + d_w * pe * w_l
                    else:
                        tau_c = k_w * pen + d_w * w_l
                    if tau_c < 0.0:
                        tau_c = 0.0
                tau_env += tau_c
            alpha_m = (tau_motor - tau_s * inv_n - f_m) / jm
            alpha_l = (tau_s - tau_env - f_l) / jl
            w_m += alpha_m * h
            th_m += w_m * h
            w_l += alpha_l * h
            th_l += w_l * h
        self.theta_m_rad, self.omega_m_rad_s = th_m, w_m
        self.theta_l_rad, self.omega_l_rad_s = th_l, w_l
        self.tau_m_nm = tau_m_nm
        self.tau_s_nm = tau_s
        self.tau_contact_nm = tau_c
        self.tau_ext_nm = tau_env + j_weight * alpha_l
        self.t_s += self.ts_s
