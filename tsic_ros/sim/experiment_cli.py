"""`tsic-experiment friction|table3|contact|rest|all`: the experiments in simulation.

The paper's three (`all` runs them); `rest`: each feedback law at rest after a move;
`reflex`: the wall with the collision reflex (each reaction) and without;
`stability`: describing functions and the linearised loop (python-control); `ate_route`:
why τ̂bl into the Kf schedule alone (the paper's route) gives little here.

`--config` takes the nodes' own parameter files (`config/controller.yaml`,
`config/plant.yaml`) or plain sectioned YAML, several of them merged in order; what the
experiments do not use is listed at `--verbose`.
"""

import json
import sys

from tsic_ros.config import apply_overrides, load_file
from tsic_ros.console import ArgumentParser, note, run_cli

PROG = 'tsic-experiment'
PAPER = ('friction', 'table3', 'contact')
NAMES = PAPER + ('rest', 'stability', 'ate_route', 'reflex')


def build_parser():
    parser = ArgumentParser(
        prog=PROG,
        description='The paper\'s experiments on the virtual actuator (SPEC §8; `all` runs '
                    'them) and the analyses of this package\'s control law.')
    parser.add_argument('experiment', choices=NAMES + ('all',))
    parser.add_argument('--json', action='store_true', help='machine output on stdout')
    parser.add_argument('--plot', metavar='DIR', help='write PNG figures into DIR')
    parser.add_argument('--config', metavar='FILE', action='append', default=[],
                        help='YAML with sections control/loop/plant/scenario/experiment, '
                             'or a node\'s ROS 2 parameter file (repeatable: later wins)')
    parser.add_argument('--set', metavar='SECTION.KEY=VALUE', action='append', default=[],
                        dest='overrides', help='override one config value (repeatable)')
    parser.add_argument('--verbose', action='store_true',
                        help='note on stderr what the config holds that is not used')
    return parser


def format_table(name, summary):
    """Human-readable lines for one experiment's summary."""
    if name == 'friction':
        t, f, e = summary['true'], summary['identified'], summary['error_pct']
        return [
            'friction identification (motor side)   true        identified   error',
            f'  Dv      [N·m·s/rad]               {t["Dv"]:.4e}  {f["Dv"]:.4e}   '
            f'{e["Dv"]:.1f} %',
            f'  tau_fc  [N·m]                     {t["tau_fc"]:.4e}  {f["tau_fc"]:.4e}   '
            f'{e["tau_fc"]:.1f} %']
    if name == 'table3':
        lines = [f'Table III (Jn = {summary["Jn"]:.4f} kg·m²)',
                 '  case  Jc/Jn      Jc [kg·m²]  RMSE [rad]  deflection [rad]  response']
        for row in summary['cases']:
            lines.append(f'  {row["case"]:>4}  {row["ratio"]:<9g}  {row["Jc"]:<10.4g}  '
                         f'{row["rmse_rad"]:<10.4f}  {row["deflection_rad"]:<16.4f}  '
                         f'{row["response"]}')
        p = summary['proposed']
        lines.append(f'  proposed Kf                   {p["rmse_rad"]:<10.4f}  '
                     f'{p["deflection_rad"]:<16.4f}  {p["response"]}')
        return lines
    if name == 'stability':
        from tsic_ros.sim.stability import stability_table
        return stability_table(summary)
    if name == 'ate_route':
        lines = ['ATE route: reduction of the contact peak by τ̂bl into the Kf schedule only '
                 '(kf-only) and into the impedance too (both), %',
                 '  swept                    value       kf-only    both   Kf floor at [ms] '
                 'without / kf-only']
        for sweep, points in summary['sweeps'].items():
            for p in points:
                drops = '/'.join('-' if p[k] is None else f'{p[k]:.1f}'
                                 for k in ('kf_drop_ms_without', 'kf_drop_ms_kf_only'))
                mark = '*' if p['default'] else ' '
                lines.append(f'  {sweep:<22} {p["value"]:>10.4g}{mark}  '
                             f'{p["reduction_kf_only_pct"]:>8.2f}  {p["reduction_pct"]:>6.2f}'
                             f'   {drops}')
        lines.append('  (* the configured value)')
        lines.append('  ' + summary['explanation'])
        return lines
    if name == 'reflex':
        lines = [f'collision reflex on the wall: |tau_hat| > {summary["torque_nm"]:g} N·m for '
                 f'{summary["cycles"]} periods',
                 '  reaction  peak sensor [N·m]  reduction  detected after contact [ms]'
                 '  contact at the end [N·m]']
        for arm in ('without', 'comply', 'stop', 'fault'):
            m = summary[arm]
            late = ('-' if m['detected_s'] is None
                    else f'{1e3 * (m["detected_s"] - m["contact_s"]):.1f}')
            lines.append(f'  {arm:<8}  {m["peak_sensor_Nm"]:>17.3f}  {m["reduction_pct"]:>8.1f} %'
                         f'  {late:>26}  {m["final_contact_Nm"]:>24.3f}')
        return lines
    if name == 'rest':
        lines = [f'at rest after a move (default feedback: {summary["default"]}), mrad and s',
                 '  feedback     load p2p  motor p2p  static error  period'
                 '  | with gravity: load p2p  motor p2p  static error']
        for law, m in summary['laws'].items():
            g = m['gravity']
            period = '-' if m['period_s'] is None else f'{m["period_s"]:.2f}'
            lines.append(f'  {law:<11} {1e3 * m["load_p2p_rad"]:>9.3f}  '
                         f'{1e3 * m["motor_p2p_rad"]:>9.3f}  '
                         f'{1e3 * m["static_error_rad"]:>12.3f}  {period:>6}  | '
                         f'{1e3 * g["load_p2p_rad"]:>22.3f}  {1e3 * g["motor_p2p_rad"]:>9.3f}  '
                         f'{1e3 * g["static_error_rad"]:>12.3f}')
        return lines
    lines = [f'contact at {summary["speed_rad_s"]:.1f} rad/s    peak sensor [N·m]  '
             'peak estimate [N·m]']
    for arm in ('without', 'with', 'with_kf_only'):
        m = summary[arm]
        lines.append(f'  {arm:<20} {m["peak_sensor_Nm"]:>10.3f}  {m["peak_estimate_Nm"]:>14.3f}')
    lines.append(f'  reduction by ATE compensation: {summary["reduction_pct"]:.1f} % '
                 f'(Kf schedule only: {summary["reduction_kf_only_pct"]:.1f} %), '
                 f'angle RMS difference {summary["angle_rms_diff_rad"]:.4f} rad')
    return lines


