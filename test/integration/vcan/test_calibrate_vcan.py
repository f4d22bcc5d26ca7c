"""tsic-calibrate over a real SocketCAN vcan0 (run by test/vcan_vm/run.py; issue 12).

The command users run, `tsic-calibrate --virtual --interface socketcan --channel vcan0`:
the virtual plant answers in the same process, but every frame goes through the kernel's
CAN stack. The three plants of the host test (test/test_calibrate.py) and a reversed
encoder run at once, each on a bus of its own (vcan0..vcan3, made by the runner): each
calibration is a SYNC master, and a bus has one (SYNC is broadcast, not offset by the node
id). In the guest Python is ~17x slower: a shorter plan
(fewer and shorter moves at 500 Hz, the same steps and code) keeps it to a few minutes.
"""

import json
import os
import subprocess
import sys

import pytest

# The installed command, as users run it.
CALIBRATE = os.path.join(os.path.dirname(sys.executable), 'tsic-calibrate')
PLANTS = {
    'default': ['--channel', 'vcan0'],
    'backlash_x2': ['--channel', 'vcan1', '--set', 'plant.backlash_arcmin=40.0',
                    '--set', 'plant.encoder_offset_l_counts=-777'],
    'jl_half': ['--channel', 'vcan2', '--set', 'plant.jl_kgm2=0.00515'],
    'reversed': ['--channel', 'vcan3', '--set', 'plant.encoder_direction_l=-1'],
}
# 500 Hz (the node's default is 1 kHz) halves the cycles: 8 000 a plant, ~3 min for all
# four in the guest; the values stay within 2 % (checked on the host).
QUICK = ['--set', 'loop.rate_hz=500', '--set', 'calibrate.encoder_move_s=1.0',
         '--set', 'calibrate.backlash_passes=4',
         '--set', 'calibrate.backlash_pass_s=0.6', '--set', 'calibrate.friction_points=4',
         '--set', 'calibrate.smooth_points=1', '--set', 'calibrate.friction_ramp_s=0.15',
         '--set', 'calibrate.friction_hold_s=0.3', '--set', 'calibrate.inertia_periods=2',
         '--set', 'calibrate.settle_s=0.05']
TIMEOUT_S = 900.0


@pytest.fixture(scope='module')
def reports(tmp_path_factory):
    folder = tmp_path_factory.mktemp('calibrate_vcan')
    procs = {name: subprocess.Popen(
        [CALIBRATE, '--virtual', '--interface', 'socketcan', '--json', '--quiet', '--out',
         str(folder / f'{name}.yaml'), *QUICK, *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for name, extra in PLANTS.items()}
    out = {}
    for name, proc in procs.items():
        stdout, stderr = proc.communicate(timeout=TIMEOUT_S)
        out[name] = (proc.returncode, json.loads(stdout), stderr)
    return out


@pytest.mark.parametrize('name', ['default', 'backlash_x2', 'jl_half'])
def test_calibration_over_vcan_is_within_10_percent(reports, name):
    code, report, stderr = reports[name]
    assert code == 0, stderr
    truth = report['truth']
    for key in ('backlash_rad', 'dv_nms_rad', 'tau_fc_nm', 'jl_kgm2'):
        value = report[key]['value']
        assert abs(value - truth[key]) <= 0.10 * truth[key], (key, value, truth[key])
    assert abs(report['encoder_offset_counts'] - truth['encoder_offset_counts']) <= 1
    print(name, {k: report[k]['value'] for k in ('backlash_rad', 'dv_nms_rad', 'tau_fc_nm',
                                                   'jl_kgm2')}, report['cycles'], 'cycles')


def test_a_reversed_encoder_over_vcan_is_reported(reports):
    code, report, stderr = reports['reversed']
    assert code == 1
    assert not report['encoder_ok']
    assert any('encoder.direction_l' in p for p in report['encoder_problems'])
    assert 'torque zero' in stderr
