"""The virtual actuator (SPEC §4): energy, backlash, environment, sensors, stepping."""

import math
import random
import statistics

import pytest

from tsic_ros.exceptions import ConfigError
from tsic_ros.plant import Actuator, PlantParams, Scenario
from tsic_ros.plant.actuator import GRAVITY_M_S2

TS = 100e-6
NO_FRICTION = dict(tau_c_m_nm=0.0, dv_m_nms_rad=0.0, stribeck_m_nm=0.0, tau_c_l_nm=0.0,
                   dv_l_nms_rad=0.0)


def actuator(scenario=None, **params):
    return Actuator(PlantParams(**params), scenario or Scenario(), TS)


def windup(a, e_rad):
    """Put the motor `e_rad` (at the load) ahead of the link, both at rest."""
    a.theta_m_rad = a.params.n * (a.theta_l_rad + e_rad)


def energy(a):
    """Kinetic energy of both inertias + spring energy ½·Ks·dz(e)² of the gear."""
    p = a.params
    e = a.theta_m_rad / p.n - a.theta_l_rad
    half_b = p.backlash_rad / 2
    dz = e - math.copysign(half_b, e) if abs(e) > half_b else 0.0
    return (0.5 * p.jm_kgm2 * a.omega_m_rad_s ** 2 + 0.5 * p.jl_kgm2 * a.omega_l_rad_s ** 2
            + 0.5 * p.ks_nm_rad * dz ** 2)


@pytest.mark.parametrize('backlash_arcmin', [0.0, 20.0])
def test_free_two_inertia_system_conserves_energy_and_momentum(backlash_arcmin):
    a = actuator(ds_nms_rad=0.0, backlash_arcmin=backlash_arcmin, **NO_FRICTION)
    windup(a, 0.01)
    e0 = energy(a)
    p = a.params
    drift = 0.0
    for _ in range(10000):  # 1 s, about 100 periods of the gear resonance
        a.step(0.0)
        drift = max(drift, abs(energy(a) / e0 - 1))
        momentum = p.n * p.jm_kgm2 * a.omega_m_rad_s + p.jl_kgm2 * a.omega_l_rad_s
        assert abs(momentum) < 1e-12
    assert drift < 0.01  # semi-implicit Euler: bounded, O(ω·h)


def test_resonance_frequency_of_the_stiff_gear():
    # ω² = Ks·(1/Jl + 1/(n²·Jm)) for the backlash-free two-inertia system
    a = actuator(ds_nms_rad=0.0, backlash_arcmin=0.0, **NO_FRICTION)
    p = a.params
    windup(a, 1e-3)
    crossings, prev = [], 1e-3
    for k in range(5000):
        a.step(0.0)
        e = a.theta_m_rad / p.n - a.theta_l_rad
        if prev > 0.0 >= e:
            crossings.append(k)
        prev = e
    period_s = (crossings[-1] - crossings[0]) / (len(crossings) - 1) * TS
    omega = math.sqrt(p.ks_nm_rad * (1 / p.jl_kgm2 + 1 / (p.n ** 2 * p.jm_kgm2)))
    assert 2 * math.pi / period_s == pytest.approx(omega, rel=0.01)


def test_inside_backlash_no_torque_and_the_link_stays():
    a = actuator(**NO_FRICTION)
    half_b_motor = a.params.n * a.params.backlash_rad / 2
    # bang-bang: +τ for 50 ms, −τ for 50 ms moves the motor τ/Jm·T² = 0.075 rad < b/2·n
    tau, steps = 1e-4, 500
    for k in range(2 * steps):
        a.step(tau if k < steps else -tau)
        assert a.tau_s_nm == 0.0 and not a.ground_truth().engaged
        assert a.theta_l_rad == 0.0 and a.omega_l_rad_s == 0.0
    travel = tau / a.params.jm_kgm2 * (steps * TS) ** 2
    assert a.theta_m_rad == pytest.approx(travel, rel=0.01)
    assert travel < half_b_motor


@pytest.mark.parametrize('tau_load', [1.0, -0.4])
def test_engaged_static_torque_is_ks_times_dead_zone(tau_load):
    # Motor torque τ/n against a user torque τ on the link: zero net torque, so the gear
    # rattles, its damping settles it, and it rests at τs = Ks·(e ∓ b/2) = τ.
    a = actuator(Scenario(user_torque_nm=tau_load), **NO_FRICTION)
    p = a.params
    for _ in range(10000):
        a.step(tau_load / p.n)
    e = a.theta_m_rad / p.n - a.theta_l_rad
    half_b = p.backlash_rad / 2
    assert abs(e) > half_b and a.ground_truth().engaged
    assert a.tau_s_nm == pytest.approx(p.ks_nm_rad * (e - math.copysign(half_b, e)), rel=1e-6)
    assert a.tau_s_nm == pytest.approx(tau_load, rel=1e-6)
    assert abs(e) == pytest.approx(half_b + abs(tau_load) / p.ks_nm_rad, rel=1e-6)


