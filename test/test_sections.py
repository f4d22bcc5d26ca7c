"""The one mapping from config sections to the joint's parameter objects."""

import dataclasses
import os

import pytest

from tsic_ros.config import load_file, package_share_dir
from tsic_ros.control.collision import CollisionParams
from tsic_ros.control.limits import JointLimits
from tsic_ros.control.params import ControllerParams
from tsic_ros.exceptions import ConfigError
from tsic_ros.hal.can_config import CanConfig
from tsic_ros.hal.encoder import EncoderConfig
from tsic_ros.hal.virtual_drive import DriveConfig
from tsic_ros.plant.params import PlantParams, Scenario
from tsic_ros.runtime.control_loop import LoopConfig
from tsic_ros.runtime.publish_config import PublishConfig
from tsic_ros.runtime.sections import SECTIONS, JointParameters, build_section, joint_parameters

CONFIG = os.path.join(package_share_dir(), 'config')


def test_sections_name_the_parameter_objects_in_order():
    assert list(SECTIONS.items()) == [
        ('control', ControllerParams), ('loop', LoopConfig), ('plant', PlantParams),
        ('scenario', Scenario), ('drive', DriveConfig), ('can', CanConfig),
        ('encoder', EncoderConfig), ('publish', PublishConfig),
        ('collision', CollisionParams), ('limits', JointLimits)]
    with pytest.raises(TypeError):
        SECTIONS['extra'] = object  # one mapping, not one per caller


def test_build_section_builds_and_checks():
    assert build_section('drive', {'tau_m_max_nm': 0.5}) == DriveConfig(tau_m_max_nm=0.5)
    assert build_section('scenario', None) == Scenario()


@pytest.mark.parametrize('name, mapping, words', [
    ('control', {'kpp': 1.0}, 'control.kpp'),
    ('control', {'kp': 'high'}, 'control.kp'),
    ('loop', {'rate_hz': 0.0}, 'loop.rate_hz'),
    ('plant', {'ks_nm_rad': -1.0}, 'plant.ks_nm_rad'),
    ('drive', {'command_timeout_cycles': 0}, 'drive.command_timeout_cycles'),
    ('can', {'node_id': 32}, 'can.node_id'),
    ('encoder', {'counts_per_rev_l': 8}, 'encoder.counts_per_rev_l'),
    ('contol', {}, "'contol'"),
])
def test_errors_name_section_and_key(name, mapping, words):
    with pytest.raises(ConfigError) as info:
        build_section(name, mapping)
    assert words in str(info.value)


def test_without_a_loop_rate_the_controllers_own_period_stays():
    joint = joint_parameters({})
    assert joint == JointParameters()
    assert joint.control.ts_s == ControllerParams().ts_s == 100e-6
    assert joint_parameters({'control': {'ts_s': 2e-4}}).control.ts_s == 2e-4
    assert joint_parameters({'loop': {'mode': 'free_run'}}).control.ts_s == 100e-6


def test_loop_rate_sets_the_control_period():
    joint = joint_parameters({'loop': {'rate_hz': 2000.0}, 'control': {'kp': 120.0}})
    assert joint.control.ts_s == joint.loop.period_s == 1.0 / 2000.0
    assert joint.control.kp == 120.0


def test_explicit_period_may_agree_with_the_rate():
    joint = joint_parameters({'loop': {'rate_hz': 4000}, 'control': {'ts_s': 0.00025}})
    assert joint.control.ts_s == 1.0 / 4000.0


@pytest.mark.parametrize('ts', [1e-4, 'fast', float('nan')])
def test_explicit_period_that_disagrees_names_both(ts):
    with pytest.raises(ConfigError) as info:
        joint_parameters({'loop': {'rate_hz': 1000.0}, 'control': {'ts_s': ts}})
    assert 'control.ts_s' in str(info.value)
    if not isinstance(ts, str):
        assert 'loop.rate_hz' in str(info.value)


def test_unknown_section_is_an_error_unless_the_caller_reads_it():
    with pytest.raises(ConfigError, match="'experiment'"):
        joint_parameters({'experiment': {}})
    assert joint_parameters({'experiment': {'x': 1}}, known=('experiment',)) == \
        JointParameters()
    # The nodes' bus and encoders are sections like the others.
    joint = joint_parameters({'can': {'channel': 'x'}, 'encoder': {}})
    assert joint.can == CanConfig(channel='x') and joint.encoder == EncoderConfig()


def test_the_nodes_files_build_the_joint_at_1_ms():
    config = load_file(os.path.join(CONFIG, 'controller.yaml'),
                       os.path.join(CONFIG, 'plant.yaml'))
    joint = joint_parameters(config.sections)
    assert isinstance(joint, JointParameters)
    assert joint.control.ts_s == pytest.approx(1e-3)
    assert joint.loop.rate_hz == 1000.0
    # The plant node's own rate must equal the controller's (config/plant.yaml says so).
    assert config.scalars['rate_hz'] == joint.loop.rate_hz
    assert joint.scenario.wall_angle_rad == 0.6
    assert joint.drive.command_timeout_cycles == 50
    assert joint.can.node_id == 1 and joint.encoder.counts_per_rev_l == 1048576
    with pytest.raises(dataclasses.FrozenInstanceError):
        joint.control = ControllerParams()
