"""Why the paper's ATE route (τ̂bl into the Kf schedule only) gives so little here.

The contact experiment (:func:`tsic_ros.sim.experiments.contact`) has three arms:
'without' the angular-transmission-error (ATE) term, 'with' it in the Kf schedule *and*
the impedance input, and 'with_kf_only', in the schedule alone, which is the paper's own
route (eqs. 13–15). At the defaults (100 µs) the last lowers the peak torque-sensor
value by ~0.2 %; the paper's rig gave ~10 %. :func:`ate_route` sweeps the candidate
differences between this model and the rig one at a time, runs the three arms at each
value and reports the reductions and the time at which Kf reaches the floor of the
schedule (`KF_DROP_FACTOR`·Jc_min) with and without τ̂bl.

What the sweeps show (the numbers are in the summary; README "Why the paper's route
gives little here"):

The kf-only route can only make Kf fall *earlier*; it helps only while Kf is still high
when the impact builds up. Kf reaches its floor where a·|τ̂| ≈ ln(2·Jc_max/Jc_min), at
τ* ≈ 0.67 N·m with the paper's a = 17 /N·m, Jc_max = 1000, Jc_min = 0.0225 kg·m². The
impact of the model at 2 rad/s peaks at ~14.4 N·m ~3 ms after contact (mostly the
reflected motor inertia n²·Jm = 0.019 kg·m² stopped through the gear), so the MEDOB
alone crosses τ* 0.6 ms into it and τ̂bl can only advance that by 0.3 ms, while
τ̂ext/Kf, the retreat the impedance makes, is still tiny. The kf-only reduction is
governed by τ*/peak (equivalently a·peak): it grows to ~7.6 % at a = 1.5 /N·m (τ* ≈ half
the peak: the MEDOB-only drop comes at the peak, τ̂bl's 2 ms before it), and ~6.5 %
comes back at a = 17 when the impact itself is 10× weaker (contact at 0.2 rad/s, peak
1.6 N·m). The other candidates leave it below ~1 %: a slower MEDOB (g_medob) or a
transport delay delays τ̂ext, which is also the impedance's input, so an earlier Kf drop
still has nothing to act on (g_medob = 10 rad/s delays the MEDOB-only drop to 5 ms, as a
= 1 does, and gains 0.5 %); Jc_min, the wall's stiffness and the gate `ate_gate_nm` do
not move the MEDOB-only drop time; a coarse load encoder "helps" only because the
quantisation noise in τ̂bl = Jl·ë drops Kf before the contact (a joint soft in free
motion), which is not the paper's mechanism. a = 1.5 with Jc_min = 0.015 gives ~10.5 %,
but it is a diagnosis, not a fix: at a = 1.5 the 0.98 N·m weight of Table III leaves Kf
≈ 370 kg·m² (stiff), where a = 17 was chosen to make it soft. So the difference from the
rig is the ratio of the schedule's torque scale to the impact's: the rig's impact, as
its MEDOB saw it, must have risen through the schedule's transition late in the impact,
i.e. been much weaker or slower against a = 17 than this model's gear-stiff 14 N·m
impact.
"""

import dataclasses
import math
import os

import numpy as np

from tsic_ros.sim.experiments import contact, contact_trajectory, run_parallel
from tsic_ros.sim.figures import pyplot, save_figure

__all__ = ['DEFAULT_SWEEPS', 'COMBINED', 'KF_DROP_FACTOR', 'ate_route', 'ate_route_figures',
           'kf_floor_torque_nm', 'explanation']

# Kf counts as "dropped" once below this multiple of Jc_min.
KF_DROP_FACTOR = 2.0
# The window kept of each run, and searched for the drop and the impact peak: s from
# the contact onset (first period with the wall's torque > 0 in the 'without' arm).
WINDOW_S = (-0.02, 0.06)
# The impact: the peak torque-sensor value within this time after the onset, s.
IMPACT_S = 0.02
# Free motion before the contact, where Kf should stay high: s before the onset.
FREE_S = (0.1, 0.005)
# The paper's contact-force reduction, % (for the figure).
PAPER_REDUCTION_PCT = 10.0

