"""Multi-encoder disturbance observer (paper eqs. 6–8, SPEC §3.3)."""

import numpy as np
import pytest

from tsic_ros.sim.simulate import simulate
from tsic_ros.control.medob import MultiEncoderObserver
from tsic_ros.control.params import ControllerParams
from tsic_ros.control.trajectory import Trajectory
from tsic_ros.plant import PlantParams, Scenario

TS, N, JM, JL, G = 100e-6, 75.8, 3.33e-6, 1.03e-2, 300.0


@pytest.mark.parametrize('alpha_l, tau_f, tau_ext', [(0.0, 0.0, 0.8), (4.0, 0.0011, -0.3),
                                                     (-2.0, -0.002, 1.5)])
def test_converges_to_eq6_under_constant_acceleration(alpha_l, tau_f, tau_ext):
    # Rigid gear, true speeds: n·τm = (Jl + n²·Jm)·α_l + n·τf + τext (eqs. 1–2, 6), so
    # the observer must return τext once the filter has settled (~30 time constants).
    m = MultiEncoderObserver(N, JM, JL, G, TS)
    tau_m = ((JL + N * N * JM) * alpha_l + N * tau_f + tau_ext) / N
    for k in range(1000):
        omega_l = alpha_l * k * TS
        est = m.step(tau_m, tau_f, N * omega_l, omega_l)
    assert est == pytest.approx(tau_ext, rel=1e-9, abs=1e-12)


def test_step_response_is_first_order_lag():
    m = MultiEncoderObserver(N, JM, JL, G, TS)
    for j in range(1, 200):
        est = m.step(1.0 / N, 0.0, 0.0, 0.0)  # a held link: all of n·τm is external
        assert est == pytest.approx(1 - (1 + G * TS) ** -j, rel=1e-12)
    m.reset()
    assert m.step(0.0, 0.0, 0.0, 0.0) == 0.0


def hold_still(plant, user_torque_nm):
    """Position control only (Kf fixed and huge, so θc ≈ 0) holding θl = 0 for 1 s."""
    ctrl = ControllerParams(kf_mode='fixed', jc_fixed_kgm2=1e6)
    rec = simulate(ctrl, plant, Scenario(user_torque_nm=user_torque_nm),
                   Trajectory([0.0], [0.0]), 1.0)
    late = rec['t_s'] >= 0.6
    return {k: v[late] for k, v in rec.items()}


@pytest.mark.parametrize('user_torque_nm', [1.0, -0.3])
def test_recovers_constant_external_torque_on_plant_within_2_percent(user_torque_nm):
    # What is fair: the MEDOB cannot tell an external torque from any other unmodelled
    # load on the link, and its friction model is 0 inside the dead zone by design. A held
    # joint's Coulomb friction is static, anywhere in [−τc, τc] (the plant's smoothed
    # Coulomb + the position loop's integral-like DOB even make the motor hunt about a
    # stick–slip limit cycle), so at rest it is indistinguishable from τext and not the
    # observer's error. We therefore turn the plant's Coulomb/Stribeck (motor) and load
    # friction off for the 2 % claim; viscous motor friction (zero at rest) stays, and so
    # do backlash, gear compliance and encoder quantisation. The next test bounds the
    # error with the default (true) friction by the static-friction band.
    plant = PlantParams(tau_c_m_nm=0.0, stribeck_m_nm=0.0, tau_c_l_nm=0.0, dv_l_nms_rad=0.0)
    rec = hold_still(plant, user_torque_nm)
    assert np.ptp(rec['theta_l_rad']) < 1e-3  # the link is held (nearly) still
    assert rec['tau_ext_true_nm'] == pytest.approx(user_torque_nm)
    assert rec['tau_ext_hat_nm'].mean() == pytest.approx(user_torque_nm, rel=0.02)


def test_static_friction_bounds_the_error_with_true_friction():
    plant = PlantParams()
    band = plant.n * (plant.tau_c_m_nm + plant.stribeck_m_nm) + plant.tau_c_l_nm
    rec = hold_still(plant, 1.0)
    assert abs(rec['tau_ext_hat_nm'].mean() - 1.0) < band
