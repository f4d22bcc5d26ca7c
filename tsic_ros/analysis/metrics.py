"""Metrics of a recorded run: pure functions over numpy arrays (no ROS, no files).

Units: angles rad, torques Nm (load side), times s unless a name ends in `_ns`
(integer nanoseconds, used for exact stamp matching). A run's series are the dict of
arrays that :func:`tsic_ros.bag.run.load_run` returns:

- `controller_state`: `t_ns` and one array per label (`theta_cmd_rad`, `theta_l_rad`,
  `theta_m_rad`, `Kf`, `tau_ext_nm`, ...),
- `torque_sensor`, `external_torque`: `t_ns`, `tau_nm` (wrench.torque.z),
- `ground_truth`: `t_ns` and one array per label (`tau_contact_nm`, `tau_s_nm`, ...),
- `joint_states`: `t_ns`, `position`, `velocity`, `effort`.

Missing series (or labels) make the metrics that need them None, never an error.
"""

import math

import numpy as np

DEFAULT_ONSET_THRESHOLD_NM = 0.5
DEFAULT_KF_FRACTION = 0.5
DEFAULT_RATIO = 75.8

# The fields of each series that run_metrics and compare read (besides t_ns): what a
# reader needs to keep of a long run (load_run(fields=RUN_FIELDS)).
RUN_FIELDS = {
    'controller_state': ('theta_cmd_rad', 'theta_l_rad', 'Kf', 'tau_ext_nm'),
    'torque_sensor': ('tau_nm',),
    'external_torque': ('tau_nm',),
    'ground_truth': ('tau_contact_nm',),
    'joint_states': (),
}

# match_by_stamp works through this many samples at a time (bounds its temporaries).
_MATCH_BLOCK = 1 << 18


def _arr(x):
    return np.asarray(x, dtype=float)


def _finite(value):
    """A float for JSON, or None for missing / NaN / inf."""
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def rmse(x):
    """Root mean square of x (None for an empty array)."""
    x = _arr(x)
    if x.size == 0:
        return None
    return float(np.sqrt(np.mean(x * x)))


def peak_abs(x):
    """max |x| (None for an empty array)."""
    x = _arr(x)
    if x.size == 0:
        return None
    return float(np.max(np.abs(x)))


def tracking_errors(theta_cmd, theta_l):
    """(RMSE, max |error|) of the command minus the load angle, rad."""
    err = _arr(theta_cmd) - _arr(theta_l)
    if err.size == 0:
        return None, None
    return rmse(err), peak_abs(err)


def transmission_error(theta_m, theta_l, ratio=DEFAULT_RATIO):
    """Angular transmission error θm/n − θl, rad (load side)."""
    return _arr(theta_m) / float(ratio) - _arr(theta_l)


def _is_sorted(x):
    return x.size < 2 or bool(np.all(x[1:] >= x[:-1]))


def match_by_stamp(ta_ns, a, tb_ns, b, tolerance_ns=None):
    """Pair samples of two series by stamp: for each b sample, the a sample nearest in time.

    Pairs further apart than `tolerance_ns` are dropped; the default tolerance is half the
    median sample period of b (equal stamps always match).

    :returns: (t_ns, a_matched, b_matched) arrays.
    """
    parts = list(_match_parts(ta_ns, a, tb_ns, b, tolerance_ns))
    if not parts:
        empty = np.empty(0)
        return np.empty(0, dtype=np.int64), empty, empty
    return tuple(np.concatenate(columns) for columns in zip(*parts))