# (name, section of the Setup, field, values). The Setup's own value is always run and
# listed first; 'transport_delay_ms' delays both encoder readings by whole periods;
# 'contact_speed_rad_s' moves the wall with the speed so the contact comes at the same
# time (it scales the impact's torque, a diagnostic rather than a rig difference).
DEFAULT_SWEEPS = (
    ('a_per_nm', 'control', 'a_per_nm', (5.0, 3.0, 2.0, 1.5, 1.0)),
    ('g_medob_rad_s', 'control', 'g_medob_rad_s', (100.0, 30.0, 10.0)),
    ('transport_delay_ms', None, None, (0.2, 0.5, 1.0)),
    ('jc_min_kgm2', 'control', 'jc_min_kgm2', (0.01, 0.05, 0.1)),
    ('counts_per_rev_l', 'plant', 'counts_per_rev_l', (2 ** 18, 2 ** 16, 2 ** 14)),
    ('counts_per_rev_m', 'plant', 'counts_per_rev_m', (2 ** 14, 2 ** 12, 2 ** 10)),
    ('wall_stiffness_nm_rad', 'scenario', 'wall_stiffness_nm_rad', (5000.0, 1000.0, 200.0)),
    ('ate_gate_nm', 'control', 'ate_gate_nm', (0.0, 0.5, 1.0)),
    ('contact_speed_rad_s', 'experiment', 'contact_speed_rad_s', (1.0, 0.5, 0.2)),
)
# Changes made together: {section: {field: value}}.
COMBINED = (
    {'control': {'a_per_nm': 1.5, 'jc_min_kgm2': 0.015}},
)


def kf_floor_torque_nm(control):
    """|τ| in N·m at which the schedule (eq. 13) gives Kf = KF_DROP_FACTOR·Jc_min.

    `2·Jc_max/(1 + exp(a·τ)) = (f − 1)·Jc_min`, so `τ = ln(2·Jc_max/((f−1)·Jc_min) − 1)/a`;
    infinite when a = 0.
    """
    if control.a_per_nm <= 0.0:
        return math.inf
    ratio = 2.0 * control.jc_max_kgm2 / ((KF_DROP_FACTOR - 1.0) * control.jc_min_kgm2)
    return math.log(max(ratio - 1.0, 1.0)) / control.a_per_nm


# -- one sweep point -------------------------------------------------------------------

def _variant(setup, changes):
    """`setup` with {section: {field: value}} applied; 'experiment' keeps jobs = 1 (the
    sweep runs its points in parallel, not the arms of each)."""
    sections = {}
    for section, fields in changes.items():
        if section is None:
            continue
        obj = getattr(setup, section)
        if section == 'control':
            sections[section] = obj.replace(**fields)
        else:
            sections[section] = dataclasses.replace(obj, **fields)
    experiment = sections.get('experiment', setup.experiment)
    sections['experiment'] = dataclasses.replace(experiment, jobs=1)
    return dataclasses.replace(setup, **sections)


def _finite(x):
    return None if x is None or not math.isfinite(x) else float(x)


def _point(args):
    """Run the three arms at one point; returns (metrics, windowed runs)."""
    setup, changes, delay_periods = args
    variant = _variant(setup, changes)
    summary, runs = contact(variant, delay_cycles=delay_periods)
    ctrl = variant.control
    base = runs['without']
    t = base['t_s']
    touching = base['tau_contact_nm'] > 0.0
    metrics = {'reduction_kf_only_pct': _finite(summary['reduction_kf_only_pct']),
               'reduction_pct': _finite(summary['reduction_pct']),
               'kf_floor_torque_nm': _finite(kf_floor_torque_nm(ctrl)),
               'kf_floor_kgm2': KF_DROP_FACTOR * ctrl.jc_min_kgm2}
    if not touching.any():
        metrics.update({'contact': False})
        return metrics, {}
    t0 = float(t[np.argmax(touching)])
    floor = KF_DROP_FACTOR * ctrl.jc_min_kgm2
    free = (t > t0 - FREE_S[0]) & (t < t0 - FREE_S[1])
    peaks, peak_times = {}, {}
    for name, run in runs.items():
        # Each arm from its own first contact: one that went soft in free motion lags.
        arm_touching = run['tau_contact_nm'] > 0.0
        onset = float(t[np.argmax(arm_touching)]) if arm_touching.any() else t0
        low = (t >= onset + WINDOW_S[0] / 4.0) & (run['kf'] < floor)
        drop = (float(t[np.argmax(low)]) - onset) * 1e3 if low.any() else None
        metrics[f'kf_drop_ms_{"kf_only" if name == "with_kf_only" else name}'] = drop
        impact = (t >= onset) & (t < onset + IMPACT_S)
        sensor = np.abs(run['tau_sensor_nm'][impact])
        peaks[name] = float(np.max(sensor))
        peak_times[name] = float(t[impact][np.argmax(sensor)] - onset) * 1e3
    metrics['kf_free_min_kf_only_kgm2'] = float(np.min(runs['with_kf_only']['kf'][free]))
    metrics['soft_before_contact'] = bool(metrics['kf_free_min_kf_only_kgm2'] < floor)
    metrics['peak_without_Nm'] = peaks['without']
    metrics['peak_time_ms'] = peak_times['without']
    metrics['reduction_kf_only_impact_pct'] = (
        100.0 * (peaks['without'] - peaks['with_kf_only']) / peaks['without'])
    metrics['kf_floor_over_peak'] = _finite(
        metrics['kf_floor_torque_nm'] / peaks['without'])
    metrics['contact'] = True
    keep = (t >= t0 + WINDOW_S[0]) & (t < t0 + WINDOW_S[1])
    windowed = {name: {key: run[key][keep] for key in run} for name, run in runs.items()}
    for run in windowed.values():
        run['t_from_contact_s'] = run['t_s'] - t0
    return metrics, windowed


