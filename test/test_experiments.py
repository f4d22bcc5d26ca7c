"""The paper's trends (SPEC §8) on the virtual actuator, at the defaults and off them."""

import dataclasses
import math

import numpy as np
import pytest

from tsic_ros.constants import GRAVITY_M_S2
from tsic_ros.control.feedback import FEEDBACKS
from tsic_ros.control.kf_schedule import KfSchedule
from tsic_ros.exceptions import ConfigError
from tsic_ros.sim.experiments import Setup, contact, friction, rest, table3


def setup_with(**sections):
    return Setup.from_config({name: dict(values) for name, values in sections.items()})


def check_table3(summary):
    rmse = [row['rmse_rad'] for row in summary['cases']]
    # RMSE falls through the six cases (the two stiffest cases may tie).
    for softer, stiffer in zip(rmse, rmse[1:]):
        assert stiffer <= softer * 1.02
    assert rmse[0] > 20 * rmse[4]
    cases = {row['case']: row for row in summary['cases']}
    assert cases[5]['response'] == cases[6]['response'] == 'do not move'
    assert cases[4]['response'] == 'flexible motion'
    proposed = summary['proposed']
    assert proposed['stable']
    assert proposed['rmse_rad'] <= 2.0 * cases[5]['rmse_rad']
    assert proposed['deflection_rad'] >= 0.5 * cases[4]['deflection_rad']


def check_contact(summary):
    assert summary['reduction_pct'] >= 5.0
    assert summary['with']['peak_sensor_Nm'] < summary['without']['peak_sensor_Nm']
    # "Little change to the angle response": well under a degree RMS.
    assert summary['angle_rms_diff_rad'] < 0.03


def test_sections_are_the_nodes_and_the_loop_rate_sets_ts():
    assert setup_with().control.ts_s == 100e-6
    setup = setup_with(control={'kp': 120.0}, loop={'rate_hz': 1000.0, 'mode': 'free_run'},
                       drive={'tau_m_max_nm': 0.5}, can={'channel': 'x'})
    assert setup.control.kp == 120.0 and setup.control.ts_s == pytest.approx(1e-3)
    with pytest.raises(ConfigError, match="'controller'"):
        setup_with(controller={'kp': 120.0})


def test_table3_trends_at_defaults():
    summary, _ = table3(setup_with())
    check_table3(summary)
    assert summary['Jn'] == pytest.approx(1.03e-2 + 3.33e-6 * 75.8 ** 2)


def test_table3_trends_at_the_nodes_rate():
    check_table3(table3(setup_with(loop={'rate_hz': 1000.0}))[0])


@pytest.mark.parametrize('plant', [{'ks_nm_rad': 1500.0}, {'backlash_arcmin': 40.0}])
def test_table3_trends_off_defaults(plant):
    check_table3(table3(setup_with(plant=plant))[0])


@pytest.mark.parametrize('plant, scenario', [
    ({}, {}),
    ({'ks_nm_rad': 1500.0}, {}),
    ({'ks_nm_rad': 6000.0}, {}),
    ({'backlash_arcmin': 10.0}, {}),
    ({'backlash_arcmin': 40.0}, {}),
    ({}, {'wall_stiffness_nm_rad': 5000.0}),
    ({}, {'wall_stiffness_nm_rad': 80000.0}),
    ({}, {'wall_model': 'hunt_crossley', 'wall_stiffness_nm_rad': 400000.0}),
])
def test_contact_force_reduction(plant, scenario):
    check_contact(contact(setup_with(plant=plant, scenario=scenario))[0])


@pytest.mark.parametrize('plant', [{}, {'tau_c_m_nm': 0.002, 'dv_m_nms_rad': 0.00004},
                                   {'tau_c_l_nm': 0.0, 'stribeck_m_nm': 0.0}])
def test_friction_identification_recovers_plant(plant):
    summary, _ = friction(setup_with(plant=plant, experiment={'friction_points': 5}))
    for key in ('Dv', 'tau_fc'):
        assert summary['identified'][key] == pytest.approx(summary['true'][key], rel=0.10)
    assert len(summary['points']) == 10


# -- at rest (issue 9): the default law rests still, without and with gravity ---------

REST_P2P_RAD = 0.05e-3
REST_STATIC_RAD = 0.3e-3


def rest_of(setup, ctrl, gravity, goal):
    from tsic_ros.sim.experiments import rest_job, rest_metrics
    from tsic_ros.sim.simulate import simulate

    ex = dataclasses.replace(setup.experiment, rest_goal_rad=goal)
    setup = dataclasses.replace(setup, experiment=ex)
    return rest_metrics(setup, simulate(*rest_job(setup, ctrl, gravity=gravity)))


@pytest.mark.parametrize('rate_hz', [10000.0, 1000.0])
@pytest.mark.parametrize('kf, ate', [('schedule', True), ('schedule', False),
                                     ('fixed', True), ('fixed', False)])
