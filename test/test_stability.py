"""The stability experiment: describing function against simulation, linear model against
simulation (tsic_ros.sim.stability). One run of the experiment is shared by the module."""

import json
import math

import control
import numpy as np
import pytest

from tsic_ros.control.feedback import FEEDBACKS
from tsic_ros.control.joint_controller import JointController
from tsic_ros.sim.experiments import Setup
from tsic_ros.sim.stability import (CYCLE_MAX_PERIOD_S, GearDeadZone, classify_cycle,
                                    controller_ss, friction_df, plant_ss, spectral_radius,
                                    stability_table)
from tsic_ros.sim.stability_figures import stability_figures

TOLERANCE = 0.2   # a predicted period is met within 20 %


@pytest.fixture(scope='module')
def setup():
    return Setup.from_config({})


@pytest.fixture(scope='module')
def result(stability_at_defaults):
    return stability_at_defaults


def test_schema_and_json(result):
    summary, runs = result
    text = json.dumps(summary, allow_nan=False)
    assert json.loads(text) == json.loads(json.dumps(summary))
    df = summary['describing_function']
    assert set(df) == set(FEEDBACKS)
    for entry in df.values():
        for side in ('predicted', 'simulated'):
            cycle = entry[side]
            assert cycle is None or (cycle['period_s'] > 0.0 and cycle['amplitude_rad'] > 0.0)
    linear = summary['linear']
    assert isinstance(linear['boundary_jc_over_jn'], dict)
    for table in linear['boundary_jc_over_jn'].values():
        assert all(v is None or v > 0.0 for v in table.values())
    keys = {'jc_over_jn', 'delay_cycles', 'predicted_stable', 'simulated_stable'}
    assert linear['checks'] and all(keys <= set(c) for c in linear['checks'])
    assert set(runs['rest']) == set(FEEDBACKS)


def test_prediction_and_simulation_agree_for_every_law(result):
    df = result[0]['describing_function']
    for name, entry in df.items():
        predicted, simulated = entry['predicted'], entry['simulated']
        if predicted is None:
            assert simulated is None, name
        else:
            assert simulated is not None, name
            error = abs(simulated['period_s'] - predicted['period_s'])
            assert error <= TOLERANCE * predicted['period_s'], (name, predicted, simulated)
    # The paper's law hunts and the refined DF says so; the hold laws rest.
    assert df['paper']['predicted'] is not None
    assert df['dual_hold']['simulated'] is None and df['blend_hold']['simulated'] is None
    # python-control's own intersection at the same linearisation.
    check = df['paper']['python_control']
    assert check['period_s'] == pytest.approx(df['paper']['predicted']['period_s'], rel=0.01)
    # The load's amplitude too, within a factor of 1.5.
    paper = df['paper']
    ratio = paper['predicted']['amplitude_rad'] / paper['simulated']['amplitude_rad']
    assert 1 / 1.5 < ratio < 1.5


def test_plain_df_misses_what_the_refined_model_meets(result):
    summary = result[0]
    paper = summary['describing_function']['paper']
    plain, simulated = paper['plain']['period_s'], paper['simulated']['period_s']
    assert 0.7 < plain < 0.9      # SPEC §3.7: "a describing function predicts one near 0.8 s"
    assert abs(simulated - plain) > TOLERANCE * plain
    ladder = summary['ladder']
    # Without the motor's friction through the DOB the balance has no motor-driven cycle.
    assert ladder['gear_ideal_dob']['period_s'] is None
    assert ladder['gear_dob_motor_friction']['period_s'] is not None


def test_linear_model_checks_agree_with_simulation(result):
    checks = result[0]['linear']['checks']
    for check in checks:
        assert check['predicted_stable'] == check['simulated_stable'], check
    for delay in {c['delay_cycles'] for c in checks}:
        same = [c for c in checks if c['delay_cycles'] == delay]
        assert sum(c['predicted_stable'] for c in same) >= 3
        assert sum(not c['predicted_stable'] for c in same) >= 3


def test_boundary_against_delay(result):
    linear = result[0]['linear']
    bnd = linear['boundary_jc_over_jn']
    # The model right: no boundary at any delay of 0..5 cycles.
    assert all(v is None for v in bnd['delay_cycles'].values())
    # The inertia error's boundary is a DC mismatch: delay barely moves it.
    lower = bnd['delay_cycles_jl_x2']
    assert abs(lower['5'] / lower['0'] - 1.0) < 0.01
    # Delay takes the stiff end: the stable range shrinks as the delay grows.
    upper = [(int(d), v) for d, v in linear['upper_boundary_jc_over_jn']['delay_cycles'].items()]
    values = [v for _, v in sorted(upper) if v is not None]
    assert len(values) >= 3
    assert all(b < a for a, b in zip(values, values[1:]))


