"""PNG figures of recorded runs, after the paper's Figs. 10, 12 and 13 (matplotlib, Agg).

Figures are built on :class:`matplotlib.figure.Figure` with the Agg canvas (no pyplot, no
display, no global state). Long runs are reduced to a min/max envelope per pixel column so
that peaks survive. Units: s, rad, Nm; Kf in kg·m² (it is the virtual inertia, SPEC §3).
"""

import os

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from tsic_ros.analysis.metrics import DEFAULT_RATIO, time_origin_ns, transmission_error

MAX_POINTS = 4000  # per line: min and max of this many/2 bins


def _envelope(t, y, max_points=MAX_POINTS):
    """(t, y) reduced to the min and max of each of max_points/2 bins, in time order."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if t.size <= max_points:
        return t, y
    per_bin = -(-t.size // (max_points // 2))  # ceil
    n = (t.size // per_bin) * per_bin
    tb = t[:n].reshape(-1, per_bin)
    yb = y[:n].reshape(-1, per_bin)
    i_min = np.argmin(np.where(np.isnan(yb), np.inf, yb), axis=1)
    i_max = np.argmax(np.where(np.isnan(yb), -np.inf, yb), axis=1)
    rows = np.arange(tb.shape[0])
    first = np.minimum(i_min, i_max)
    second = np.maximum(i_min, i_max)
    tt = np.column_stack((tb[rows, first], tb[rows, second])).ravel()
    yy = np.column_stack((yb[rows, first], yb[rows, second])).ravel()
    # The last, partial bin as it is (fewer than per_bin samples).
    return np.concatenate((tt, t[n:])), np.concatenate((yy, y[n:]))


def _t(series, t0_ns):
    return (np.asarray(series['t_ns'], dtype=np.int64) - t0_ns) * 1e-9


def _save(fig, out_dir, name):
    os.makedirs(out_dir, exist_ok=True)
    path = os.path.join(out_dir, name)
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=120)
    return path


def _plot(ax, t, y, **kwargs):
    tt, yy = _envelope(t, y)
    ax.plot(tt, yy, linewidth=0.9, **kwargs)


def _onset_line(axes, onset):
    if onset is not None:
        for ax in axes:
            ax.axvline(onset, color='0.5', linestyle=':', linewidth=0.8)


def plot_tracking(run, out_dir, prefix='', onset=None):
    """Fig. 10: load angle and command vs time, and Kf vs time. Returns the PNG path."""
    cs = run.get('controller_state') or {}
    if 'theta_l_rad' not in cs:
        return None
    t0 = time_origin_ns(run)
    t = _t(cs, t0)
    fig = Figure(figsize=(8, 6))
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    if 'theta_cmd_rad' in cs:
        _plot(ax1, t, cs['theta_cmd_rad'], label='command θcmd', linestyle='--', color='k')
    _plot(ax1, t, cs['theta_l_rad'], label='load angle θl', color='C0')
    ax1.set_ylabel('angle [rad]')
    ax1.legend(loc='best')
    ax1.grid(True, alpha=0.3)
    if 'Kf' in cs:
        _plot(ax2, t, cs['Kf'], color='C3')
    ax2.set_ylabel('Kf [kg·m²]')
    ax2.set_xlabel('time [s]')
    ax2.grid(True, alpha=0.3)
    _onset_line((ax1, ax2), onset)
    fig.suptitle('Position response and external-force feedback gain (cf. Fig. 10)')
    fig.tight_layout()
    return _save(fig, out_dir, prefix + 'fig10_angle_kf.png')


def plot_torque(run, out_dir, prefix='', onset=None):
    """Fig. 12: torque sensor reading and MEDOB estimate vs time. Returns the PNG path."""
    sensor = run.get('torque_sensor') or {}
    estimate = run.get('external_torque') or {}
    cs = run.get('controller_state') or {}
    if 'tau_nm' not in sensor and 'tau_nm' not in estimate and 'tau_ext_nm' not in cs:
        return None
    t0 = time_origin_ns(run)
    fig = Figure(figsize=(8, 4.5))
    ax = fig.subplots()
    if 'tau_nm' in sensor:
        _plot(ax, _t(sensor, t0), sensor['tau_nm'], label='torque sensor τs', color='k')
    if 'tau_nm' in estimate:
        _plot(ax, _t(estimate, t0), estimate['tau_nm'], label='MEDOB estimate τ̂ext',
              color='C1')
    elif 'tau_ext_nm' in cs:
        _plot(ax, _t(cs, t0), cs['tau_ext_nm'], label='MEDOB estimate τ̂ext', color='C1')
    ax.set_xlabel('time [s]')
    ax.set_ylabel('torque [Nm]')
    ax.legend(loc='best')
    ax.grid(True, alpha=0.3)
    _onset_line((ax,), onset)
    fig.suptitle('External torque: sensor and estimate (cf. Fig. 12)')
    fig.tight_layout()
    return _save(fig, out_dir, prefix + 'fig12_torque.png')


def plot_transmission(run, out_dir, ratio=DEFAULT_RATIO, prefix='', onset=None):
    """Fig. 13: angle, Kf and angular transmission error θm/n − θl. Returns the PNG path."""
    cs = run.get('controller_state') or {}
    if 'theta_l_rad' not in cs:
        return None
    t0 = time_origin_ns(run)
    t = _t(cs, t0)
    fig = Figure(figsize=(8, 8))
    ax1, ax2, ax3 = fig.subplots(3, 1, sharex=True)
    if 'theta_cmd_rad' in cs:
        _plot(ax1, t, cs['theta_cmd_rad'], label='θcmd', linestyle='--', color='k')
    _plot(ax1, t, cs['theta_l_rad'], label='θl', color='C0')
    ax1.set_ylabel('angle [rad]')
    ax1.legend(loc='best')
    if 'Kf' in cs:
        _plot(ax2, t, cs['Kf'], color='C3')
    ax2.set_ylabel('Kf [kg·m²]')
    if 'theta_m_rad' in cs:
        _plot(ax3, t, transmission_error(cs['theta_m_rad'], cs['theta_l_rad'], ratio),
              color='C2')
    ax3.set_ylabel(f'θm/n − θl [rad] (n={ratio:g})')
    ax3.set_xlabel('time [s]')
    for ax in (ax1, ax2, ax3):
        ax.grid(True, alpha=0.3)
    _onset_line((ax1, ax2, ax3), onset)
    fig.suptitle('Angle, gain and angular transmission error (cf. Fig. 13)')
    fig.tight_layout()
    return _save(fig, out_dir, prefix + 'fig13_angle_kf_ate.png')


def plot_run(run, out_dir, ratio=DEFAULT_RATIO, onset=None):
    """All figures of one run; returns the paths written."""
    paths = [plot_tracking(run, out_dir, onset=onset), plot_torque(run, out_dir, onset=onset),
             plot_transmission(run, out_dir, ratio, onset=onset)]
    return [p for p in paths if p]


def _aligned(run):
    """(t from motion start in s, controller_state) of a run, or (None, {})."""
    from tsic_ros.analysis.metrics import motion_start
    cs = run.get('controller_state') or {}
    if 't_ns' not in cs or not len(cs['t_ns']):
        return None, cs
    t = _t(cs, int(cs['t_ns'][0]))
    if 'theta_cmd_rad' in cs:
        t = t - motion_start(t, cs['theta_cmd_rad'])
    return t, cs


def plot_compare(run_a, run_b, out_dir, ratio=DEFAULT_RATIO, labels=('A', 'B')):
    """Two runs overlaid (aligned at motion start): angle/Kf/ATE, and the torque sensors.

    Returns the paths written.
    """
    paths = []
    (ta, ca), (tb, cb) = _aligned(run_a), _aligned(run_b)
    if ta is not None and tb is not None:
        fig = Figure(figsize=(8, 8))
        ax1, ax2, ax3 = fig.subplots(3, 1, sharex=True)
        if 'theta_cmd_rad' in ca:
            _plot(ax1, ta, ca['theta_cmd_rad'], label='θcmd', linestyle='--', color='k')
        for t, c, label, color in ((ta, ca, labels[0], 'C0'), (tb, cb, labels[1], 'C3')):
            if 'theta_l_rad' in c:
                _plot(ax1, t, c['theta_l_rad'], label=f'θl {label}', color=color)
            if 'Kf' in c:
                _plot(ax2, t, c['Kf'], label=label, color=color)
            if 'theta_m_rad' in c and 'theta_l_rad' in c:
                _plot(ax3, t, transmission_error(c['theta_m_rad'], c['theta_l_rad'], ratio),
                      label=label, color=color)
        ax1.set_ylabel('angle [rad]')
        ax2.set_ylabel('Kf [kg·m²]')
        ax3.set_ylabel(f'θm/n − θl [rad] (n={ratio:g})')
        ax3.set_xlabel('time from motion start [s]')
        for ax in (ax1, ax2, ax3):
            ax.grid(True, alpha=0.3)
            ax.legend(loc='best')
        fig.suptitle(f'{labels[0]} vs {labels[1]}: angle, gain, transmission error '
                     '(cf. Fig. 13)')
        fig.tight_layout()
        paths.append(_save(fig, out_dir, 'compare_fig13_angle_kf_ate.png'))
    sa, sb = run_a.get('torque_sensor') or {}, run_b.get('torque_sensor') or {}
    if 'tau_nm' in sa and 'tau_nm' in sb and ta is not None and tb is not None:
        fig = Figure(figsize=(8, 4.5))
        ax = fig.subplots()
        for s, t_cs, c, label, color in ((sa, ta, ca, labels[0], 'C0'),
                                         (sb, tb, cb, labels[1], 'C3')):
            # The angle plot's time base: from the controller's first stamp, shifted so
            # that the motion starts at 0 (t_cs[0] is minus the motion start).
            _plot(ax, _t(s, int(c['t_ns'][0])) + t_cs[0], s['tau_nm'],
                  label=f'torque sensor {label}', color=color)
        ax.set_xlabel('time from motion start [s]')
        ax.set_ylabel('torque [Nm]')
        ax.legend(loc='best')
        ax.grid(True, alpha=0.3)
        fig.suptitle(f'Contact torque, {labels[0]} vs {labels[1]} (cf. Fig. 12)')
        fig.tight_layout()
        paths.append(_save(fig, out_dir, 'compare_fig12_torque.png'))
    return paths
