"""PNG figures of the stability experiment (:func:`tsic_ros.sim.stability.stability`).

- `stability_df.png`: the describing functions. Left, the plain DF: the ideal loop
  G(jω) = −(θm/n)/θl of each law against −1/N(A) of the friction-dominated backlash
  (Nyquist plane). Right, the gear's DF against the loop cut at the gear, H(jω), per law,
  as a Nichols chart (phase, gain): −1/N(A) of the dead-zone gear is the negative real
  axis beyond −1, i.e. the −180° line above 0 dB; a cycle sits where a curve crosses it.
- `stability_map.png`: the linear model's Jc/Jn boundary against delay, MEDOB and
  pseudo-derivative bandwidths, inertia error and gear stiffness, with Jn/2 marked (the
  paper found it unstable), and the nonlinear checks.
- `stability_rest.png`: the last seconds at rest of each law, load and motor (θm/n).
"""

import os

import numpy as np

from tsic_ros.sim.figures import pyplot, save_figure

__all__ = ['stability_figures']

JN_HALF = 0.5


def _dict_points(table):
    """(x, y) of a {str(x): y or None} table, None as NaN, sorted by x."""
    items = sorted((float(k), np.nan if v is None else v) for k, v in table.items())
    return np.array([k for k, _ in items]), np.array([v for _, v in items])


def _df_figure(summary, runs, out_dir):
    import control

    plt = pyplot()
    df = runs['df']
    b = df['backlash_rad']
    fig, (ax_p, ax_n) = plt.subplots(1, 2, figsize=(12, 5))
    # -- plain DF: Nyquist plane
    amps = 0.5 * b * (1.0 + np.geomspace(1e-3, 50.0, 400))
    play = control.friction_backlash_nonlinearity(b)
    locus = np.array([-1.0 / play.describing_function(a) for a in amps])
    ax_p.plot(locus.real, locus.imag, 'k-', lw=2, label='−1/N(A), backlash (play)')
    for name, curve in df['curves'].items():
        if 'g_plain' in curve:
            g = curve['g_plain']
            ax_p.plot(g.real, g.imag, label=f'G(jω), {name}')
    plain = summary['describing_function']['paper']['plain']
    if plain:
        period = plain['period_s']
        w = 2.0 * np.pi / period
        point = -1.0 / play.describing_function(plain['motor_amplitude_rad'])
        ax_p.plot(point.real, point.imag, 'ro')
        ax_p.annotate(f'paper: {period:.2f} s (ω = {w:.1f} rad/s)', (point.real, point.imag),
                      textcoords='offset points', xytext=(8, -12))
    ax_p.set_xlim(-6.0, 0.5)
    ax_p.set_ylim(-8.0, 0.5)
    ax_p.set_xlabel('real')
    ax_p.set_ylabel('imaginary')
    ax_p.set_title('plain DF: ideal DOB, friction-dominated load')
    ax_p.grid(True)
    ax_p.legend(fontsize=8, loc='lower left')
    # -- the gear's DF: Nichols chart of H(jω)
    ax_n.plot([-180.0, -180.0], [0.0, 120.0], 'k-', lw=4, alpha=0.3,
              label='−1/N(A), gear dead zone')
    for name, curve in df['curves'].items():
        h = curve['h']
        phase = np.degrees(np.unwrap(np.angle(h)))
        # place the curve's phases around −180° (a multiple of 360° is the same point)
        phase -= 360.0 * np.round((np.median(phase) + 180.0) / 360.0)
        ax_n.plot(phase, 20.0 * np.log10(np.abs(h)), label=f'H(jω), {name}')
        predicted = summary['describing_function'][name]['predicted']
        if predicted:
            period = predicted['period_s']
            i = int(np.argmin(np.abs(curve['omega_rad_s'] - 2.0 * np.pi / period)))
            gain = 20.0 * np.log10(abs(h[i]))
            ax_n.plot(phase[i], gain, 'ro')
            ax_n.annotate(f'{name}: {period:.2f} s predicted', (phase[i], gain),
                          textcoords='offset points', xytext=(8, 4))
    bm, dl = df['linearisation']['bm_nms_rad'], df['linearisation']['dl_nms_rad']
    ax_n.set_title(f'gear DF vs the loop cut at the gear (Bm = {bm:.1e}, Dl = {dl:.2f} '
                   'N·m·s/rad)', fontsize=10)
    ax_n.set_xlim(-450.0, 90.0)
    ax_n.set_ylim(-40.0, 120.0)
    ax_n.set_xlabel('phase of H(jω) [deg]')
    ax_n.set_ylabel('|H(jω)| [dB]')
    ax_n.grid(True)
    ax_n.legend(fontsize=8, loc='lower left')
    return save_figure(fig, out_dir, 'stability_df.png')