def test_inertia_error_boundary_is_the_inertia_misread(result, setup):
    cp = setup.control
    table = result[0]['linear']['boundary_jc_over_jn']['inertia_error']
    for factor in (1.5, 2.0, 3.0):
        delta = (factor - 1.0) * cp.jl_kgm2 / cp.jn_kgm2
        assert table[f'jl_x{factor:g}'] == pytest.approx(delta, rel=0.05)
    assert table['jl_x0.5'] is None   # the controller's inertia too small: no boundary


def test_jn_half(result):
    jn_half = result[0]['jn_half']
    assert jn_half['delay_cycles_needed'] is None
    assert 2.0 < jn_half['jl_factor_needed'] < 3.0
    assert 1.5 < jn_half['jm_factor_needed'] < 2.2
    assert jn_half['g_pd_rad_s_needed'] is None and jn_half['ks_nm_rad_needed'] is None


def test_table(result):
    lines = stability_table(result[0])
    assert any(line.split()[:1] == ['paper'] for line in lines)
    assert any('agree with the linear model' in line for line in lines)


def test_figures(result, tmp_path):
    paths = stability_figures(*result, str(tmp_path / 'figs'))
    assert len(paths) == 3
    for path in paths:
        with open(path, 'rb') as f:
            assert f.read(8) == b'\x89PNG\r\n\x1a\n'


def test_controller_replica_is_the_joint_controller(setup):
    rng = np.random.default_rng(3)
    for feedback in ('paper', 'dual_loop', 'blend'):
        cp = setup.control.replace(feedback=feedback, kf_mode='fixed', jc_fixed_kgm2=0.01,
                                   tau_fc_nm=0.0, dv_nms_rad=0.0, ate_compensation=False,
                                   ate_in_impedance=False)
        k = controller_ss(cp)
        angles = np.cumsum(rng.normal(size=(300, 2)) * 1e-4, axis=0) * [cp.n, 1.0]
        ctrl = JointController(cp)
        ctrl.reset(0.0, 0.0)
        x = np.zeros(k.nstates)
        for th_m, th_l in angles:
            u = np.array([th_m, th_l])
            linear = (k.C @ x + k.D @ u)[0]
            x = k.A @ x + k.B @ u
            assert ctrl.step(th_m, th_l, 0.0) == pytest.approx(linear, abs=1e-12)


def test_plant_and_delay(setup):
    pp = setup.plant
    ts = setup.control.ts_s
    # A torque step reaches the ZOH plant three cycles later (the delay line).
    plant = plant_ss(pp, ts, 3)
    assert plant.nstates == 7 and plant.dt == ts
    step = control.forced_response(plant, T=np.arange(6) * ts, U=np.ones(6)).outputs
    assert np.all(step[:, :4] == 0.0) and step[0, 4] > 0.0   # 3 cycles dead, then moves
    cp = setup.control.replace(feedback='paper', kf_mode='fixed', jc_fixed_kgm2=0.03)
    assert spectral_radius(cp, pp) < 1.0


def test_gear_dead_zone_describing_function():
    b = 5.8e-3
    gear = GearDeadZone(b)
    assert gear.describing_function(0.5 * b) == 0.0
    assert gear.describing_function(100 * b) == pytest.approx(1.0, abs=0.01)
    amps = np.array([0.51, 0.6, 1.0, 3.0]) * b
    numeric = np.real(control.describing_function(lambda x: gear(x), amps, num_points=4000))
    closed = [gear.describing_function(a) for a in amps]
    assert numeric == pytest.approx(closed, abs=2e-4)
    assert gear.describing_function(gear.inverse(0.01)) == pytest.approx(0.01, rel=1e-9)


def test_friction_df_is_the_coulomb_df():
    for speed in (0.01, 1.0):
        assert friction_df(0.01, 0.002, speed) == pytest.approx(
            4.0 * 0.01 / (math.pi * speed) + 0.002, rel=1e-3)
    # smoothed (tanh) well inside the smoothing: the slope Fc/eps
    assert friction_df(0.01, 0.0, 1e-4, smoothing_rad_s=0.05) == pytest.approx(0.2, rel=1e-3)


def test_classify_cycle_on_synthetic_records():
    t = np.arange(0.0, 12.0, 1e-3)
    n = 10.0

    def record(load, motor):
        return {'t_s': t, 'theta_l_rad': load, 'theta_m_rad': motor * n}

    sine = 1e-3 * np.sin(2.0 * math.pi * t / 0.5)
    cycle, _ = classify_cycle(record(sine, sine), n)
    assert cycle['period_s'] == pytest.approx(0.5, rel=0.01)
    assert cycle['amplitude_rad'] == pytest.approx(1e-3, rel=0.01)
    drift = 1e-3 * t
    assert classify_cycle(record(0.0 * t, drift), n)[0] is None            # a drift
    tiny = 1e-5 * np.sin(2.0 * math.pi * t / 0.5)
    assert classify_cycle(record(tiny, tiny), n)[0] is None                # below 0.05 mrad
    slow = 1e-3 * np.sin(2.0 * math.pi * t / (1.5 * CYCLE_MAX_PERIOD_S))
    assert classify_cycle(record(slow, slow), n)[0] is None                # slower than a cycle
