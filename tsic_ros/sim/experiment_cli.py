"""`tsic-experiment friction|table3|contact|all`: the paper's experiments in simulation."""

import argparse
import json
import sys

from tsic_ros.config import apply_overrides, load_file
from tsic_ros.exceptions import TsicError

NAMES = ('friction', 'table3', 'contact')


def build_parser():
    parser = argparse.ArgumentParser(
        prog='tsic-experiment',
        description='Reproduce the paper\'s experiments on the virtual actuator (SPEC §8).')
    parser.add_argument('experiment', choices=NAMES + ('all',))
    parser.add_argument('--json', action='store_true', help='machine output on stdout')
    parser.add_argument('--plot', metavar='DIR', help='write PNG figures into DIR')
    parser.add_argument('--config', metavar='FILE',
                        help='YAML with sections controller/plant/scenario/experiment')
    parser.add_argument('--set', metavar='SECTION.KEY=VALUE', action='append', default=[],
                        dest='overrides', help='override one config value (repeatable)')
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
    lines = [f'contact at {summary["speed_rad_s"]:.1f} rad/s    peak sensor [N·m]  '
             'peak estimate [N·m]']
    for arm in ('without', 'with', 'with_kf_only'):
        m = summary[arm]
        lines.append(f'  {arm:<20} {m["peak_sensor_Nm"]:>10.3f}  {m["peak_estimate_Nm"]:>14.3f}')
    lines.append(f'  reduction by ATE compensation: {summary["reduction_pct"]:.1f} % '
                 f'(Kf schedule only: {summary["reduction_kf_only_pct"]:.1f} %), '
                 f'angle RMS difference {summary["angle_rms_diff_rad"]:.4f} rad')
    return lines


def run(args):
    from tsic_ros.sim.experiments import EXPERIMENTS, SECTIONS, Setup

    config = load_file(args.config) if args.config else {}
    apply_overrides(config, args.overrides, SECTIONS)
    setup = Setup.from_config(config)
    names = NAMES if args.experiment == 'all' else (args.experiment,)
    results = {}
    for name in names:
        summary, runs = EXPERIMENTS[name](setup)
        if args.plot:
            from tsic_ros.sim.figures import experiment_figures
            summary['figures'] = experiment_figures(name, summary, runs, args.plot)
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
    args = build_parser().parse_args(argv)
    try:
        return run(args)
    except TsicError as exc:
        print(f'tsic-experiment: error: {exc}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == '__main__':
    sys.exit(main())