def _current(setup, section, field):
    return 0.0 if section is None else getattr(getattr(setup, section), field)


def _changes(setup, section, field, value):
    """{section: {field: value}} and the delay in periods of one sweep value."""
    if section is None:  # transport delay, ms
        return {}, int(round(value * 1e-3 / setup.control.ts_s))
    changes = {section: {field: value}}
    if field == 'contact_speed_rad_s':
        ex = setup.experiment
        scale = value / ex.contact_speed_rad_s
        changes[section]['contact_wall_rad'] = ex.contact_wall_rad * scale
    return changes, 0


def ate_route(setup, sweeps=DEFAULT_SWEEPS, combined=COMBINED):
    """Sweep the candidates of the ATE-route gap; three contact arms at every value.

    :param setup: a :class:`~tsic_ros.sim.experiments.Setup` (the baseline; its
        `experiment.jobs` sets the worker processes, 0 = every core)
    :param sweeps: (name, section, field, values) as :data:`DEFAULT_SWEEPS`
    :param combined: {section: {field: value}} changes run together, as :data:`COMBINED`
    :returns: (summary, runs).

        summary, JSON-ready: `{"baseline": metrics, "sweeps": {name: [metrics + {"value",
        "default"}, ...]}, "combined": [metrics + {"changes"}, ...], "explanation": str}`.
        The metrics of a point:

        - `reduction_kf_only_pct`, `reduction_pct`: contact()'s reductions of the
          whole-run peak torque-sensor value by the kf-only and by both routes, %
        - `reduction_kf_only_impact_pct`: the same for each arm's peak within IMPACT_S
          of its own first contact, %
        - `kf_drop_ms_without`, `kf_drop_ms_kf_only`, `kf_drop_ms_with`: ms from an
          arm's first contact to Kf < KF_DROP_FACTOR·Jc_min, searched from 5 ms before
          it (-5: already low); None if never
        - `kf_floor_torque_nm` (τ* of :func:`kf_floor_torque_nm`, N·m), `kf_floor_kgm2`
          (KF_DROP_FACTOR·Jc_min), `peak_without_Nm` and `peak_time_ms` (the impact
          without τ̂bl, ms after contact), `kf_floor_over_peak` (τ*/peak)
        - `kf_free_min_kf_only_kgm2`: least Kf of the kf-only arm in free motion just
          before contact; `soft_before_contact`: it is below the floor (τ̂bl noise, not
          contact, dropped Kf)
        - `contact`: the wall was hit (else only the reductions are given)

        runs: {name: [{arm: {signal: array}} per value], 'baseline': {arm: ...},
        'combined': [...]}, each a window WINDOW_S around the contact, with
        `t_from_contact_s` added.
    """
    jobs = [(setup, {}, 0)]
    index = []
    for name, section, field, values in sweeps:
        current = _current(setup, section, field)
        entries = [(current, True)] + [(v, False) for v in values if v != current]
        for value, is_default in entries:
            if is_default:
                index.append((name, value, True, 0))
                continue
            changes, delay = _changes(setup, section, field, value)
            index.append((name, value, False, len(jobs)))
            jobs.append((setup, changes, delay))
    first_combined = len(jobs)
    for changes in combined:
        jobs.append((setup, changes, 0))
    results = run_parallel(setup, _point, jobs)
    summary = {'baseline': results[0][0], 'sweeps': {}, 'combined': []}
    runs = {'baseline': results[0][1], 'combined': []}
    for name, value, is_default, job in index:
        metrics, windowed = results[job]
        summary['sweeps'].setdefault(name, []).append(
            {'value': float(value), 'default': is_default, **metrics})
        runs.setdefault(name, []).append(windowed)
    for changes, (metrics, windowed) in zip(combined, results[first_combined:]):
        summary['combined'].append({'changes': changes, **metrics})
        runs['combined'].append(windowed)
    summary['explanation'] = explanation(summary)
    return summary, runs