@pytest.mark.parametrize('sign', [1.0, -1.0])
def test_gear_flank_pushes_but_never_pulls(sign):
    # engaged 1 mrad past the flank (Ks·x = 3 N·m) but separating at 5 rad/s, Ds = 1:
    # Ks·x + Ds·ẋ < 0 would pull the flanks together; it is clipped to 0 instead
    a = actuator(ds_nms_rad=1.0, **NO_FRICTION)
    windup(a, sign * (a.params.backlash_rad / 2 + 1e-3))
    a.omega_l_rad_s = sign * 5.0
    a.step(0.0)
    assert a.ground_truth().engaged and a.tau_s_nm == 0.0
    assert (a.omega_m_rad_s, a.omega_l_rad_s) == (0.0, sign * 5.0)


@pytest.mark.parametrize('theta', [0.0, 0.7, math.pi / 2, 2.5, -1.0])
def test_gravity_torque_is_mgl_cos_theta(theta):
    sc = Scenario(gravity=True, link_mass_kg=0.8, link_com_m=0.15, theta_l0_rad=theta)
    a = actuator(sc)
    a.step(0.0)  # from rest: the link moves < 1e-6 rad in one period
    assert a.tau_ext_nm == pytest.approx(0.8 * GRAVITY_M_S2 * 0.15 * math.cos(theta),
                                         abs=1e-6)
    assert a.tau_contact_nm == 0.0


def test_wall_pushes_but_never_pulls():
    sc = Scenario(wall=True, wall_angle_rad=0.5, wall_stiffness_nm_rad=20000.0,
                  wall_damping_nms_rad=5.0, theta_l0_rad=0.499)
    a = actuator(sc, **NO_FRICTION)
    a.step(0.0)
    assert a.tau_contact_nm == 0.0  # before the wall
    # inside the wall and leaving fast: Kelvin–Voigt k·x + d·ẋ = 20 − 25 < 0 → 0, not a pull
    a.theta_l_rad, a.omega_l_rad_s = 0.5 + 1e-3, -5.0
    a.theta_m_rad, a.omega_m_rad_s = a.params.n * a.theta_l_rad, a.params.n * -5.0
    a.step(0.0)
    assert a.tau_contact_nm == 0.0
    assert a.omega_l_rad_s == pytest.approx(-5.0, abs=1e-9)  # nothing pulled it back
    # a free link thrown at the wall bounces off it; contact torque is never negative
    a.reset()
    a.theta_l_rad, a.omega_l_rad_s = 0.499, 2.0
    a.theta_m_rad, a.omega_m_rad_s = a.params.n * 0.499, a.params.n * 2.0
    contact = []
    for _ in range(2000):
        a.step(0.0)
        contact.append(a.tau_contact_nm)
        assert a.tau_ext_nm == a.tau_contact_nm
    assert min(contact) >= 0.0 and max(contact) > 1.0
    assert a.omega_l_rad_s < 0.0  # rebounded


def test_hunt_crossley_wall_is_unilateral_too():
    sc = Scenario(wall=True, wall_model='hunt_crossley', wall_angle_rad=0.0,
                  wall_stiffness_nm_rad=1e5, wall_exponent=1.5, wall_damping_nms_rad=1e4)
    a = actuator(sc, **NO_FRICTION)
    a.theta_l_rad, a.theta_m_rad = 1e-4, a.params.n * 1e-4
    a.step(0.0)
    assert a.tau_contact_nm == pytest.approx(1e5 * a.theta_l_rad ** 1.5, rel=1e-3)
    # 1 cm deep and leaving at 20 rad/s: k·x^1.5·(1 + d/k·ẋ) < 0 is clipped to 0, and the
    # link (still inside the wall after the period) keeps its speed
    a.theta_l_rad, a.omega_l_rad_s = 1e-2, -20.0
    a.theta_m_rad, a.omega_m_rad_s = a.params.n * 1e-2, a.params.n * -20.0
    a.step(0.0)
    assert a.theta_l_rad > 0.0 and a.tau_contact_nm == 0.0
    assert a.omega_l_rad_s == pytest.approx(-20.0, abs=1e-9)


