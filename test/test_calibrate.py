"""tsic-calibrate against the virtual plant over the in-process bus (issue 12).

Each calibration runs as the command users run (`tsic-calibrate --virtual --json`), in
parallel processes started once for the module. The plant's true values are in the JSON
(`truth`); the identified ones must be within 10 % of them on three plants, the encoder
offset exact to a count, and a reversed or mis-scaled encoder must be reported by name.
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from tsic_ros.config import load_file, package_share_dir
from tsic_ros.control.trajectory import point_to_point
from tsic_ros.plant.params import PlantParams, Scenario
from tsic_ros.runtime.sections import joint_parameters
from tsic_ros.sim.simulate import simulate

CONTROLLER_YAML = os.path.join(package_share_dir(), 'config', 'controller.yaml')
# The plants of the issue: the defaults, twice the backlash (with a load-encoder offset,
# which the offset check must find), half the load inertia.
# The installed command, as users run it.
CALIBRATE = os.path.join(os.path.dirname(sys.executable), 'tsic-calibrate')
PLANTS = {
    'default': {},
    'backlash_x2': {'backlash_arcmin': 40.0, 'encoder_offset_l_counts': -777},
    'jl_half': {'jl_kgm2': 0.00515},
}
# Against gravity (the link's 0.5 kg at 0.1 m): Jl and the weight's moment together, the
# friction from the pairs of runs; the backlash is not measurable there.
GRAVITY = ['--set', 'scenario.gravity=true', '--set', 'calibrate.gravity=true']
FAILING = {
    'reversed_load_encoder': ['--set', 'plant.encoder_direction_l=-1'],
    'wrong_counts_per_rev': ['--set', 'encoder.counts_per_rev_l=524288'],
    'travel_limit': ['--set', 'calibrate.travel_rad=0.05'],
}
TOLERANCE = 0.10


def _command(out_path, extra, plot_dir=None):
    cmd = [CALIBRATE, '--virtual', '--json', '--quiet',
           '--out', str(out_path), *extra]
    if plot_dir is not None:
        cmd += ['--plot', str(plot_dir)]
    return cmd


@pytest.fixture(scope='module')
def runs(tmp_path_factory):
    """{name: (exit code, JSON, stderr, parameter file path)} of every calibration."""
    folder = tmp_path_factory.mktemp('calibrate')
    jobs = {}
    for name, plant in PLANTS.items():
        sets = [arg for key, value in plant.items() for arg in ('--set', f'plant.{key}={value}')]
        plot = folder / 'figures' if name == 'default' else None
        jobs[name] = (_command(folder / f'{name}.yaml', sets, plot), folder / f'{name}.yaml')
    for name, extra in FAILING.items():
        jobs[name] = (_command(folder / f'{name}.yaml', extra), folder / f'{name}.yaml')
    jobs['gravity'] = (_command(folder / 'gravity.yaml', GRAVITY), folder / 'gravity.yaml')
    procs = {name: subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                    text=True)
             for name, (cmd, _) in jobs.items()}
    results = {}
    for name, proc in procs.items():
        out, err = proc.communicate(timeout=600)
        results[name] = (proc.returncode, json.loads(out) if out.strip() else None, err,
                         jobs[name][1])
    results['plot_dir'] = folder / 'figures'
    return results


@pytest.mark.parametrize('name', list(PLANTS))
def test_identified_values_are_within_10_percent_of_the_plant(runs, name):
    code, report, err, path = runs[name]
    assert code == 0, err
    truth = report['truth']
    assert report['encoder_ok'] and report['complete']
    for key in ('backlash_rad', 'dv_nms_rad', 'tau_fc_nm', 'jl_kgm2'):
        value = report[key]['value']
        assert report[key]['spread'] >= 0.0
        assert abs(value - truth[key]) <= TOLERANCE * truth[key], (key, value, truth[key])
    assert abs(report['encoder_offset_counts'] - truth['encoder_offset_counts']) <= 1
    assert report['encoder_offset_rad']['value'] == pytest.approx(
        truth['encoder_offset_counts'] * 2 * np.pi / PlantParams().counts_per_rev_l,
        abs=2 * 2 * np.pi / PlantParams().counts_per_rev_l)
    assert os.path.isfile(path) and report['parameter_file'] == str(path)


def test_against_gravity_the_weight_is_fitted_with_jl_and_written_as_the_model(runs):
    code, report, err, path = runs['gravity']
    assert code == 0, err
    truth = report['truth']
    for key in ('dv_nms_rad', 'tau_fc_nm', 'jl_kgm2', 'gravity_moment_nm'):
        value = report[key]['value']
        assert abs(value - truth[key]) <= TOLERANCE * truth[key], (key, value, truth[key])
    assert report['backlash_rad'] is None and 'gravity' in report['backlash_note']
    control = load_file(CONTROLLER_YAML, path).sections['control']
    assert control['gravity_model'] is True
    assert control['link_mass_kg'] == pytest.approx(0.5, rel=TOLERANCE)


def test_a_reversed_load_encoder_is_reported_by_name_and_nothing_is_written(runs):
    code, report, err, path = runs['reversed_load_encoder']
    assert code == 1
    assert report['encoder_ok'] is False and report['complete'] is False
    assert report['encoder_slope'] == pytest.approx(-1.0, abs=0.01)
    assert any('encoder.direction_l' in problem for problem in report['encoder_problems'])
    assert 'torque zero' in err and 'Traceback' not in err
    assert not os.path.exists(path)


def test_a_wrong_counts_per_rev_is_reported_by_name(runs):
    code, report, _, path = runs['wrong_counts_per_rev']
    assert code == 1
    assert report['encoder_slope'] == pytest.approx(2.0, rel=0.01)
    assert any('encoder.counts_per_rev_l' in problem for problem in report['encoder_problems'])
    assert not os.path.exists(path)


def test_a_limit_stops_the_calibration_at_once(runs):
    code, report, err, path = runs['travel_limit']
    assert code == 1
    assert 'travel_rad' in report['stopped'] and 'encoders' in report['stopped']
    assert 'torque zero, drive disabled' in err
    assert not os.path.exists(path)


def test_the_figures_are_written(runs):
    names = sorted(os.listdir(runs['plot_dir']))
    assert names == ['calibration_backlash.png', 'calibration_friction.png',
                     'calibration_inertia.png']
    for name in names:
        with open(runs['plot_dir'] / name, 'rb') as handle:
            assert handle.read(8) == b'\x89PNG\r\n\x1a\n'


def _free_motion(files, plant):
    ctrl = joint_parameters(load_file(*files).sections).control
    run = simulate(ctrl, plant, Scenario(), point_to_point(0.5, 2.5, 0.0, 1.0), 3.5)
    error = run['theta_cmd_rad'] - run['theta_l_rad']
    return (float(np.sqrt(np.mean(error ** 2))),
            float(np.sqrt(np.mean(run['tau_ext_hat_nm'] ** 2))))


@pytest.mark.parametrize('name', list(PLANTS))
def test_the_written_file_tracks_at_least_as_well_as_the_defaults(runs, name):
    """At the node's 1 ms: the file's values only enter the estimate τ̂ext (friction, Jl),
    so tracking is equal to 0.1 %, and the phantom τ̂ext of free motion is smaller."""
    path = runs[name][3]
    plant = PlantParams(**PLANTS[name])
    rmse_default, ext_default = _free_motion([CONTROLLER_YAML], plant)
    rmse_file, ext_file = _free_motion([CONTROLLER_YAML, path], plant)
    assert rmse_file <= 1.001 * rmse_default, (rmse_file, rmse_default)
    assert ext_file < ext_default, (ext_file, ext_default)


def test_the_file_is_a_ros_parameter_file_for_any_node_name(runs):
    config = load_file(CONTROLLER_YAML, runs['jl_half'][3])
    control = config.sections['control']
    assert control['jl_kgm2'] == pytest.approx(0.00515, rel=TOLERANCE)
    assert config.scalars['autostart'] is True  # the controller's own file still counts
    with open(runs['jl_half'][3], encoding='utf-8') as handle:
        text = handle.read()
    assert '/**:' in text and 'ros__parameters' in text and '# Measured' in text


def test_text_report_shows_each_value_with_its_spread(tmp_path):
    out = tmp_path / 'c.yaml'
    done = subprocess.run(
        [CALIBRATE, '--virtual', '--quiet', '--out',
         str(out), '--set', 'plant.encoder_direction_l=-1'],
        capture_output=True, text=True, timeout=300)
    assert done.returncode == 1
    assert 'encoders: NOT OK' in done.stdout and 'encoder.direction_l' in done.stdout
    assert 'STOPPED' in done.stdout and 'Traceback' not in done.stderr


@pytest.mark.parametrize('args, named', [
    (['--set', 'calibrate.friction_points=1'], 'calibrate.friction_points'),
    (['--set', 'calibrate.nosuch=1'], 'calibrate.nosuch'),
    (['--set', 'plant.encoder_direction_l=0'], 'encoder_direction_l'),
    (['--params-file', '/nonexistent.yaml'], '/nonexistent.yaml'),
    (['--params-file', '{malformed}'], '{malformed} is not valid YAML'),
    (['--interface', 'nosuch', '--channel', 'x'], "CAN interface 'nosuch'"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, args, named):
    malformed = tmp_path / 'malformed.yaml'
    malformed.write_text('controller:\n  ros__parameters:\n    loop: [unclosed\n')
    args = [a.format(malformed=malformed) for a in args]
    named = named.format(malformed=malformed)
    done = subprocess.run([CALIBRATE, '--virtual',
                           *args], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and named in lines[0], done.stderr