def _best(entries):
    ok = [e for e in entries if e.get('contact') and e['reduction_kf_only_pct'] is not None]
    return max(ok, key=lambda e: e['reduction_kf_only_pct']) if ok else None


def explanation(summary):
    """The paragraph for the README, with the numbers of `summary`."""
    b = summary['baseline']
    sweeps = summary['sweeps']
    parts = [
        f"With the paper's route (τ̂bl into the Kf schedule only) the contact peak "
        f"falls by {b['reduction_kf_only_pct']:.1f} % here (both routes: "
        f"{b['reduction_pct']:.1f} %). "
        f"The route can only make Kf fall earlier, and Kf reaches its floor "
        f"({KF_DROP_FACTOR:g}·Jc_min) at |τ̂| = {b['kf_floor_torque_nm']:.2f} N·m, "
        f"{100.0 * b['kf_floor_over_peak']:.0f} % of the {b['peak_without_Nm']:.1f} N·m "
        f"impact that peaks {b['peak_time_ms']:.1f} ms after contact: the MEDOB alone gets "
        f"there after {b['kf_drop_ms_without']:.1f} ms, τ̂bl after "
        f"{b['kf_drop_ms_kf_only']:.1f} ms, while the retreat τ̂ext/Kf is still tiny."]
    a = _best(sweeps.get('a_per_nm', []))
    if a is not None:
        parts.append(
            f"What sets the gain is that ratio τ*/peak: with a = {a['value']:g} /N·m "
            f"(τ* = {a['kf_floor_torque_nm']:.1f} N·m) the MEDOB-only drop comes at "
            f"{a['kf_drop_ms_without']:.1f} ms, near the peak, τ̂bl's at "
            f"{a['kf_drop_ms_kf_only']:.1f} ms, and the kf-only reduction is "
            f"{a['reduction_kf_only_pct']:.1f} %.")
    speed = [e for e in sweeps.get('contact_speed_rad_s', []) if e.get('contact')]
    if speed:
        slow = min(speed, key=lambda e: e['value'])
        parts.append(
            f"The same comes back at the paper's a when the impact is weaker: at "
            f"{slow['value']:g} rad/s (peak {slow['peak_without_Nm']:.1f} N·m) it is "
            f"{slow['reduction_kf_only_pct']:.1f} %.")
    others = []
    for name in ('g_medob_rad_s', 'transport_delay_ms', 'jc_min_kgm2', 'counts_per_rev_m',
                 'wall_stiffness_nm_rad', 'ate_gate_nm'):
        entries = [e for e in sweeps.get(name, []) if e.get('contact')]
        if entries:
            top = max(e['reduction_kf_only_impact_pct'] for e in entries)
            others.append(f'{name} ≤ {top:.1f} %')
    if others:
        parts.append(
            "The other candidates leave the impact's kf-only reduction small ("
            + ', '.join(others) + "): a slower MEDOB or a transport delay also delays "
            "τ̂ext, the impedance's own input, so an earlier Kf has nothing to act on; a "
            "coarse load encoder gains only by letting the quantisation noise of "
            "τ̂bl = Jl·ë drop Kf before the contact (soft in free motion).")
    for c in summary.get('combined', []):
        if c.get('contact'):
            desc = ', '.join(f'{k} = {v:g}' for fields in c['changes'].values()
                             for k, v in fields.items())
            parts.append(f"With {desc} it reaches {c['reduction_kf_only_pct']:.1f} %.")
    parts.append(
        "So the difference from the rig is the schedule's torque scale against the "
        "impact's: the paper's ~10 % needs the MEDOB alone to cross the schedule's "
        "transition late in the impact, which this model's gear-stiff ~14 N·m impact at "
        "2 rad/s does not give with a = 17.")
    return ' '.join(parts)


# -- figures ---------------------------------------------------------------------------

def _log_x(ax):
    from matplotlib.ticker import NullFormatter
    ax.set_xscale('log')
    ax.xaxis.set_minor_formatter(NullFormatter())


LOG_AXES = ('a_per_nm', 'g_medob_rad_s', 'jc_min_kgm2', 'counts_per_rev_l',
            'counts_per_rev_m', 'wall_stiffness_nm_rad', 'contact_speed_rad_s')


