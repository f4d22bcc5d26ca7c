"""Config files (plain sectioned YAML or ROS 2 parameter file) and command-line overrides."""

import math
import os

import pytest

from tsic_ros.config import Config, apply_overrides, load_file, package_share_dir, parse_value
from tsic_ros.control.params import ControllerParams
from tsic_ros.exceptions import ConfigError

SECTIONS = ('control', 'plant', 'scenario', 'experiment')


def write(tmp_path, text, name='cfg.yaml'):
    path = tmp_path / name
    path.write_text(text, encoding='utf-8')
    return str(path)


def test_plain_sectioned_yaml(tmp_path):
    path = write(tmp_path, 'control:\n  kp: 200\n  kf_mode: fixed\n'
                           'plant:\n  n: 50.0\n  substeps: 20\n')
    cfg = load_file(path).sections
    assert cfg == {'control': {'kp': 200, 'kf_mode': 'fixed'},
                   'plant': {'n': 50.0, 'substeps': 20}}
    p = ControllerParams.from_mapping(cfg['control'])
    assert (p.kp, p.kf_mode) == (200.0, 'fixed')


def test_ros2_parameter_file(tmp_path):
    path = write(tmp_path, 'tsic_controller:\n  ros__parameters:\n'
                           '    control:\n      jc_min_kgm2: 0.03\n      feedforward: true\n'
                           '    scenario:\n      gravity: false\n')
    cfg = load_file(path)
    assert cfg.sections == {'control': {'jc_min_kgm2': 0.03, 'feedforward': True},
                            'scenario': {'gravity': False}}
    assert cfg.scalars == {}


def test_ros2_parameter_files_of_several_nodes_merge(tmp_path):
    path = write(tmp_path, '/**:\n  ros__parameters:\n    control: {kp: 100.0}\n'
                           'plant_node:\n  ros__parameters:\n    plant: {n: 10.0}\n')
    assert load_file(path).sections == {'control': {'kp': 100.0}, 'plant': {'n': 10.0}}


def test_node_scalars_are_kept_apart_not_an_error(tmp_path):
    path = write(tmp_path, 'controller:\n  ros__parameters:\n    autostart: true\n'
                           '    joint_name: j1\n    joints: [a, b]\n'
                           '    loop: {rate_hz: 500.0}\n')
    cfg = load_file(path)
    assert cfg.sections == {'loop': {'rate_hz': 500.0}}
    assert cfg.scalars == {'autostart': True, 'joint_name': 'j1', 'joints': ['a', 'b']}


def test_several_files_merge_in_order_later_wins(tmp_path):
    first = write(tmp_path, 'a:\n  ros__parameters:\n    rate_hz: 1000.0\n'
                            '    control: {kp: 100.0, kd: 20.0}\n', name='a.yaml')
    second = write(tmp_path, 'control: {kp: 120.0}\nplant: {n: 10.0}\n', name='b.yaml')
    third = write(tmp_path, 'b:\n  ros__parameters:\n    rate_hz: 500.0\n', name='c.yaml')
    cfg = load_file(first, second, third)
    assert cfg.sections == {'control': {'kp': 120.0, 'kd': 20.0}, 'plant': {'n': 10.0}}
    assert cfg.scalars == {'rate_hz': 500.0}


def test_the_nodes_files_load():
    folder = os.path.join(package_share_dir(), 'config')
    cfg = load_file(os.path.join(folder, 'controller.yaml'),
                    os.path.join(folder, 'plant.yaml'))
    assert list(cfg.sections) == ['can', 'encoder', 'loop', 'publish', 'collision',
                                  'limits', 'control', 'plant', 'scenario', 'drive']
    assert list(cfg.scalars) == ['autostart', 'joint_name', 'rate_hz', 'publish_every',
                                 'realtime', 'priority']


def test_empty_file_is_empty_config(tmp_path):
    assert load_file(write(tmp_path, '')) == Config()
    assert load_file() == Config({}, {})


def test_missing_file_names_it(tmp_path):
    path = str(tmp_path / 'nope.yaml')
    with pytest.raises(ConfigError, match='nope.yaml'):
        load_file(path)


@pytest.mark.parametrize('text', ['control: {kp: [1, 2\n', 'control:\n\tkp: 1\n'])
def test_bad_yaml_names_the_file(tmp_path, text):
    path = write(tmp_path, text, name='broken.yaml')
    with pytest.raises(ConfigError, match='broken.yaml'):
        load_file(path)


@pytest.mark.parametrize('text', ['- 1\n- 2\n', 'control: 5\n',
                                  'n:\n  ros__parameters: [1]\n',
                                  'n:\n  ros__parameters:\n    control:\n'])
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
    cfg = {'control': {'kp': 150.0}}
    out = apply_overrides(cfg, ['control.kp=200', 'control.ate_compensation=false',
                                'plant.jl_kgm2=1.5e-2', 'control.kf_mode=fixed',
                                ' scenario.gravity =True'], SECTIONS)
    assert out is cfg
    assert cfg == {'control': {'kp': 200, 'ate_compensation': False, 'kf_mode': 'fixed'},
                   'plant': {'jl_kgm2': 0.015}, 'scenario': {'gravity': True}}
    p = ControllerParams.from_mapping(cfg['control'])
    assert p.kp == 200.0 and p.ate_compensation is False
    assert apply_overrides(cfg, None, SECTIONS) is cfg


def test_value_may_contain_equals_sign():
    cfg = apply_overrides({}, ['experiment.label=a=b'], SECTIONS)
    assert cfg == {'experiment': {'label': 'a=b'}}


def test_unknown_section_is_rejected_by_name():
    with pytest.raises(ConfigError, match='contoller'):
        apply_overrides({}, ['contoller.kp=1'], SECTIONS)


@pytest.mark.parametrize('item', ['control.kp', 'controlkp=1', 'control.=1', '=1',
                                  '.kp=1', ''])
def test_malformed_assignment_is_rejected(item):
    with pytest.raises(ConfigError):
        apply_overrides({}, [item], SECTIONS)


def test_override_then_validation_names_the_parameter():
    cfg = apply_overrides({}, ['control.g_dob_rad_s=nan'], SECTIONS)
    assert math.isnan(cfg['control']['g_dob_rad_s'])
    with pytest.raises(ConfigError, match=r'control\.g_dob_rad_s'):
        ControllerParams.from_mapping(cfg['control'], 'control')


@pytest.mark.parametrize('first, second', [
    ('n:\n  ros__parameters:\n    loop: 5\n', 'loop: {rate_hz: 1.0}\n'),
    ('loop: {rate_hz: 1.0}\n', 'n:\n  ros__parameters:\n    loop: 5\n'),
])
def test_a_name_is_either_a_section_or_a_scalar(tmp_path, first, second):
    paths = write(tmp_path, first, name='one.yaml'), write(tmp_path, second, name='two.yaml')
    with pytest.raises(ConfigError, match=r"two\.yaml: 'loop'"):
        load_file(*paths)
