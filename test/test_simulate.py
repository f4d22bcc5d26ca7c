"""The offline loop: live retunes land on the period they are due, as in the node."""

import numpy as np
import pytest

from tsic_ros.sim.simulate import simulate
from tsic_ros.control.params import ControllerParams
from tsic_ros.control.trajectory import point_to_point
from tsic_ros.exceptions import ConfigError
from tsic_ros.plant.params import PlantParams, Scenario

BASE = ControllerParams(ts_s=1e-3)
MOVE = point_to_point(0.05, 0.3, 0.0, 0.5)


def run(ctrl=BASE, retunes=()):
    return simulate(ctrl, PlantParams(), Scenario(), MOVE, 0.4, retunes=retunes)


def test_retune_at_start_equals_starting_with_those_parameters():
    soft = BASE.replace(kp=40.0, kd=12.0)
    a, b = run(soft), run(retunes=[(0.0, soft)])
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def test_retune_changes_the_run_from_its_time_on_only():
    soft = BASE.replace(kp=40.0, kd=12.0)
    plain, switched = run(), run(retunes=[(0.2, soft)])
    before = plain['t_s'] < 0.2 - 1e-9
    np.testing.assert_array_equal(plain['tau_m_nm'][before], switched['tau_m_nm'][before])
    assert np.max(np.abs(plain['tau_m_nm'][~before] - switched['tau_m_nm'][~before])) > 1e-4


def test_structural_retune_is_refused_naming_the_parameter():
    with pytest.raises(ConfigError, match='jm_kgm2'):
        run(retunes=[(0.1, BASE.replace(jm_kgm2=2 * BASE.jm_kgm2))])


def test_the_record_keeps_every_signal_of_every_decimated_period():
    from tsic_ros.sim.simulate import SIGNALS
    rec = simulate(BASE, PlantParams(), Scenario(), MOVE, 0.4, decimate=7)
    kept = range(0, 400, 7)
    assert list(rec) == list(SIGNALS)
    for name in SIGNALS:
        assert rec[name].dtype == np.float64 and rec[name].shape == (len(kept),), name
        assert rec[name].flags.c_contiguous, name
    np.testing.assert_array_equal(rec['t_s'], [k * BASE.ts_s for k in kept])
    assert np.all(rec['theta_cmd_rad'] == [MOVE.sample(k * BASE.ts_s)[0] for k in kept])


def test_adaptive_stepping_and_substeps_agree_in_closed_loop():
    # The closed loop differs from the plant's sub-stepped run about as much as 40
    # sub-steps do (1.5e-5 and 1.2e-5 rad here, on a 0.5 rad move).
    runs = {stepping: simulate(BASE, PlantParams(stepping=stepping), Scenario(), MOVE, 0.4)
            for stepping in ('adaptive', 'substeps')}
    diff = np.abs(runs['adaptive']['theta_l_rad'] - runs['substeps']['theta_l_rad'])
    assert np.max(diff) < 1e-4


def test_a_transport_delay_holds_the_readings_back_by_whole_periods():
    plain = simulate(BASE, PlantParams(), Scenario(), MOVE, 0.4, delay_cycles=0)
    np.testing.assert_array_equal(plain['tau_m_nm'], run()['tau_m_nm'])
    late = simulate(BASE, PlantParams(), Scenario(), MOVE, 0.4, delay_cycles=2)
    # Until the move starts the readings do not change, so the delay changes nothing;
    # from then on the controller acts on readings two periods old.
    still = plain['t_s'] < 0.05 + 2e-3
    np.testing.assert_array_equal(late['tau_m_nm'][still], plain['tau_m_nm'][still])
    assert np.max(np.abs(late['tau_m_nm'] - plain['tau_m_nm'])) > 1e-4