def test_encoder_quantisation_is_floor():
    a = actuator(counts_per_rev_m=4096, counts_per_rev_l=1024)
    step_m, step_l = 2 * math.pi / 4096, 2 * math.pi / 1024
    for counts in (0, 1, 17, -1, -300, 4096 * 3):
        a.theta_m_rad = (counts + 0.5) * step_m
        a.theta_l_rad = (counts + 0.999) * step_l
        assert (a.motor_counts(), a.load_counts()) == (counts, counts)
    a.theta_m_rad = a.theta_l_rad = -1e-9  # just below zero is count −1 (floor, not trunc)
    assert (a.motor_counts(), a.load_counts()) == (-1, -1)
    a.theta_m_rad = 2 * math.pi + 0.25 * step_m  # one revolution = cpr counts
    assert a.motor_counts() == 4096


def test_torque_sensor_resolution_and_noise():
    a = actuator(sensor_noise_nm=0.0, sensor_resolution_nm=0.01)
    for tau_s, reading in ((0.12345, 0.12), (0.126, 0.13), (-0.444, -0.44), (0.0, 0.0)):
        a.tau_s_nm = tau_s
        assert a.sensor_torque_nm() == pytest.approx(reading, abs=1e-12)
    noisy = actuator(sensor_noise_nm=0.003, sensor_resolution_nm=0.0001, seed=7)
    noisy.tau_s_nm = 0.5
    samples = [noisy.sensor_torque_nm() for _ in range(4000)]
    assert statistics.fmean(samples) == pytest.approx(0.5, abs=3e-4)
    assert statistics.pstdev(samples) == pytest.approx(0.003, rel=0.1)
    again = actuator(sensor_noise_nm=0.003, sensor_resolution_nm=0.0001, seed=7)
    again.tau_s_nm = 0.5
    assert [again.sensor_torque_nm() for _ in range(4000)] == samples  # deterministic


def run_substeps(substeps, periods=1000, stepping='substeps'):
    """Default (true) friction and backlash, gravity, a biased sinusoidal motor torque."""
    a = actuator(Scenario(gravity=True), substeps=substeps, stepping=stepping)
    out = []
    for k in range(periods):
        a.step(0.005 + 0.03 * math.sin(2 * math.pi * 5 * k * TS))
        out.append((a.theta_m_rad, a.theta_l_rad))
    return out


def max_rel_diff(run, ref):
    scale_m, scale_l = abs(ref[-1][0]), abs(ref[-1][1])
    return max(max(abs(m - mr) / scale_m, abs(l - lr) / scale_l)
               for (m, l), (mr, lr) in zip(run, ref))


def test_substeps_converge():
    runs = {sub: run_substeps(sub) for sub in (10, 40, 160)}
    assert max_rel_diff(runs[10], runs[40]) < 2e-4  # 10 vs 40 sub-steps: within 0.02 %
    # and the error against a fine reference shrinks as the sub-steps increase (1st order)
    assert max_rel_diff(runs[40], runs[160]) < 0.5 * max_rel_diff(runs[10], runs[160])


def test_adaptive_stepping_is_as_accurate_as_ten_substeps():
    fine = run_substeps(160)
    # 10 sub-steps are 1.1e-4 off the fine run here (the exact periods: 1.2e-4, most of
    # it from the first periods, at rest in the motor's stiff Coulomb smoothing)
    assert max_rel_diff(run_substeps(10, stepping='adaptive'), fine) < 2e-4


def state(a):
    return (a.theta_m_rad, a.omega_m_rad_s, a.theta_l_rad, a.omega_l_rad_s)


@pytest.mark.parametrize('case', ['gap', 'engaged', 'engages', 'leaves', 'separates'])
def test_an_exact_period_equals_four_exact_quarter_periods(case):
    # Without friction or gravity the torques are constant: a period is exact whatever
    # happens in it, so one step of Ts and four of Ts/4 agree, also where the gear
    # engages or leaves a flank within the period (the change is located in it).
    half_b = PlantParams().backlash_rad / 2
    e0, de0, ds = {'gap': (0.0, 0.5, 1.0), 'engaged': (half_b + 1e-3, 0.0, 1.0),
                   'engages': (half_b - 2e-5, 0.5, 1.0), 'leaves': (half_b + 2e-5, -0.5, 0.0),
                   'separates': (half_b + 1.8e-4, -0.5, 1.0)}[case]
    runs = []
    for ts_s, periods in ((TS, 1), (TS / 4, 4)):
        a = Actuator(PlantParams(ds_nms_rad=ds, **NO_FRICTION), Scenario(user_torque_nm=0.2),
                     ts_s)
        a.omega_l_rad_s = 0.3
        a.theta_m_rad = a.params.n * (a.theta_l_rad + e0)
        a.omega_m_rad_s = a.params.n * (a.omega_l_rad_s + de0)
        for _ in range(periods):
            a.step(0.002)
        assert a.substepped == 0
        runs.append(a)
    (whole, quarters) = runs
    assert state(whole) == pytest.approx(state(quarters), rel=1e-9, abs=1e-14)
    assert whole.tau_s_nm == pytest.approx(quarters.tau_s_nm, rel=1e-6, abs=1e-9)
    # at the end: past the flank? pushed by it? ('separates': past it, the flanks parting
    # faster than the spring pushes, Ks·x + Ds·ẋ < 0)
    past, pushing = {'gap': (False, False), 'engaged': (True, True), 'engages': (True, True),
                     'leaves': (False, False), 'separates': (True, False)}[case]
    assert whole.ground_truth().engaged == past
    assert (whole.tau_s_nm > 0.0) == pushing