def ignored_note(config):
    """The --verbose line: what of `config` (a :class:`~tsic_ros.config.Config`) is unused.

    :returns: the text, or None when everything is used
    """
    from tsic_ros.sim.experiments import ignored

    sections, keys = ignored(config.sections)
    parts = []
    if sections:
        parts.append('sections ' + ', '.join(sections))
    if keys:
        parts.append('keys ' + ', '.join(keys))
    if config.scalars:
        parts.append('node parameters ' + ', '.join(config.scalars))
    if not parts:
        return None
    return 'not used by the experiments (ignored): ' + '; '.join(parts)


def figures_of(name, summary, runs, directory, setup):
    """Write experiment `name`'s figures into `directory`; returns their paths."""
    if name == 'stability':
        from tsic_ros.sim.stability_figures import stability_figures
        return stability_figures(summary, runs, directory)
    if name == 'ate_route':
        from tsic_ros.sim.ate_route import ate_route_figures
        return ate_route_figures(summary, runs, directory)
    from tsic_ros.sim.figures import experiment_figures
    return experiment_figures(name, summary, runs, directory, setup.plant.n)


def run(args):
    from tsic_ros.sim.experiments import EXPERIMENTS, SECTIONS, Setup

    config = load_file(*args.config)
    apply_overrides(config.sections, args.overrides, SECTIONS)
    setup = Setup.from_config(config.sections)
    if args.verbose:
        text = ignored_note(config)
        if text:
            note(PROG, text)
    names = PAPER if args.experiment == 'all' else (args.experiment,)
    results = {}
    for name in names:
        summary, runs = EXPERIMENTS[name](setup)
        if args.plot:
            summary['figures'] = figures_of(name, summary, runs, args.plot, setup)
        results[name] = summary
        if not args.json:
            print('\n'.join(format_table(name, summary)))
            for path in summary.get('figures', ()):
                print(f'  figure: {path}')
            sys.stdout.flush()
    if args.json:
        out = results if args.experiment == 'all' else results[args.experiment]
        print(json.dumps(out, indent=2))
    return 0


def main(argv=None):
    return run_cli(PROG, lambda: run(build_parser().parse_args(argv)))


if __name__ == '__main__':
    sys.exit(main())
