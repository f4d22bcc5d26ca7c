"""`tsic-experiment`: JSON output, figures, and one-line errors for bad configuration."""

import json

import pytest

from tsic_ros.sim.experiment_cli import main

QUICK = ['--set', 'experiment.friction_points=2', '--set', 'experiment.friction_hold_s=0.2',
         '--set', 'experiment.jobs=1']


def test_friction_json_has_the_issue_fields(capsys, tmp_path):
    assert main(['friction', '--json', '--plot', str(tmp_path)] + QUICK) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out['true']) == set(out['identified']) == {'Dv', 'tau_fc'}
    assert len(out['points']) == 4 and all(len(p) == 2 for p in out['points'])
    assert (tmp_path / 'fig04_friction.png').stat().st_size > 1000


@pytest.mark.parametrize('args, words', [
    (['--set', 'controller.bogus=1'], 'controller.bogus'),
    (['--set', 'plant.ks_nm_rad=-5'], 'plant.ks_nm_rad'),
    (['--set', 'nosection.key=1'], 'nosection'),
    (['--set', 'controller.kp'], 'section.key=value'),
    (['--config', '/nonexistent/tsic.yaml'], '/nonexistent/tsic.yaml'),
])
def test_bad_configuration_is_one_line_and_exit_2(capsys, args, words):
    assert main(['contact'] + args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err
    assert 'Traceback' not in err
