"""Config files (plain sectioned YAML or ROS 2 parameter file) and command-line overrides."""

import math

import pytest

from tsic_ros.config import apply_overrides, load_file, parse_value
from tsic_ros.control.params import ControllerParams
from tsic_ros.exceptions import ConfigError

SECTIONS = ('controller', 'plant', 'scenario', 'experiment')


def write(tmp_path, text, name='cfg.yaml'):
    path = tmp_path / name
    path.write_text(text, encoding='utf-8')
    return str(path)


def test_plain_sectioned_yaml(tmp_path):
    path = write(tmp_path, 'controller:\n  kp: 200\n  kf_mode: fixed\n'
                           'plant:\n  n: 50.0\n  substeps: 20\n')
    cfg = load_file(path)
    assert cfg == {'controller': {'kp': 200, 'kf_mode': 'fixed'},
                   'plant': {'n': 50.0, 'substeps': 20}}
    p = ControllerParams.from_mapping(cfg['controller'])
    assert (p.kp, p.kf_mode) == (200.0, 'fixed')


def test_ros2_parameter_file(tmp_path):
    path = write(tmp_path, 'tsic_controller:\n  ros__parameters:\n'
                           '    controller:\n      jc_min_kgm2: 0.03\n      feedforward: true\n'
                           '    scenario:\n      gravity: false\n')
    cfg = load_file(path)
    assert cfg == {'controller': {'jc_min_kgm2': 0.03, 'feedforward': True},
                   'scenario': {'gravity': False}}


def test_ros2_parameter_files_of_several_nodes_merge(tmp_path):
    path = write(tmp_path, '/**:\n  ros__parameters:\n    controller: {kp: 100.0}\n'
                           'plant_node:\n  ros__parameters:\n    plant: {n: 10.0}\n')
    assert load_file(path) == {'controller': {'kp': 100.0}, 'plant': {'n': 10.0}}


def test_empty_file_is_empty_config(tmp_path):
    assert load_file(write(tmp_path, '')) == {}


def test_missing_file_names_it(tmp_path):
    path = str(tmp_path / 'nope.yaml')
    with pytest.raises(ConfigError, match='nope.yaml'):
        load_file(path)


@pytest.mark.parametrize('text', ['controller: {kp: [1, 2\n', 'controller:\n\tkp: 1\n'])
def test_bad_yaml_names_the_file(tmp_path, text):
    path = write(tmp_path, text, name='broken.yaml')
    with pytest.raises(ConfigError, match='broken.yaml'):
        load_file(path)


@pytest.mark.parametrize('text', ['- 1\n- 2\n', 'controller: 5\n',
                                  'n:\n  ros__parameters:\n    controller: [1]\n'])
def test_not_a_mapping_of_mappings_names_the_file(tmp_path, text):
    with pytest.raises(ConfigError, match='shape.yaml'):
        load_file(write(tmp_path, text, name='shape.yaml'))


@pytest.mark.parametrize('text, value', [
    ('true', True), ('False', False), ('TRUE', True), ('42', 42), ('-3', -3),
    ('1.5', 1.5), ('1e-3', 1e-3), ('fixed', 'fixed'), ('vcan0', 'vcan0'),
])
def test_parse_value_types(text, value):
    parsed = parse_value(text)
    assert parsed == value and type(parsed) is type(value)


def test_apply_overrides_parses_and_sets_in_place():
    cfg = {'controller': {'kp': 150.0}}
    out = apply_overrides(cfg, ['controller.kp=200', 'controller.ate_compensation=false',
                                'plant.jl_kgm2=1.5e-2', 'controller.kf_mode=fixed',
                                ' scenario.gravity =True'], SECTIONS)
    assert out is cfg
    assert cfg == {'controller': {'kp': 200, 'ate_compensation': False, 'kf_mode': 'fixed'},
                   'plant': {'jl_kgm2': 0.015}, 'scenario': {'gravity': True}}
    p = ControllerParams.from_mapping(cfg['controller'])
    assert p.kp == 200.0 and p.ate_compensation is False
    assert apply_overrides(cfg, None, SECTIONS) is cfg


def test_value_may_contain_equals_sign():
    cfg = apply_overrides({}, ['experiment.label=a=b'], SECTIONS)
    assert cfg == {'experiment': {'label': 'a=b'}}


def test_unknown_section_is_rejected_by_name():
    with pytest.raises(ConfigError, match='contoller'):
        apply_overrides({}, ['contoller.kp=1'], SECTIONS)


@pytest.mark.parametrize('item', ['controller.kp', 'controllerkp=1', 'controller.=1', '=1',
                                  '.kp=1', ''])
def test_malformed_assignment_is_rejected(item):
    with pytest.raises(ConfigError):
        apply_overrides({}, [item], SECTIONS)


def test_override_then_validation_names_the_parameter():
    cfg = apply_overrides({}, ['controller.g_dob_rad_s=nan'], SECTIONS)
    assert math.isnan(cfg['controller']['g_dob_rad_s'])
    with pytest.raises(ConfigError, match=r'controller\.g_dob_rad_s'):
        ControllerParams.from_mapping(cfg['controller'])
