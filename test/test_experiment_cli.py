"""`tsic-experiment`: JSON output, figures, and one-line errors for bad configuration."""

import json
import os

import pytest

from tsic_ros.config import package_share_dir
from tsic_ros.sim.experiment_cli import main

NODE_FILES = ['--config', os.path.join(package_share_dir(), 'config', 'controller.yaml'),
              '--config', os.path.join(package_share_dir(), 'config', 'plant.yaml')]

QUICK = ['--set', 'experiment.friction_points=2', '--set', 'experiment.friction_hold_s=0.2',
         '--set', 'experiment.jobs=1']


def test_friction_json_has_the_issue_fields(capsys, tmp_path):
    assert main(['friction', '--json', '--plot', str(tmp_path)] + QUICK) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out['true']) == set(out['identified']) == {'Dv', 'tau_fc'}
    assert len(out['points']) == 4 and all(len(p) == 2 for p in out['points'])
    assert (tmp_path / 'fig04_friction.png').stat().st_size > 1000


def test_rest_json_has_the_issue_fields(capsys, tmp_path):
    quick = ['--set', 'loop.rate_hz=1000', '--set', 'experiment.rest_hold_s=6',
             '--set', 'experiment.rest_window_s=3']
    assert main(['rest', '--json', '--plot', str(tmp_path)] + quick) == 0
    out = json.loads(capsys.readouterr().out)
    keys = {'load_p2p_rad', 'motor_p2p_rad', 'static_error_rad', 'period_s'}
    assert out['default'] == 'dual_hold' and 'paper' in out['laws']
    for law in out['laws'].values():
        assert set(law) == keys | {'gravity'} and set(law['gravity']) == keys
    assert out['laws']['paper']['period_s'] > 0.0
    assert out['laws']['dual_hold']['period_s'] is None
    assert (tmp_path / 'rest.png').stat().st_size > 1000


def test_stability_json_has_the_issue_fields(capsys, monkeypatch, stability_at_defaults):
    """The CLI's JSON of the analysis; the analysis ran once for the session (the same
    defaults), and test_stability checks its content."""
    from tsic_ros.sim import experiments

    monkeypatch.setitem(experiments.EXPERIMENTS, 'stability', lambda s: stability_at_defaults)
    assert main(['stability', '--json']) == 0
    out = json.loads(capsys.readouterr().out)
    df = out['describing_function']
    assert df['paper']['predicted']['period_s'] > 0.0 and 'amplitude_rad' in \
        df['paper']['simulated']
    assert df['dual_hold'] == dict(df['dual_hold'], predicted=None, simulated=None)
    checks = out['linear']['checks']
    assert out['linear']['boundary_jc_over_jn'] and len(checks) >= 6
    for check in checks:
        assert {'jc_over_jn', 'delay_cycles', 'predicted_stable', 'simulated_stable'} \
            <= set(check)


@pytest.mark.parametrize('args, words', [
    (['--set', 'control.bogus=1'], 'control.bogus'),
    (['--set', 'plant.ks_nm_rad=-5'], 'plant.ks_nm_rad'),
    (['--set', 'nosection.key=1'], 'nosection'),
    (['--set', 'control.kp'], 'section.key=value'),
    (['--config', '/nonexistent/tsic.yaml'], '/nonexistent/tsic.yaml'),
    (['--set', 'controller.kp=1'], 'controller'),
    (['--set', 'drive.tau_m_max_nm=0'], 'drive.tau_m_max_nm'),
    (['--set', 'loop.rate_hz=1000', '--set', 'control.ts_s=1e-4'], 'loop.rate_hz'),
])
def test_bad_configuration_is_one_line_and_exit_2(capsys, args, words):
    assert main(['contact'] + args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err
    assert 'Traceback' not in err


def test_bad_yaml_is_one_line_and_exit_2(capsys, tmp_path):
    path = tmp_path / 'broken.yaml'
    path.write_text('control: {kp: [1, 2\n', encoding='utf-8')
    assert main(['friction', '--config', str(path)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and 'broken.yaml' in err


def test_unknown_section_in_a_file_is_an_error(capsys, tmp_path):
    path = tmp_path / 'typo.yaml'
    path.write_text('contol: {kp: 120.0}\n', encoding='utf-8')
    assert main(['friction', '--config', str(path)] + QUICK) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "'contol'" in err


def test_the_nodes_files_replay_and_the_unused_parts_are_noted(capsys):
    assert main(['friction', '--json', '--verbose'] + NODE_FILES + QUICK) == 0
    captured = capsys.readouterr()
    out = json.loads(captured.out)
    assert len(out['points']) == 4
    notes = captured.err.strip().splitlines()
    assert len(notes) == 1 and notes[0].startswith('tsic-experiment: note: ')
    for word in ('can', 'encoder', 'drive', 'loop.mode', 'loop.realtime', 'autostart',
                 'joint_name', 'rate_hz', 'publish_every'):
        assert word in notes[0]
    # rate_hz of the loop is used (it sets Ts), so only the plant node's scalar is noted.
    assert 'loop.rate_hz' not in notes[0]


def test_set_beats_the_files_and_no_note_without_verbose(capsys, tmp_path):
    path = tmp_path / 'fast.yaml'
    path.write_text('loop: {rate_hz: 2000.0}\nexperiment: {friction_points: 3}\n',
                    encoding='utf-8')
    args = ['friction', '--json'] + NODE_FILES + ['--config', str(path)] + QUICK
    assert main(args) == 0
    captured = capsys.readouterr()
    # A plain file after the node files merges in; --set friction_points=2 beats its 3.
    assert len(json.loads(captured.out)['points']) == 4 and captured.err == ''


def test_nothing_to_note_prints_nothing(capsys):
    assert main(['friction', '--json', '--verbose'] + QUICK) == 0
    assert capsys.readouterr().err == ''