def test_default_law_rests_without_hunting(rate_hz, kf, ate):
    setup = setup_with(loop={'rate_hz': rate_hz})
    c = setup.control
    ctrl = c.replace(kf_mode=kf, jc_fixed_kgm2=c.jc_max_kgm2, ate_compensation=ate,
                     ate_in_impedance=ate)
    for gravity, goal in ((False, 1.0), (True, 1.0), (False, -0.4)):
        m = rest_of(setup, ctrl, gravity, goal)
        where = f'gravity={gravity} goal={goal}: {m}'
        assert m['load_p2p_rad'] <= REST_P2P_RAD, where
        assert m['motor_p2p_rad'] <= REST_P2P_RAD, where
        assert m['static_error_rad'] <= REST_STATIC_RAD, where
        assert m['period_s'] is None, where


def test_rest_experiment_tells_the_paper_law_hunts():
    summary, _ = rest(setup_with(loop={'rate_hz': 1000.0}))
    assert summary['default'] == 'dual_hold'
    assert set(summary['laws']) == set(FEEDBACKS)
    paper = summary['laws']['paper']
    # The limit cycle the issue measured: load ±1.5 mrad, about half a second.
    assert paper['load_p2p_rad'] > 1e-3 and 0.3 < paper['period_s'] < 1.0
    held = summary['laws']['dual_hold']
    assert held['motor_p2p_rad'] <= REST_P2P_RAD
    assert held['gravity']['motor_p2p_rad'] <= REST_P2P_RAD


def gravity_hold_error(setup, **model):
    """Largest and final |θcmd − θl| holding 1 rad against the link's weight, rad."""
    from tsic_ros.sim.experiments import rest_job
    from tsic_ros.sim.simulate import simulate

    ctrl, plant, scenario, traj, duration, decimate = rest_job(setup, setup.control,
                                                               gravity=True)
    run = simulate(ctrl.replace(**model), plant, scenario, traj, duration, decimate)
    held = run['t_s'] >= setup.experiment.rest_move_s + 1.0
    err = np.abs(run['theta_cmd_rad'] - run['theta_l_rad'])[held]
    return float(np.max(err)), float(err[-1])


@pytest.mark.parametrize('rate_hz', [10000.0, 1000.0])
def test_gravity_model_holds_and_a_wrong_mass_yields_by_its_residual(rate_hz):
    setup = setup_with(loop={'rate_hz': rate_hz})
    c, sc = setup.control, setup.scenario
    assert gravity_hold_error(setup)[0] <= 0.5e-3
    # Without the model the schedule takes the weight for contact and the link sinks.
    assert gravity_hold_error(setup, gravity_model=False)[0] > 5e-3
    # 20 % off: what is left is the impedance's static yield to the residual, τ/(ωτ²·Kf).
    residual = 0.2 * sc.link_mass_kg * GRAVITY_M_S2 * sc.link_com_m * math.cos(1.0)
    kf = KfSchedule(c.jc_max_kgm2, c.jc_min_kgm2, c.a_per_nm).gain(residual)
    expected = residual / (c.omega_tau_rad_s ** 2 * kf)
    for mass in (0.8, 1.2):
        final = gravity_hold_error(setup, link_mass_kg=mass * sc.link_mass_kg)[1]
        assert final <= 1.5 * expected + 0.02e-3


def test_gravity_model_still_yields_to_an_unmodelled_weight():
    """Fig. 8 with the link's weight modelled: the hung weight is contact, and Kf yields."""
    from tsic_ros.sim.experiments import weight_job, weight_response
    from tsic_ros.sim.simulate import simulate

    plain = setup_with()
    heavy = setup_with(scenario={'gravity': True}, control={'gravity_model': True})
    (plain_deflection, _, _), (deflection, stable, response) = (
        weight_response(s, simulate(*weight_job(s, s.control))) for s in (plain, heavy))
    assert stable and response == 'flexible motion'
    assert deflection >= 0.5 * plain_deflection
    # Without the model the link sinks under its own weight before the weight is hung.
    unmodelled = heavy.control.replace(gravity_model=False)
    run = simulate(*weight_job(heavy, unmodelled))
    before = run['t_s'] < heavy.experiment.weight_time_s
    assert np.max(np.abs(run['theta_l_rad'][before])) > 2e-3


@pytest.mark.parametrize('rate_hz, least_pct', [(10000.0, 10.0), (1000.0, 8.0)])
def test_the_defaults_give_the_ate_reduction_the_readme_quotes(rate_hz, least_pct):
    """One set of defaults for node, experiments and demo: turning the ATE compensation on
    (`ate_compensation` with `ate_in_impedance`, both on by default) lowers the peak."""
    setup = setup_with(loop={'rate_hz': rate_hz})
    assert setup.control.ate_compensation and setup.control.ate_in_impedance
    summary, _ = contact(setup)
    assert summary['reduction_pct'] >= least_pct
