"""Metrics on analytic series."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tsic_ros.analysis import metrics as m

T0 = 1_700_000_000 * 10**9


def _t_ns(t_s):
    return T0 + np.round(np.asarray(t_s) * 1e9).astype(np.int64)


def _run(t, cmd, theta, kf, sensor=None, estimate=None, contact=None, theta_m=None):
    run = {'controller_state': {'t_ns': _t_ns(t), 'theta_cmd_rad': cmd, 'theta_l_rad': theta,
                                'Kf': kf}}
    if theta_m is not None:
        run['controller_state']['theta_m_rad'] = theta_m
    if sensor is not None:
        run['torque_sensor'] = {'t_ns': _t_ns(t), 'tau_nm': sensor}
    if estimate is not None:
        run['external_torque'] = {'t_ns': _t_ns(t), 'tau_nm': estimate}
    if contact is not None:
        run['ground_truth'] = {'t_ns': _t_ns(t), 'tau_contact_nm': contact}
    return run


def test_rmse_of_a_sine_and_a_constant():
    t = np.linspace(0, 1, 10001)[:-1]
    assert m.rmse(2.0 * np.sin(2 * np.pi * 5 * t)) == pytest.approx(2.0 / math.sqrt(2), 1e-6)
    assert m.rmse(np.full(7, -0.3)) == pytest.approx(0.3)
    assert m.rmse([]) is None and m.peak_abs([]) is None


@settings(deadline=None)  # shared, loaded machines: timing says nothing here
@given(st.lists(st.floats(-1e3, 1e3), min_size=1, max_size=50), st.floats(0.01, 100))
def test_rmse_scales_and_bounds(values, k):
    x = np.array(values)
    assert m.rmse(k * x) == pytest.approx(k * m.rmse(x), rel=1e-9, abs=1e-9)
    assert m.rmse(x) <= m.peak_abs(x) + 1e-9


def test_tracking_errors():
    t = np.linspace(0, 2, 2001)
    cmd = np.sin(t)
    rms, peak = m.tracking_errors(cmd, cmd - 0.01 * np.sign(np.cos(3 * t)))
    assert rms == pytest.approx(0.01) and peak == pytest.approx(0.01)
    rms, peak = m.tracking_errors(cmd, cmd + 0.002 * np.sin(2 * np.pi * t))
    assert rms == pytest.approx(0.002 / math.sqrt(2), rel=1e-3)
    assert peak == pytest.approx(0.002, rel=1e-3)


def test_transmission_error():
    assert m.transmission_error([75.8, 0.0], [0.99, 0.0]) == pytest.approx([0.01, 0.0])
    assert m.transmission_error([10.0], [1.0], ratio=10) == pytest.approx([0.0])


def test_match_by_stamp_exact_and_nearest():
    ta = np.array([0, 10, 20, 30, 40])
    tb = np.array([10, 20, 30, 99])
    t, a, b = m.match_by_stamp(ta, [0., 1., 2., 3., 4.], tb, [1., 2., 3., 9.])
    assert list(t) == [10, 20, 30] and list(a) == [1, 2, 3] and list(b) == [1, 2, 3]
    t, a, b = m.match_by_stamp(ta + 2, [0., 1., 2., 3., 4.], tb, [1., 2., 3., 9.])
    assert list(a) == [1, 2, 3]  # 2 ns off, within half a period (tolerance 10 ns)
    t, a, b = m.match_by_stamp(ta, [0.] * 5, [], [])
    assert t.size == 0


def test_contact_onset_sensor_threshold_and_ground_truth():
    t = np.arange(0, 3, 0.001)
    sensor = np.where(t >= 1.0, 2.0 * (t - 1.0), 0.0)  # crosses 0.5 Nm at t = 1.25 s
    onset, source = m.contact_onset(t, sensor, 0.5)
    assert source == 'sensor' and onset == pytest.approx(1.251, abs=1e-3)
    contact = np.where(t >= 1.1, 1.0, 0.0)
    onset, source = m.contact_onset(t, sensor, 0.5, t, contact)
    assert source == 'ground_truth' and onset == pytest.approx(1.1, abs=1e-6)
    assert m.contact_onset(t, np.zeros_like(t)) == (None, 'sensor')
    assert m.contact_onset() == (None, None)
    # Negative torque counts by magnitude.
    assert m.contact_onset(t, -sensor, 0.5)[0] == pytest.approx(1.251, abs=1e-3)


def test_detection_latency():
    t = np.arange(0, 4, 0.001)
    kf = np.where(t >= 2.3, 0.02, 1.0)
    out = m.detection_latency(t, kf, 2.0)
    assert out['kf_free'] == 1.0 and out['kf_min'] == 0.02
    assert out['kf_threshold'] == pytest.approx(0.51)
    assert out['latency_s'] == pytest.approx(0.3, abs=1e-9)
    # Kf ramps down linearly from 2.0 s to 2.2 s: half way at 2.1 s.
    ramp = np.clip(1.0 - (t - 2.0) / 0.2, 0.0, 1.0)
    assert m.detection_latency(t, ramp, 2.0)['latency_s'] == pytest.approx(0.1, abs=2e-3)
    # Detected before the sensor's onset: negative latency.
    assert m.detection_latency(t, kf, 2.5)['latency_s'] == pytest.approx(-0.2, abs=1e-9)
    # No contact, or a fixed gain: nothing to time.
    assert m.detection_latency(t, kf, None)['latency_s'] is None
    assert m.detection_latency(t, np.ones_like(t), 2.0)['latency_s'] is None


def test_run_metrics_analytic_run():
    t = np.arange(0, 3, 0.001)
    cmd = 0.5 * t
    theta = cmd - 0.003
    sensor = np.where(t >= 1.0, np.minimum(4.0, 20.0 * (t - 1.0)), 0.0)
    estimate = 0.9 * sensor
    kf = np.where(t >= 1.05, 0.01, 1.0)
    run = _run(t, cmd, theta, kf, sensor, estimate, contact=np.where(t >= 1.0, sensor, 0.0))
    out = m.run_metrics(run)
    assert out['tracking_rmse_rad'] == pytest.approx(0.003)
    assert out['tracking_max_error_rad'] == pytest.approx(0.003)
    assert out['peak_sensor_torque_nm'] == pytest.approx(4.0)
    assert out['peak_estimate_torque_nm'] == pytest.approx(3.6)
    assert out['estimation_error_rmse_nm'] == pytest.approx(m.rmse(0.1 * sensor))
    assert out['estimation_matched_samples'] == t.size
    assert out['contact_onset_source'] == 'ground_truth'
    assert out['contact_onset_s'] == pytest.approx(1.001, abs=1e-6)  # first tau > 0
    assert out['detection_latency_s'] == pytest.approx(0.049, abs=1e-6)
    assert out['kf_min'] == 0.01 and out['kf_max'] == 1.0 and out['kf_free'] == 1.0
    assert out['time_span_s'] == pytest.approx(2.999)


def test_run_metrics_without_optional_topics():
    t = np.arange(0, 1, 0.01)
    out = m.run_metrics(_run(t, t, t, np.ones_like(t)))
    assert out['tracking_rmse_rad'] == 0.0
    for key in ('peak_sensor_torque_nm', 'peak_estimate_torque_nm',
                'estimation_error_rmse_nm', 'contact_onset_s', 'detection_latency_s'):
        assert out[key] is None, key
    # The controller's own tau_ext_nm stands in for a missing /tsic/external_torque.
    run = _run(t, t, t, np.ones_like(t))
    run['controller_state']['tau_ext_nm'] = -2.0 * t
    assert m.run_metrics(run)['peak_estimate_torque_nm'] == pytest.approx(1.98)


def test_compare_reduction_and_angle_difference():
    t = np.arange(0, 3, 0.001)
    cmd = np.where(t >= 0.5, 0.5 * (t - 0.5), 0.0)
    sensor = np.where(t > 1.5, 5.0, 0.0)
    run_a = _run(t, cmd, cmd - 0.001, np.ones_like(t), sensor)
    run_b = _run(t, cmd, cmd - 0.003, np.ones_like(t), 0.9 * sensor)
    out = m.compare(run_a, run_b)
    assert out['contact_force_reduction_pct'] == pytest.approx(10.0)
    assert out['angle_rms_difference_rad'] == pytest.approx(0.002, rel=1e-6)
    assert out['common_time_span_s'] == pytest.approx(2.999, abs=2e-3)
    assert out['baseline']['peak_sensor_torque_nm'] == 5.0


def test_compare_aligns_runs_at_motion_start():
    """B's recording started 0.7 s earlier: the responses still line up."""
    t = np.arange(0, 3, 0.001)
    cmd = np.where(t >= 0.5, np.sin(t - 0.5), 0.0)
    run_a = _run(t, cmd, cmd, np.ones_like(t))
    cmd_b = np.where(t >= 1.2, np.sin(t - 1.2), 0.0)
    run_b = _run(t, cmd_b, cmd_b, np.ones_like(t))
    diff, span = m.angle_rms_difference(run_a, run_b)
    assert diff == pytest.approx(0.0, abs=1e-6)
    assert span == pytest.approx(2.3, abs=2e-3)  # overlap from -0.5 s (A) to 1.8 s (B)


@settings(deadline=None)
@given(st.floats(0.1, 100), st.floats(0.0, 100))
def test_reduction_percent(a, b):
    assert m.reduction_percent(a, b) == pytest.approx((a - b) / a * 100)
    assert m.reduction_percent(a, a) == 0.0
    assert m.reduction_percent(0.0, b) is None and m.reduction_percent(None, b) is None


def test_common_resample():
    ta = np.linspace(0, 1, 11)
    tb = np.linspace(0.5, 2, 31)
    t, xa, xb = m.common_resample(ta, 2 * ta, tb, 3 * tb)
    assert t[0] == 0.5 and t[-1] == pytest.approx(1.0)
    assert np.allclose(xa, 2 * t) and np.allclose(xb, 3 * t)
    assert m.common_resample(ta, ta, tb + 5, tb)[0].size == 0
