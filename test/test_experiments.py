"""The paper's trends (SPEC §8) on the virtual actuator, at the defaults and off them."""

import pytest

from tsic_ros.exceptions import ConfigError
from tsic_ros.sim.experiments import Setup, contact, friction, table3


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