def _map_figure(summary, out_dir):
    plt = pyplot()
    lin = summary['linear']
    bnd, upper = lin['boundary_jc_over_jn'], lin['upper_boundary_jc_over_jn']
    fig, axes = plt.subplots(2, 3, figsize=(14, 8))
    panels = [
        (axes[0, 0], 'transport delay [cycles]', False,
         [(bnd.get('delay_cycles_jl_x2', {}), 'o-', 'unstable below (Jl ×2)'),
          (bnd['delay_cycles'], 's-', 'unstable below (model right)'),
          (upper['delay_cycles'], '^-', 'unstable above (model right)')]),
        (axes[0, 1], 'g_medob [rad/s]', True,
         [(bnd['g_medob_rad_s'], 'o-', 'unstable below')]),
        (axes[0, 2], 'g_pd [rad/s]', True,
         [(bnd.get('g_pd_rad_s_jl_x2', {}), 'o-', 'Jl ×2'),
          (bnd['g_pd_rad_s'], 's-', 'model right')]),
        (axes[1, 1], 'gear stiffness Ks [N·m/rad]', True,
         [(bnd.get('ks_nm_rad_jl_x2', {}), 'o-', 'Jl ×2'),
          (bnd['ks_nm_rad'], 's-', 'model right')]),
    ]
    for ax, xlabel, logx, series in panels:
        for table, style, label in series:
            if not table:
                continue
            x, y = _dict_points(table)
            if np.all(np.isnan(y)):
                ax.plot([], [], style, label=f'{label}: stable throughout')
                continue
            ax.plot(x, y, style, label=label)
        ax.set_xlabel(xlabel)
        if logx:
            ax.set_xscale('log')
    # inertia error: factor of the controller's Jl or Jm over the plant's
    ax = axes[1, 0]
    for key, style in (('jl', 'o-'), ('jm', 's-')):
        pts = sorted((float(k.split('_x')[1]), v) for k, v in bnd['inertia_error'].items()
                     if k.startswith(key))
        ax.plot([p for p, _ in pts], [np.nan if v is None else v for _, v in pts], style,
                label=f'controller {key.capitalize()} × factor')
    ax.set_xlabel('inertia error (controller / plant)')
    for ax in (axes[0, 0], axes[0, 1], axes[0, 2], axes[1, 0], axes[1, 1]):
        ax.axhline(JN_HALF, color='r', ls='--', lw=1, label='Jn/2 (paper: unstable)')
        ax.set_yscale('log')
        ax.set_ylabel('boundary Jc/Jn')
        ax.grid(True, which='both', alpha=0.4)
        ax.legend(fontsize=7)
    # the nonlinear checks
    ax = axes[1, 2]
    for check in lin['checks']:
        color = 'tab:green' if check['simulated_stable'] else 'tab:red'
        marker = 'o' if check['delay_cycles'] == 0 else '^'
        ax.plot(check['jc_over_jn'], check['spectral_radius'] - 1.0, marker, color=color,
                mfc=color if check['predicted_stable'] == check['simulated_stable'] else 'none')
    ax.axhline(0.0, color='k', lw=1)
    ax.set_xscale('log')
    ax.set_yscale('symlog', linthresh=1e-5)
    delays = sorted({c['delay_cycles'] for c in lin['checks'] if c['delay_cycles']})
    ax.set_xlabel('Jc/Jn (o: Jl ×2, ^: delay of {} cycles)'.format(
        ', '.join(str(d) for d in delays) or '-'))
    ax.set_ylabel('spectral radius − 1 (linear)')
    ax.set_title('checks: green stable, red unstable in simulation', fontsize=9)
    ax.grid(True, alpha=0.4)
    return save_figure(fig, out_dir, 'stability_map.png')


def _rest_figure(summary, runs, out_dir):
    plt = pyplot()
    rest = runs['rest']
    n = runs['df']['n']
    fig, axes = plt.subplots(len(rest), 1, figsize=(9, 2.0 * len(rest)), sharex=True)
    for ax, (name, run) in zip(np.atleast_1d(axes), rest.items()):
        t = run['t_s']
        keep = t >= t[-1] - 2.0
        goal = run['theta_cmd_rad'][keep][-1]
        ax.plot(t[keep], (run['theta_l_rad'][keep] - goal) * 1e3, label='load')
        ax.plot(t[keep], (run['theta_m_rad'][keep] / n - goal) * 1e3, label='motor θm/n')
        entry = summary['describing_function'][name]
        pred = entry['predicted']
        sim = entry['simulated']
        said = []
        for label, cycle in (('predicted', pred), ('simulated', sim)):
            said.append(f'{label}: none' if cycle is None
                        else '{} {:.2f} s'.format(label, cycle['period_s']))
        text = ', '.join(said)
        ax.set_title(f'{name}: {text}', fontsize=9)
        ax.set_ylabel('mrad')
        ax.grid(True)
        ax.legend(fontsize=7, loc='upper right')
    np.atleast_1d(axes)[-1].set_xlabel('time [s]')
    return save_figure(fig, out_dir, 'stability_rest.png')


def stability_figures(summary, runs, directory):
    """Write the stability figures into `directory` (made if missing).

    :param summary: the summary of :func:`~tsic_ros.sim.stability.stability`
    :param runs: its runs
    :returns: the paths of the PNG files written
    """
    os.makedirs(directory, exist_ok=True)
    return [_df_figure(summary, runs, directory), _map_figure(summary, directory),
            _rest_figure(summary, runs, directory)]
