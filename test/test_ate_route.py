"""The ATE-route study (tsic_ros.sim.ate_route): its schema and the claims it makes.

One reduced sweep runs once for the module (the values that carry the explanation), so
the claims are checked against fresh numbers: the paper's route (τ̂bl into the Kf
schedule only) gives little at the defaults, a smaller schedule slope a (τ* comparable
with the impact's peak) makes it work, and slowing the estimate does not.
"""

import dataclasses
import json
import math

import numpy as np
import pytest

from tsic_ros.sim.ate_route import (DEFAULT_SWEEPS, ate_route, ate_route_figures,
                                    kf_floor_torque_nm)
from tsic_ros.sim.experiments import Setup
from tsic_ros.sim.simulate import SIGNALS

SWEEPS = (
    ('a_per_nm', 'control', 'a_per_nm', (1.5,)),
    ('g_medob_rad_s', 'control', 'g_medob_rad_s', (10.0,)),
    ('transport_delay_ms', None, None, (1.0,)),
    ('contact_speed_rad_s', 'experiment', 'contact_speed_rad_s', (0.2,)),
)
METRICS = ('reduction_kf_only_pct', 'reduction_pct', 'reduction_kf_only_impact_pct',
           'kf_drop_ms_without', 'kf_drop_ms_kf_only', 'kf_drop_ms_with',
           'kf_floor_torque_nm', 'kf_floor_kgm2', 'peak_without_Nm', 'peak_time_ms',
           'kf_floor_over_peak', 'kf_free_min_kf_only_kgm2', 'soft_before_contact',
           'contact')


@pytest.fixture(scope='module')
def study():
    return ate_route(Setup.from_config({}), sweeps=SWEEPS, combined=())


def entry(summary, name, default=False):
    return next(e for e in summary['sweeps'][name] if e['default'] == default)


def test_default_sweeps_cover_the_candidates():
    names = {name for name, *_ in DEFAULT_SWEEPS}
    assert {'a_per_nm', 'g_medob_rad_s', 'transport_delay_ms', 'jc_min_kgm2',
            'counts_per_rev_l', 'counts_per_rev_m', 'wall_stiffness_nm_rad',
            'ate_gate_nm'} <= names
    assert all(3 <= len(values) + 1 <= 6 for *_, values in DEFAULT_SWEEPS)


def test_schema_is_json_ready(study):
    summary, runs = study
    text = json.dumps(summary, allow_nan=False)
    assert json.loads(text) == summary
    assert set(summary) == {'baseline', 'sweeps', 'combined', 'explanation'}
    assert list(summary['sweeps']) == [name for name, *_ in SWEEPS]
    for name, entries in summary['sweeps'].items():
        assert len(entries) == 2 and entries[0]['default'] and not entries[1]['default']
        assert len(runs[name]) == 2
        for e in entries:
            assert isinstance(e['value'], float)
            assert set(METRICS) <= set(e)
            assert e['contact']
    assert isinstance(summary['explanation'], str) and len(summary['explanation']) > 200
    arms = runs['a_per_nm'][0]
    assert set(arms) == {'without', 'with', 'with_kf_only'}
    assert set(SIGNALS) <= set(arms['without'])
    t = arms['without']['t_from_contact_s']
    assert t[0] < 0.0 < t[-1] < 0.1


def test_default_kf_only_route_gives_little(study):
    b = study[0]['baseline']
    assert abs(b['reduction_kf_only_pct']) < 2.0
    assert abs(b['reduction_kf_only_impact_pct']) < 2.0
    assert b['reduction_pct'] > 5.0
    # Mechanism: Kf is at its floor within 1 ms, long before the ~3 ms peak, with or
    # without τ̂bl; τ̂bl only makes it a little earlier.
    assert b['kf_drop_ms_kf_only'] < b['kf_drop_ms_without'] < 0.3 * b['peak_time_ms']
    assert b['kf_floor_over_peak'] < 0.1
    assert not b['soft_before_contact']
    assert b['kf_floor_torque_nm'] == pytest.approx(
        math.log(2 * 1000.0 / 0.0225 - 1) / 17.0)


def test_smaller_slope_makes_the_papers_route_work(study):
    summary = study[0]
    b, a = entry(summary, 'a_per_nm', True), entry(summary, 'a_per_nm')
    assert a['value'] == 1.5 and b['value'] == 17.0
    assert a['reduction_kf_only_pct'] > 5.0
    assert a['reduction_kf_only_pct'] > 10.0 * max(b['reduction_kf_only_pct'], 0.1)
    # Without τ̂bl Kf now reaches its floor only near the peak; with it, >1.5 ms earlier.
    assert a['kf_drop_ms_without'] > 0.8 * a['peak_time_ms']
    assert a['kf_drop_ms_without'] - a['kf_drop_ms_kf_only'] > 1.5
    assert a['kf_floor_over_peak'] > 0.3
    assert not a['soft_before_contact']


def test_weaker_impact_at_the_papers_slope_works_as_well(study):
    slow = entry(study[0], 'contact_speed_rad_s')
    assert slow['value'] == 0.2
    assert slow['peak_without_Nm'] < 3.0
    assert slow['reduction_kf_only_pct'] > 4.0


def test_a_slower_estimate_does_not(study):
    summary = study[0]
    medob = entry(summary, 'g_medob_rad_s')
    # The MEDOB-only drop is as late as with a = 1 /N·m, yet it gains nothing: τ̂ext, the
    # impedance's input, is slowed too.
    assert medob['kf_drop_ms_without'] > 3.0
    assert abs(medob['reduction_kf_only_impact_pct']) < 2.0
    delay = entry(summary, 'transport_delay_ms')
    assert abs(delay['reduction_kf_only_pct']) < 2.0
    assert delay['reduction_pct'] < summary['baseline']['reduction_pct']


def test_kf_floor_torque():
    setup = Setup.from_config({})
    assert kf_floor_torque_nm(setup.control.replace(a_per_nm=0.0)) == math.inf
    tau = kf_floor_torque_nm(setup.control)
    c = setup.control
    kf = 2 * c.jc_max_kgm2 / (1 + math.exp(c.a_per_nm * tau)) + c.jc_min_kgm2
    assert kf == pytest.approx(2 * c.jc_min_kgm2)


def test_figures(study, tmp_path):
    paths = ate_route_figures(*study, str(tmp_path / 'fig'))
    assert [p.rsplit('/', 1)[-1] for p in paths] == ['ate_route_sweeps.png',
                                                     'ate_route_kf.png']
    for path in paths:
        with open(path, 'rb') as f:
            assert f.read(8) == b'\x89PNG\r\n\x1a\n'
