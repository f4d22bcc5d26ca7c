"""tsic-analyze: table, JSON, plots, compare; bad inputs give one line and exit 2."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from test_bag_writer import write_run_bag
from tsic_ros.analysis.analyze_cli import main
from tsic_ros.bag.writer import BagWriter

EXE = Path(sys.executable).with_name('tsic-analyze')


@pytest.fixture(scope='module')
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp('runs')
    a, b = root / 'baseline', root / 'compensated'
    facts = write_run_bag(a, n=2500, peak_nm=3.0)
    write_run_bag(b, n=2500, peak_nm=2.7, tracking_offset_rad=0.003)
    return a, b, facts


def _one_line_error(capsys, code):
    out, err = capsys.readouterr()
    assert code == 2
    assert out == ''
    assert err.count('\n') == 1 and err.startswith('tsic-analyze')
    assert 'Traceback' not in err
    return err


def test_table(runs, capsys):
    a, _, _ = runs
    assert main([str(a)]) == 0
    out = capsys.readouterr().out
    assert 'tracking RMSE' in out and '0.001 rad' in out
    assert 'peak |torque sensor|' in out and '3 Nm' in out
    assert '(ground truth)' in out
    assert '/tsic/controller_state' in out


def test_json(runs, capsys):
    a, _, facts = runs
    assert main([str(a), '--json']) == 0
    result = json.loads(capsys.readouterr().out)
    assert result['tracking_rmse_rad'] == pytest.approx(facts['tracking_offset_rad'])
    assert result['peak_sensor_torque_nm'] == pytest.approx(3.0)
    assert result['peak_estimate_torque_nm'] == pytest.approx(2.7)
    assert result['contact_onset_source'] == 'ground_truth'
    assert result['contact_onset_s'] == pytest.approx(facts['contact_s'], abs=2e-3)
    assert result['detection_latency_s'] == pytest.approx(0.05, abs=2e-3)
    assert result['kf_min'] == pytest.approx(0.01) and result['kf_max'] == pytest.approx(1.0)
    assert result['message_counts']['/tsic/controller_state'] == 2500
    assert result['truncated_files'] == []


def test_plots(runs, tmp_path, capsys):
    a, _, _ = runs
    out_dir = tmp_path / 'fig'
    assert main([str(a), '--plot', str(out_dir), '--ratio', '50']) == 0
    out = capsys.readouterr().out
    written = [line.split(' ', 1)[1] for line in out.splitlines() if line.startswith('wrote ')]
    assert sorted(os.path.basename(p) for p in written) == [
        'fig10_angle_kf.png', 'fig12_torque.png', 'fig13_angle_kf_ate.png']
    for path in written:
        assert Path(path).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_compare(runs, tmp_path, capsys):
    a, b, _ = runs
    assert main(['compare', str(a), str(b), '--json', '--plot', str(tmp_path)]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result['contact_force_reduction_pct'] == pytest.approx(10.0)
    assert result['angle_rms_difference_rad'] == pytest.approx(0.002, rel=1e-3)
    assert result['baseline']['peak_sensor_torque_nm'] == pytest.approx(3.0)
    assert len(result['plots']) == 2 and all(os.path.exists(p) for p in result['plots'])
    assert main(['compare', str(a), str(b)]) == 0
    assert 'contact-force reduction' in capsys.readouterr().out


def test_missing_path(tmp_path, capsys):
    err = _one_line_error(capsys, main([str(tmp_path / 'no_such_bag')]))
    assert 'no_such_bag' in err and 'no such file' in err


def test_not_mcap(tmp_path, capsys):
    path = tmp_path / 'notes.mcap'
    path.write_text('definitely not MCAP\n')
    err = _one_line_error(capsys, main([str(path)]))
    assert str(path) in err and 'not an MCAP file' in err


def test_bag_without_needed_topics(tmp_path, capsys):
    bag = tmp_path / 'sensor_only'
    write_run_bag(bag, n=20, topics=('torque_sensor',))
    err = _one_line_error(capsys, main([str(bag)]))
    assert '/tsic/controller_state' in err and str(bag) in err
    # compare also needs the torque sensor
    no_sensor = tmp_path / 'no_sensor'
    write_run_bag(no_sensor, n=20, topics=('controller_state',))
    err = _one_line_error(capsys, main(['compare', str(no_sensor), str(no_sensor)]))
    assert '/tsic/torque_sensor' in err


def test_empty_bag_and_empty_dir(tmp_path, capsys):
    bag = tmp_path / 'empty'
    with BagWriter(bag) as writer:
        writer.add_topic('/tsic/controller_state', 'sensor_msgs/msg/JointState')
    err = _one_line_error(capsys, main([str(bag)]))
    assert 'empty bag' in err
    (tmp_path / 'nothing').mkdir()
    err = _one_line_error(capsys, main([str(tmp_path / 'nothing')]))
    assert 'no .mcap file' in err


def test_usage_errors(capsys):
    _one_line_error(capsys, main([]))
    _one_line_error(capsys, main(['compare', 'only_one']))
    _one_line_error(capsys, main(['x', '--ratio', 'abc']))


def test_truncated_bag_is_analysed(runs, tmp_path, capsys):
    a, _, _ = runs
    cut = tmp_path / 'cut.mcap'
    data = (a / 'baseline_0.mcap').read_bytes()
    cut.write_bytes(data[:len(data) * 2 // 3])
    assert main([str(cut), '--json']) == 0
    result = json.loads(capsys.readouterr().out)
    assert result['truncated_files'] == [str(cut)]
    assert 0 < result['message_counts']['/tsic/controller_state'] < 2500


def test_console_command_bad_input_has_no_traceback(tmp_path):
    assert EXE.exists(), f'{EXE} is missing: run make setup'
    for argv in ([str(tmp_path / 'missing')], ['compare', str(tmp_path), str(tmp_path)]):
        proc = subprocess.run([str(EXE), *argv], capture_output=True, text=True, timeout=120)
        assert proc.returncode == 2
        assert proc.stdout == ''
        assert proc.stderr.count('\n') == 1 and 'Traceback' not in proc.stderr
