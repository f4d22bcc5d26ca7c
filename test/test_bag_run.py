"""load_run: series by label, missing labels, bags without the needed topics."""

import math
import os
import shutil

import numpy as np
import pytest

from test_bag_writer import CS_LABELS, T0_NS, labelled_bytes, write_run_bag
from tsic_ros.bag.run import load_run
from tsic_ros.bag.writer import BagWriter
from tsic_ros.exceptions import BagError


def test_load_run_series_by_label(tmp_path):
    bag = tmp_path / 'labels'
    # Labels in another order than the contract's: values are found by name.
    order = list(reversed(CS_LABELS))
    facts = write_run_bag(bag, n=2000, label_order=order)
    run = load_run(bag)
    cs = run['controller_state']
    t = (cs['t_ns'] - T0_NS) * 1e-9
    assert np.allclose(cs['theta_cmd_rad'], 0.5 * t)
    assert np.allclose(cs['theta_cmd_rad'] - cs['theta_l_rad'], facts['tracking_offset_rad'])
    assert np.allclose(cs['theta_m_rad'], 75.8 * cs['theta_l_rad'])
    assert run['torque_sensor']['tau_nm'].max() == pytest.approx(facts['peak_nm'])
    assert 'tau_contact_nm' in run['ground_truth']
    assert run.counts['/tsic/controller_state'] == 2000
    assert run.message_count == 8000 and run.truncated == []


def test_load_run_missing_label_is_nan(tmp_path):
    bag = tmp_path / 'partial'
    with BagWriter(bag) as writer:
        writer.add_topic('/tsic/controller_state', 'sensor_msgs/msg/JointState')
        writer.write('/tsic/controller_state', labelled_bytes(T0_NS, ['Kf'], [1.0]), 1)
        writer.write('/tsic/controller_state',
                     labelled_bytes(T0_NS + 1, ['Kf', 'theta_l_rad'], [2.0, 0.5]), 2)
        writer.write('/tsic/controller_state', labelled_bytes(T0_NS + 2, ['Kf'], [3.0]), 3)
    cs = load_run(bag)['controller_state']
    assert list(cs['Kf']) == [1.0, 2.0, 3.0]
    assert math.isnan(cs['theta_l_rad'][0]) and cs['theta_l_rad'][1] == 0.5
    assert math.isnan(cs['theta_l_rad'][2])


def test_load_run_errors(tmp_path):
    empty = tmp_path / 'empty'
    with BagWriter(empty) as writer:
        writer.add_topic('/tsic/controller_state', 'sensor_msgs/msg/JointState')
    with pytest.raises(BagError, match='empty bag'):
        load_run(empty)
    sensor_only = tmp_path / 'sensor_only'
    write_run_bag(sensor_only, n=10, topics=('torque_sensor',))
    with pytest.raises(BagError, match='/tsic/controller_state'):
        load_run(sensor_only)
    # The same without a summary (cut short): found out by streaming.
    cut = tmp_path / 'cut'
    shutil.copytree(sensor_only, cut)
    data = (cut / 'sensor_only_0.mcap').read_bytes()
    (cut / 'sensor_only_0.mcap').write_bytes(data[:-30])
    os.remove(cut / 'metadata.yaml')
    with pytest.raises(BagError, match='/tsic/controller_state'):
        load_run(cut)