def test_exact_free_step_is_the_parabola_of_constant_torque():
    a = actuator(backlash_arcmin=600.0, **NO_FRICTION)
    w0, tau = 2.0, 1e-4
    a.omega_m_rad_s = w0
    for _ in range(50):  # the motor crosses part of its (wide) gap; the link stays
        a.step(tau)
    assert a.substepped == 0
    t = 50 * TS
    assert a.theta_m_rad == pytest.approx(w0 * t + 0.5 * tau / a.params.jm_kgm2 * t * t,
                                          rel=1e-12)
    assert a.omega_m_rad_s == pytest.approx(w0 + tau / a.params.jm_kgm2 * t, rel=1e-12)
    assert (a.theta_l_rad, a.omega_l_rad_s, a.tau_s_nm) == (0.0, 0.0, 0.0)


def test_engagement_within_a_period_matches_fine_substeps():
    # the motor runs into the flank 40 µs into the period, at 0.5 rad/s (at the load)
    half_b = PlantParams().backlash_rad / 2
    runs = []
    for params in (dict(), dict(stepping='substeps', substeps=2000)):
        a = actuator(**params, **NO_FRICTION)
        a.theta_m_rad = a.params.n * (half_b - 2e-5)
        a.omega_m_rad_s = a.params.n * 0.5
        a.step(0.0)
        runs.append(a)
    exact, fine = runs
    assert (exact.substepped, fine.substepped) == (0, 1)
    assert exact.ground_truth().engaged and exact.tau_s_nm > 0.0
    assert state(exact) == pytest.approx(state(fine), rel=1e-4, abs=1e-9)
    assert exact.tau_s_nm == pytest.approx(fine.tau_s_nm, rel=1e-3)


def test_stiff_coulomb_smoothing_at_rest_stays_close_to_fine_substeps():
    # The motor alone in a wide gap, pushed about zero speed by a noisy torque: its
    # smoothed Coulomb friction (slope·Ts/Jm ≈ 0.9 at rest) is held at a mean of its
    # ends solved for per period. Stable, and within a few times the error of 10 sub-steps.
    rng = random.Random(3)
    torques = [rng.gauss(0.0, 0.0015) for _ in range(3000)]

    def run(**params):
        a = actuator(backlash_arcmin=2000.0, **params)
        out = []
        for tau in torques:
            a.step(tau)
            out.append(a.omega_m_rad_s)
        return out

    fine = run(stepping='substeps', substeps=640)
    top = max(abs(w) for w in fine)

    def error(run_):
        return max(abs(w - f) for w, f in zip(run_, fine)) / top

    assert 0.1 < top < 1.0  # in and about the smoothing (0.05 rad/s)
    assert error(run()) < 5 * error(run(stepping='substeps')) < 0.1


def test_a_long_period_is_stepped_in_exact_parts_of_at_most_200_us():
    # 1 ms = five parts, each as a 200 µs period would be: true friction, gravity, backlash
    runs = []
    for ts_s, periods in ((1e-3, 5), (2e-4, 25)):
        a = Actuator(PlantParams(), Scenario(gravity=True, theta_l0_rad=0.3), ts_s)
        for _ in range(periods):
            a.step(0.004)
        runs.append(state(a))
    assert runs[0] == pytest.approx(runs[1], rel=1e-12, abs=1e-15)


def test_a_new_scenario_applies_from_the_next_period():
    a = actuator()
    a.step(0.0)
    a.scenario = Scenario(user_torque_nm=0.3)
    a.step(0.0)
    assert a.tau_ext_nm == pytest.approx(0.3)


def test_bad_construction():
    with pytest.raises(ConfigError, match='substeps'):
        PlantParams(substeps=5)
    with pytest.raises(ConfigError, match='stepping'):
        PlantParams(stepping='rk4')
    with pytest.raises(ValueError):
        Actuator(PlantParams(), Scenario(), 0.0)
    with pytest.raises(ConfigError, match=r'plant\.ks_nm_rad'):
        PlantParams.from_mapping({'ks_nm_rad': -1.0})