def _match_parts(ta_ns, a, tb_ns, b, tolerance_ns=None):
    """match_by_stamp's (t_ns, a_matched, b_matched), yielded for one block of b at a time
    (the pairing is elementwise: the same result with temporaries of one block's size)."""
    ta = np.asarray(ta_ns, dtype=np.int64)
    tb = np.asarray(tb_ns, dtype=np.int64)
    a = _arr(a)
    b = _arr(b)
    if ta.size == 0 or tb.size == 0:
        return
    if not _is_sorted(ta):  # (sorting a sorted series would change nothing but memory)
        order = np.argsort(ta, kind='stable')
        ta, a = ta[order], a[order]
    if tolerance_ns is None:
        tb_sorted = tb if _is_sorted(tb) else np.sort(tb)
        tolerance_ns = int(np.median(np.diff(tb_sorted)) // 2) if tb.size > 1 else 0
    for start in range(0, tb.size, _MATCH_BLOCK):
        part = slice(start, start + _MATCH_BLOCK)
        t = tb[part]
        idx = np.searchsorted(ta, t)
        lo = np.clip(idx - 1, 0, ta.size - 1)
        hi = np.clip(idx, 0, ta.size - 1)
        nearest = np.where(np.abs(ta[lo] - t) <= np.abs(ta[hi] - t), lo, hi)
        keep = np.abs(ta[nearest] - t) <= tolerance_ns
        yield t[keep], a[nearest[keep]], b[part][keep]


def first_time_above(t, x, threshold):
    """First t where x > threshold, or None."""
    x = _arr(x)
    hits = np.flatnonzero(x > threshold)
    if hits.size == 0:
        return None
    return float(_arr(t)[hits[0]])


def contact_onset(t_sensor=None, tau_sensor=None, threshold=DEFAULT_ONSET_THRESHOLD_NM,
                  t_truth=None, tau_contact=None):
    """Time of first contact and how it was found.

    Ground truth (first `tau_contact_nm` > 0) when given, else the first time the torque
    sensor's |reading| exceeds `threshold` (Nm).

    :returns: (t_onset or None, 'ground_truth' | 'sensor' | None).
    """
    if t_truth is not None and tau_contact is not None and len(t_truth):
        return first_time_above(t_truth, tau_contact, 0.0), 'ground_truth'
    if t_sensor is not None and tau_sensor is not None and len(t_sensor):
        return first_time_above(t_sensor, np.abs(_arr(tau_sensor)), threshold), 'sensor'
    return None, None


def detection_latency(t, kf, t_onset, fraction=DEFAULT_KF_FRACTION):
    """How long after contact onset the gain Kf dropped.

    Kf's free-motion value is its median before onset (its first value if none), its
    minimum the run's; detection is the Kf sample that crosses below
    `free − fraction·(free − min)` at or around onset: if Kf is already below at onset the
    crossing before it counts, so a negative latency means detected before the onset.

    :returns: dict with latency_s (None: no contact or no drop), t_detect_s, kf_free,
        kf_min, kf_threshold.
    """
    t = _arr(t)
    kf = _arr(kf)
    out = {'latency_s': None, 't_detect_s': None, 'kf_free': None, 'kf_min': None,
           'kf_threshold': None}
    if kf.size == 0:
        return out
    kf_min = float(np.min(kf))
    out['kf_min'] = kf_min
    if t_onset is None:
        out['kf_free'] = float(np.median(kf))
        return out
    before = kf[t < t_onset]
    kf_free = float(np.median(before)) if before.size else float(kf[0])
    threshold = kf_free - fraction * (kf_free - kf_min)
    out['kf_free'] = kf_free
    out['kf_threshold'] = threshold
    if not kf_free > kf_min:
        return out
    i_on = int(np.searchsorted(t, t_onset))
    if i_on >= kf.size:
        return out
    if kf[i_on] < threshold:
        above = np.flatnonzero(kf[:i_on] >= threshold)
        if above.size == 0:
            return out  # below from the first sample: no crossing to time
        i_detect = int(above[-1]) + 1
    else:
        below = np.flatnonzero(kf[i_on:] < threshold)
        if below.size == 0:
            return out
        i_detect = i_on + int(below[0])
    out['t_detect_s'] = float(t[i_detect])
    out['latency_s'] = float(t[i_detect] - t_onset)
    return out


def motion_start(t, theta_cmd, eps=1e-9):
    """First time the command leaves its initial value (the first t if it never does)."""
    t = _arr(t)
    cmd = _arr(theta_cmd)
    if t.size == 0:
        return None
    moved = np.flatnonzero(np.abs(cmd - cmd[0]) > eps)
    return float(t[moved[0]]) if moved.size else float(t[0])


def common_resample(ta, xa, tb, xb, dt=None):
    """Both series linearly interpolated on one time grid over their overlap.

    :param dt: grid step in s (default: the finer median sample period of the two).
    :returns: (t, xa_on_t, xb_on_t); empty arrays if the series do not overlap.
    """
    ta, xa, tb, xb = _arr(ta), _arr(xa), _arr(tb), _arr(xb)
    if ta.size < 2 or tb.size < 2:
        return np.empty(0), np.empty(0), np.empty(0)
    start, end = max(ta[0], tb[0]), min(ta[-1], tb[-1])
    if not end > start:
        return np.empty(0), np.empty(0), np.empty(0)
    if dt is None:
        dt = min(float(np.median(np.diff(ta))), float(np.median(np.diff(tb))))
    if not dt > 0:
        return np.empty(0), np.empty(0), np.empty(0)
    t = start + dt * np.arange(int(math.floor((end - start) / dt + 1e-9)) + 1)
    return t, np.interp(t, ta, xa), np.interp(t, tb, xb)


def _series_t(series, t0_ns):
    return (np.asarray(series['t_ns'], dtype=np.int64) - t0_ns) * 1e-9


def time_origin_ns(run):
    """The earliest stamp of any series of the run (ns), or 0."""
    starts = [int(np.min(s['t_ns'])) for s in run.values()
              if isinstance(s, dict) and 't_ns' in s and len(s['t_ns'])]
    return min(starts) if starts else 0


def run_metrics(run, onset_threshold=DEFAULT_ONSET_THRESHOLD_NM,
                kf_fraction=DEFAULT_KF_FRACTION):
    """All per-run metrics of the series dict `run` (see the module doc).

    Times in the result are seconds from the run's earliest stamp (`t0_s`, absolute).
    """
    t0 = time_origin_ns(run)
    cs = run.get('controller_state') or {}
    sensor = run.get('torque_sensor') or {}
    estimate = run.get('external_torque') or {}
    truth = run.get('ground_truth') or {}
    out = {'t0_s': t0 * 1e-9}

    spans = [(int(np.min(s['t_ns'])), int(np.max(s['t_ns']))) for s in
             (cs, sensor, estimate, truth, run.get('joint_states') or {})
             if 't_ns' in s and len(s['t_ns'])]
    out['time_span_s'] = (max(e for _, e in spans) - min(s for s, _ in spans)) * 1e-9 \
        if spans else None

    rms, peak = (None, None)
    if 'theta_cmd_rad' in cs and 'theta_l_rad' in cs:
        rms, peak = tracking_errors(cs['theta_cmd_rad'], cs['theta_l_rad'])
    out['tracking_rmse_rad'] = rms
    out['tracking_max_error_rad'] = peak

    out['peak_sensor_torque_nm'] = peak_abs(sensor['tau_nm']) if 'tau_nm' in sensor else None
    if 'tau_nm' in estimate:
        est_t_ns, est = estimate['t_ns'], estimate['tau_nm']
    elif 'tau_ext_nm' in cs:  # the controller's own record of the same estimate
        est_t_ns, est = cs['t_ns'], cs['tau_ext_nm']
    else:
        est_t_ns, est = None, None
    out['peak_estimate_torque_nm'] = peak_abs(est) if est is not None else None

    out['estimation_error_rmse_nm'] = None
    out['estimation_matched_samples'] = 0
    if est is not None and 'tau_nm' in sensor:
        # match_by_stamp's e - s, one block at a time (a long run's largest temporaries)
        parts = [e - s for _, e, s in _match_parts(est_t_ns, est, sensor['t_ns'],
                                                    sensor['tau_nm'])]
        error = np.concatenate(parts) if parts else np.empty(0)
        del parts
        out['estimation_matched_samples'] = int(error.size)
        out['estimation_error_rmse_nm'] = rmse(error) if error.size else None
        del error

    onset, source = contact_onset(
        _series_t(sensor, t0) if 'tau_nm' in sensor else None, sensor.get('tau_nm'),
        onset_threshold,
        _series_t(truth, t0) if 'tau_contact_nm' in truth else None,
        truth.get('tau_contact_nm'))
    out['contact_onset_s'] = onset
    out['contact_onset_source'] = source if onset is not None else None

    det = {'latency_s': None, 't_detect_s': None, 'kf_free': None, 'kf_min': None,
           'kf_threshold': None}
    kf_max = None
    if 'Kf' in cs and len(cs['Kf']):
        det = detection_latency(_series_t(cs, t0), cs['Kf'], onset, kf_fraction)
        kf_max = float(np.max(_arr(cs['Kf'])))
    out['detection_latency_s'] = det['latency_s']
    out['contact_detected_s'] = det['t_detect_s']
    out['kf_free'] = det['kf_free']
    out['kf_min'] = det['kf_min']
    out['kf_max'] = kf_max
    out['kf_detect_threshold'] = det['kf_threshold']
    return {k: (_finite(v) if isinstance(v, (float, np.floating)) else v)
            for k, v in out.items()}


def reduction_percent(baseline, compensated):
    """(A − B) / A · 100 of two peak values (None if A is 0 or missing)."""
    if baseline is None or compensated is None or baseline == 0:
        return None
    return (baseline - compensated) / baseline * 100.0


def angle_rms_difference(run_a, run_b, dt=None):
    """RMS difference of the load angles of two runs, rad, on a common time base.

    Each run's time counts from its motion start (first change of the command), so runs
    recorded from different moments still line up.

    :returns: (rms or None, overlap span in s).
    """
    ca = run_a.get('controller_state') or {}
    cb = run_b.get('controller_state') or {}
    if not all(k in c and len(c[k]) > 1 for c in (ca, cb) for k in ('theta_l_rad', 't_ns')):
        return None, 0.0
    ta = _series_t(ca, int(ca['t_ns'][0]))
    tb = _series_t(cb, int(cb['t_ns'][0]))
    if 'theta_cmd_rad' in ca and 'theta_cmd_rad' in cb:
        ta = ta - motion_start(ta, ca['theta_cmd_rad'])
        tb = tb - motion_start(tb, cb['theta_cmd_rad'])
    oa, ob = np.argsort(ta, kind='stable'), np.argsort(tb, kind='stable')
    t, xa, xb = common_resample(ta[oa], _arr(ca['theta_l_rad'])[oa],
                                tb[ob], _arr(cb['theta_l_rad'])[ob], dt)
    if t.size == 0:
        return None, 0.0
    return rmse(xa - xb), float(t[-1] - t[0])


def compare(run_a, run_b, onset_threshold=DEFAULT_ONSET_THRESHOLD_NM,
            kf_fraction=DEFAULT_KF_FRACTION):
    """Compare a baseline run A with a run B (e.g. with backlash compensation).

    :returns: dict with both runs' metrics, `contact_force_reduction_pct` (of the peak
        torque-sensor value, positive when B pushes less), `angle_rms_difference_rad`
        and `common_time_span_s`.
    """
    ma = run_metrics(run_a, onset_threshold, kf_fraction)
    mb = run_metrics(run_b, onset_threshold, kf_fraction)
    diff, span = angle_rms_difference(run_a, run_b)
    return {
        'baseline': ma,
        'compensated': mb,
        'contact_force_reduction_pct': _finite(reduction_percent(
            ma['peak_sensor_torque_nm'], mb['peak_sensor_torque_nm'])),
        'angle_rms_difference_rad': _finite(diff),
        'common_time_span_s': span,
    }
