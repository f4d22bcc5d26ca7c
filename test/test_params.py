"""ControllerParams: paper defaults, validation naming the parameter, eq. 12 / eq. 16."""

import math

import pytest

from tsic_ros.control.params import ControllerParams
from tsic_ros.exceptions import ConfigError


def test_defaults_are_paper_tables_i_and_ii():
    p = ControllerParams()
    assert (p.ts_s, p.n, p.jm_kgm2, p.jl_kgm2) == (100e-6, 75.8, 3.33e-6, 1.03e-2)
    assert (p.g_pd_rad_s, p.g_dob_rad_s, p.g_medob_rad_s) == (1000.0, 300.0, 300.0)
    assert (p.tau_fc_nm, p.dv_nms_rad, p.omega_dz_rad_s) == (0.0011, 0.00002, 3.0)
    assert (p.kp_gain, p.kd_gain) == (150.0, 30.0)
    assert (p.jc_max_kgm2, p.jc_min_kgm2, p.a_per_nm) == (1000.0, 0.0225, 17.0)
    assert p.kf_mode == 'schedule'


def test_nominal_inertia_eq16_matches_table_iii():
    p = ControllerParams()
    assert p.jn_kgm2 == pytest.approx(1.03e-2 + 3.33e-6 * 75.8 ** 2, rel=1e-12)
    # Table III: Jc = 0.03 kg·m² is the ratio 1 case, 0.0225 is 3/4
    assert p.jn_kgm2 == pytest.approx(0.03, rel=0.02)


def test_kp_kd_from_omega_p_zeta_p_eq12():
    p = ControllerParams.from_mapping({'omega_p_rad_s': 20.0, 'zeta_p': 0.7})
    assert p.kp_gain == pytest.approx(400.0)
    assert p.kd_gain == pytest.approx(28.0)
    assert ControllerParams(kp=99.0, kd=11.0).kd_gain == 11.0  # no ωp: the pair as given


@pytest.mark.parametrize('key, value', [
    ('jm_kgm2', -3.33e-6),          # negative inertia
    ('jl_kgm2', 0.0),
    ('ts_s', 0.0),                  # zero period
    ('g_dob_rad_s', math.nan),      # NaN
    ('g_medob_rad_s', math.inf),
    ('jc_min_kgm2', 2000.0),        # Jc_min > Jc_max
    ('tau_m_max_nm', -1.0),
    ('a_per_nm', -17.0),
    ('ate_gate_nm', -0.1),
    ('kf_mode', 'adaptive'),
    ('kp', 'fast'),                 # wrong type
    ('kd', True),                   # a bool is not a number
    ('ate_compensation', 1),        # nor a number a bool
    ('kf_mode', 3),
    ('no_such_gain', 1.0),          # unknown key
    ('omega_tau_rad_s', 2e4),       # unstable impedance integrator at Ts = 100 µs
])
def test_bad_value_raises_config_error_naming_it(key, value):
    with pytest.raises(ConfigError, match=rf'control\.{key}\b'):
        ControllerParams.from_mapping({key: value})


def test_jc_min_above_jc_max_is_rejected_either_way_round():
    with pytest.raises(ConfigError, match='jc_min_kgm2'):
        ControllerParams(jc_max_kgm2=0.01)
    with pytest.raises(ConfigError, match=r'plant\.jc_min_kgm2'):
        ControllerParams.from_mapping({'jc_max_kgm2': 0.01}, section='plant')


def test_zeta_p_required_with_omega_p():
    with pytest.raises(ConfigError, match=r'control\.zeta_p'):
        ControllerParams.from_mapping({'omega_p_rad_s': 20.0})


def test_from_mapping_coerces_ints_and_keeps_defaults():
    p = ControllerParams.from_mapping({'kp': 200, 'jc_max_kgm2': 500, 'feedforward': True})
    assert isinstance(p.kp, float) and p.kp == 200.0
    assert p.jc_max_kgm2 == 500.0 and p.feedforward is True
    assert p.kd == ControllerParams().kd
    assert ControllerParams.from_mapping(None) == ControllerParams()


def test_replace_validates():
    assert ControllerParams().replace(kp=10.0).kp == 10.0
    with pytest.raises(ConfigError, match='jm_kgm2'):
        ControllerParams().replace(jm_kgm2=-1.0)