def ate_route_figures(summary, runs, directory):
    """`ate_route_sweeps.png` (kf-only and both-routes reduction against each swept
    parameter, and against τ*/peak) and `ate_route_kf.png` (Kf and the sensor torque
    near contact, without τ̂bl and with it in the schedule, at the default a and at the
    a that gives the largest kf-only reduction). Returns the paths."""
    plt = pyplot()
    os.makedirs(directory, exist_ok=True)
    sweeps = summary['sweeps']
    names = list(sweeps)
    cols = 5
    rows = (len(names) + 1 + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.8 * rows), squeeze=False)
    flat = axes.ravel()
    for ax, name in zip(flat, names):
        entries = sorted((e for e in sweeps[name] if e.get('contact')),
                         key=lambda e: e['value'])
        x = [e['value'] for e in entries]
        ax.plot(x, [e['reduction_kf_only_pct'] for e in entries], 'o-',
                label='Kf schedule only (paper)')
        ax.plot(x, [e['reduction_kf_only_impact_pct'] for e in entries], 'x:', color='C0',
                label='same, impact peak')
        ax.plot(x, [e['reduction_pct'] for e in entries], 's--', color='C1',
                label='schedule + impedance')
        for e in entries:
            if e['default']:
                ax.axvline(e['value'], color='0.6', lw=0.8)
        ax.axhline(PAPER_REDUCTION_PCT, color='k', lw=0.8, ls=':')
        soft = [e for e in entries if e.get('soft_before_contact')]
        if soft:
            ax.plot([e['value'] for e in soft], [e['reduction_kf_only_pct'] for e in soft],
                    'o', ms=11, mfc='none', mec='r', label='kf-only soft before contact')
            ax.legend(fontsize=7)
        if name in LOG_AXES and x and min(x) > 0:
            _log_x(ax)
        ax.set_xlabel(name)
        ax.set_ylabel('peak reduction [%]')
        ax.grid(True, alpha=0.4)
    ax = flat[len(names)]
    for name, marker in (('a_per_nm', 'o'), ('contact_speed_rad_s', 's'),
                         ('jc_min_kgm2', '^'), ('wall_stiffness_nm_rad', 'v')):
        entries = [e for e in sweeps.get(name, []) if e.get('contact')
                   and e.get('kf_floor_over_peak') is not None]
        ax.plot([e['kf_floor_over_peak'] for e in entries],
                [e['reduction_kf_only_impact_pct'] for e in entries], marker, label=name)
    ax.axhline(PAPER_REDUCTION_PCT, color='k', lw=0.8, ls=':')
    _log_x(ax)
    ax.set_xlabel('τ* / impact peak (τ*: Kf = 2·Jc_min)')
    ax.set_ylabel('kf-only reduction [%]')
    ax.legend(fontsize=7)
    ax.grid(True, alpha=0.4)
    for extra in flat[len(names) + 1:]:
        extra.axis('off')
    flat[0].legend(fontsize=7)
    paths = [save_figure(fig, directory, 'ate_route_sweeps.png')]

    a_entries = sweeps.get('a_per_nm', [])
    best = _best(a_entries)
    picks = [(i, e) for i, e in enumerate(a_entries) if e['default'] or e is best]
    if picks and 'a_per_nm' in runs:
        fig, axes = plt.subplots(2, len(picks), figsize=(5.5 * len(picks), 6),
                                 sharex=True, squeeze=False)
        for col, (i, e) in enumerate(picks):
            arms = runs['a_per_nm'][i]
            if not arms:
                continue
            for arm, style in (('without', '-'), ('with_kf_only', '--'), ('with', ':')):
                r = arms[arm]
                t = r['t_from_contact_s'] * 1e3
                axes[0, col].semilogy(t, r['kf'], style, label=arm)
                axes[1, col].plot(t, r['tau_sensor_nm'], style, label=arm)
            axes[0, col].axhline(e['kf_floor_kgm2'], color='0.5', lw=0.8,
                                 label=f'{KF_DROP_FACTOR:g}·Jc_min')
            axes[0, col].set_title(f"a = {e['value']:g} /N·m: kf-only "
                                   f"{e['reduction_kf_only_pct']:.1f} %, both "
                                   f"{e['reduction_pct']:.1f} %")
            axes[0, col].set_ylabel('Kf [kg·m²]')
            axes[1, col].set_ylabel('torque sensor [N·m]')
            axes[1, col].set_xlabel('time from contact [ms]')
            axes[1, col].set_xlim(-2.0, 12.0)
            for ax in axes[:, col]:
                ax.grid(True, alpha=0.4)
                ax.legend(fontsize=8)
        paths.append(save_figure(fig, directory, 'ate_route_kf.png'))
    return paths
