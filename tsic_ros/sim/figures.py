"""PNG figures of the offline experiments, laid out like the paper's Figs. 4–13."""

import os

import numpy as np

from tsic_ros.sim.experiments import TABLE3_RATIOS


def pyplot():
    """matplotlib.pyplot on the Agg backend (files only, no display)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def save_figure(fig, out_dir, name):
    """Write `fig` as `out_dir/name` (PNG), close it; returns the path."""
    path = os.path.join(out_dir, name)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    pyplot().close(fig)
    return path


def friction_figure(summary, out_dir, name='fig04_friction.png'):
    """Fig. 4: DOB-measured friction per speed and the fitted model.

    `summary`: 'points' [[ω, τ], ...] fitted, 'identified' {'Dv', 'tau_fc'} (and 'offset'),
    optionally 'unfitted' points shown apart (tsic-calibrate's dead-zone runs).
    """
    plt = pyplot()
    pts = np.array(summary['points'])
    fit = summary['identified']
    other = np.array(summary.get('unfitted') or np.empty((0, 2)))
    every = np.vstack([pts, other]) if other.size else pts
    w = np.linspace(every[:, 0].min(), every[:, 0].max(), 400)
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(pts[:, 0], pts[:, 1] * 1e3, 'o', label='measured (DOB, mean per speed)')
    if other.size:
        ax.plot(other[:, 0], other[:, 1] * 1e3, 'x', label='below the fit (dead-zone check)')
    model = fit['Dv'] * w + fit['tau_fc'] * np.sign(w) + fit.get('offset', 0.0)
    ax.plot(w, model * 1e3, '-', label=f'fitted: Dv = {fit["Dv"]:.3g} N·m·s/rad, '
                                       f'τfc = {fit["tau_fc"]:.3g} N·m')
    ax.set_xlabel('motor speed [rad/s]')
    ax.set_ylabel('friction torque [mN·m]')
    ax.grid(True)
    ax.legend(fontsize=8)
    return [save_figure(fig, out_dir, name)]


def table3_figures(summary, runs, out_dir):
    """Figs. 7, 8 (the six cases) and 10 (the proposed Kf)."""
    plt = pyplot()
    paths = []
    for key, name, title in (('tracking', 'fig07_tracking.png', 'Trajectory tracking'),
                             ('weight', 'fig08_weight.png', 'External torque response')):
        fig, ax = plt.subplots(figsize=(7, 4.5))
        first = runs[key][0]
        ax.plot(first['t_s'], first['theta_cmd_rad'], 'k--', label='command')
        for case, (ratio, run) in enumerate(zip(TABLE3_RATIOS, runs[key]), start=1):
            ax.plot(run['t_s'], run['theta_l_rad'], label=f'case {case} (Jc/Jn={ratio:g})')
        ax.set_title(title)
        ax.set_xlabel('time [s]')
        ax.set_ylabel('load angle [rad]')
        ax.grid(True)
        ax.legend(fontsize=8)
        paths.append(save_figure(fig, out_dir, name))
    fig, axes = plt.subplots(2, 2, figsize=(10, 6), sharex='col')
    for col, key in enumerate(('tracking', 'weight')):
        run = runs[key][-1]
        axes[0, col].plot(run['t_s'], run['theta_cmd_rad'], 'k--', label='command')
        axes[0, col].plot(run['t_s'], run['theta_l_rad'], label='load angle')
        axes[0, col].set_ylabel('angle [rad]')
        axes[0, col].set_title('proposed Kf: ' + key)
        axes[0, col].legend()
        axes[1, col].semilogy(run['t_s'], run['kf'])
        axes[1, col].set_ylabel('Kf [kg·m²]')
        axes[1, col].set_xlabel('time [s]')
        for ax in axes[:, col]:
            ax.grid(True)
    paths.append(save_figure(fig, out_dir, 'fig10_proposed_kf.png'))
    return paths


def contact_figures(runs, out_dir):
    """Figs. 12 (torques) and 13 (angle, Kf, angular transmission error) near contact."""
    plt = pyplot()
    base = runs['without']
    onset = np.argmax(base['tau_contact_nm'] > 0.0)
    t0 = base['t_s'][onset]
    window = (base['t_s'] > t0 - 0.01) & (base['t_s'] < t0 + 0.05)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for name, style in (('without', '-'), ('with', '--')):
        run = runs[name]
        t = (run['t_s'][window] - t0) * 1e3
        ax.plot(t, run['tau_sensor_nm'][window], style, label=f'torque sensor ({name} ATE)')
        ax.plot(t, run['tau_ext_hat_nm'][window], style, label=f'MEDOB ({name} ATE)')
    ax.set_xlabel('time from contact [ms]')
    ax.set_ylabel('torque [N·m]')
    ax.grid(True)
    ax.legend(fontsize=8)
    paths = [save_figure(fig, out_dir, 'fig12_contact_torque.png')]
    fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    wide = (base['t_s'] > t0 - 0.1) & (base['t_s'] < t0 + 0.3)
    for name, style in (('without', '-'), ('with', '--')):
        run = runs[name]
        t = run['t_s'][wide] - t0
        axes[0].plot(t, run['theta_l_rad'][wide], style, label=f'{name} ATE')
        axes[1].semilogy(t, run['kf'][wide], style, label=f'{name} ATE')
        axes[2].plot(t, run['ate_rad'][wide] * 1e3, style, label=f'{name} ATE')
    axes[0].plot(base['t_s'][wide] - t0, base['theta_cmd_rad'][wide], 'k:', label='command')
    axes[0].set_ylabel('angle [rad]')
    axes[1].set_ylabel('Kf [kg·m²]')
    axes[2].set_ylabel('θm/n − θl [mrad]')
    axes[2].set_xlabel('time from contact [s]')
    for ax in axes:
        ax.grid(True)
        ax.legend(fontsize=8)
    paths.append(save_figure(fig, out_dir, 'fig13_contact_angle.png'))
    return paths


def rest_figure(runs, out_dir, n):
    """θl, θm/n and τm at rest, one column per feedback law (without / with gravity)."""
    plt = pyplot()
    laws = list(runs)
    fig, axes = plt.subplots(3, len(laws), figsize=(3.2 * len(laws), 7), sharex=True,
                             squeeze=False)
    for col, law in enumerate(laws):
        for run, style, label in zip(runs[law], ('-', '--'), ('no gravity', 'gravity')):
            goal = run['theta_cmd_rad'][-1]
            t = run['t_s']
            axes[0, col].plot(t, (run['theta_l_rad'] - goal) * 1e3, style, label=label)
            axes[1, col].plot(t, (run['theta_m_rad'] / n - goal) * 1e3, style, label=label)
            axes[2, col].plot(t, run['tau_m_nm'] * 1e3, style, label=label)
        axes[0, col].set_title(law)
        axes[2, col].set_xlabel('time [s]')
        for ax in axes[:2, col]:
            ax.set_ylim(-5.0, 5.0)
        axes[2, col].set_ylim(-10.0, 10.0)
    axes[0, 0].set_ylabel('θl − θcmd [mrad]')
    axes[1, 0].set_ylabel('θm/n − θcmd [mrad]')
    axes[2, 0].set_ylabel('τm [mN·m]')
    axes[0, 0].legend(fontsize=8)
    for ax in axes.flat:
        ax.grid(True)
    return [save_figure(fig, out_dir, 'rest.png')]


def experiment_figures(name, summary, runs, out_dir, n):
    """Write the figures of experiment `name` into `out_dir`; returns their paths.

    :param n: the plant's reduction ratio (for θm/n in the rest figure)
    """
    os.makedirs(out_dir, exist_ok=True)
    if name == 'friction':
        return friction_figure(summary, out_dir)
    if name == 'table3':
        return table3_figures(summary, runs, out_dir)
    if name == 'rest':
        return rest_figure(runs, out_dir, n)
    if name == 'reflex':
        return reflex_figure(runs, out_dir)
    return contact_figures(runs, out_dir)


def reflex_figure(runs, out_dir):
    """The wall without the collision reflex and with each reaction: the torque sensor
    and the load angle from the contact on."""
    plt = pyplot()
    base = runs['without']
    t0 = base['t_s'][np.argmax(base['tau_contact_nm'] > 0.0)]
    shown = base['t_s'] > t0 - 0.02
    fig, axes = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for name, run in runs.items():
        t = run['t_s'][shown] - t0
        axes[0].plot(t, run['tau_sensor_nm'][shown], lw=0.9, label=name)
        axes[1].plot(t, run['theta_l_rad'][shown], lw=0.9, label=name)
    axes[0].set_ylabel('torque sensor [N·m]')
    axes[1].set_ylabel('θl [rad]')
    axes[1].set_xlabel('time from contact [s]')
    for ax in axes:
        ax.grid(True)
        ax.legend(fontsize=8)
    return [save_figure(fig, out_dir, 'reflex_wall.png')]
