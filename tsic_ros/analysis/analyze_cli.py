"""`tsic-analyze`: metrics and figures of recorded runs.

    tsic-analyze BAG [--json] [--plot DIR] [--ratio N] [--onset-threshold NM]
                     [--kf-fraction F]
    tsic-analyze compare A B [--json] [--plot DIR] [...]

BAG is a rosbag2 directory (MCAP storage) or a single .mcap file; a bag cut short by a crash
is read up to its last complete chunk. A table is printed by default, `--json` prints one
JSON object on stdout. `--plot DIR` writes PNG figures (cf. the paper's Figs. 10, 12, 13)
and prints their paths. `compare` takes the baseline A and the run B (e.g. with backlash
compensation): contact-force reduction in percent of A's peak torque-sensor value and the
RMS difference of the angle responses.

Bad input (missing path, not MCAP, empty bag, needed topics missing) prints one line on
stderr and exits with 2.
"""

import json
import math
import sys

from tsic_ros import topics
from tsic_ros.analysis import metrics
from tsic_ros.bag.run import load_run
from tsic_ros.console import ArgumentParser, run_cli

PROG = 'tsic-analyze'


def _common(parser):
    parser.add_argument('--json', action='store_true', help='print JSON on stdout')
    parser.add_argument('--plot', metavar='DIR', help='write PNG figures into DIR')
    parser.add_argument('--ratio', type=float, default=metrics.DEFAULT_RATIO,
                        help='reduction ratio n for θm/n − θl (default %(default)s)')
    parser.add_argument('--onset-threshold', type=float,
                        default=metrics.DEFAULT_ONSET_THRESHOLD_NM, metavar='NM',
                        help='|torque sensor| that marks contact onset, Nm '
                             '(default %(default)s; ground truth wins when recorded)')
    parser.add_argument('--kf-fraction', type=float, default=metrics.DEFAULT_KF_FRACTION,
                        metavar='F',
                        help='detection when Kf has fallen this fraction of the way from '
                             'its free-motion value to its minimum (default %(default)s)')


def _parsers():
    single = ArgumentParser(prog=PROG, description='Metrics and figures of a recorded run.')
    single.add_argument('bag', help='bag directory or .mcap file')
    _common(single)
    pair = ArgumentParser(prog=f'{PROG} compare',
                          description='Compare a baseline run A with a run B.')
    pair.add_argument('bag_a', metavar='A', help='baseline bag')
    pair.add_argument('bag_b', metavar='B', help='bag of the run to compare (e.g. with '
                                                 'backlash compensation)')
    _common(pair)
    return single, pair


def _fmt(value, unit='', digits=4):
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return '-'
    if isinstance(value, float):
        text = f'{value:.{digits}g}'
    else:
        text = str(value)
    return f'{text} {unit}'.rstrip()


_ROWS = (
    ('time span', 'time_span_s', 's'),
    ('tracking RMSE', 'tracking_rmse_rad', 'rad'),
    ('tracking max error', 'tracking_max_error_rad', 'rad'),
    ('peak |torque sensor|', 'peak_sensor_torque_nm', 'Nm'),
    ('peak |MEDOB estimate|', 'peak_estimate_torque_nm', 'Nm'),
    ('estimation error RMSE', 'estimation_error_rmse_nm', 'Nm'),
    ('contact onset', 'contact_onset_s', 's'),
    ('detection latency', 'detection_latency_s', 's'),
    ('Kf free motion', 'kf_free', 'kg·m²'),
    ('Kf min', 'kf_min', 'kg·m²'),
    ('Kf max', 'kf_max', 'kg·m²'),
)


def _table(result):
    lines = [f'bag: {result["bag"]}']
    if result.get('truncated_files'):
        lines.append(f'  (cut short, read up to the last complete chunk: '
                     f'{", ".join(result["truncated_files"])})')
    for label, key, unit in _ROWS:
        extra = ''
        if key == 'estimation_error_rmse_nm' and result.get(key) is not None:
            extra = f'  ({result["estimation_matched_samples"]} matched samples)'
        if key == 'contact_onset_s' and result.get('contact_onset_source'):
            extra = f'  ({result["contact_onset_source"].replace("_", " ")})'
        lines.append(f'  {label:<24}{_fmt(result.get(key), unit)}{extra}')
    lines.append(f'  {"messages":<24}{result["message_count"]}')
    for topic, count in sorted(result['message_counts'].items()):
        lines.append(f'    {topic:<34}{count}')
    return '\n'.join(lines)


def _single_result(run, args):
    result = {'bag': run.path}
    result.update(metrics.run_metrics(run, args.onset_threshold, args.kf_fraction))
    result['message_count'] = run.message_count
    result['message_counts'] = dict(run.counts)
    result['truncated_files'] = list(run.truncated)
    return result


def _print_json(obj):
    print(json.dumps(obj, indent=2, sort_keys=False, allow_nan=False))


def _fields(args):
    """The fields to read: what the metrics use, every field for plots."""
    return None if args.plot else metrics.RUN_FIELDS


def _analyze(args):
    run = load_run(args.bag, require=(topics.CONTROLLER_STATE,), fields=_fields(args))
    result = _single_result(run, args)
    if args.plot:
        from tsic_ros.analysis import plots
        result['plots'] = plots.plot_run(run, args.plot, args.ratio,
                                         onset=result.get('contact_onset_s'))
    if args.json:
        _print_json(result)
    else:
        print(_table(result))
        for path in result.get('plots', []):
            print(f'wrote {path}')
    return 0


def _compare(args):
    need = (topics.CONTROLLER_STATE, topics.TORQUE_SENSOR)
    run_a = load_run(args.bag_a, require=need, fields=_fields(args))
    run_b = load_run(args.bag_b, require=need, fields=_fields(args))
    out = metrics.compare(run_a, run_b, args.onset_threshold, args.kf_fraction)
    result = {
        'baseline': dict(_single_result(run_a, args)),
        'compensated': dict(_single_result(run_b, args)),
        'contact_force_reduction_pct': out['contact_force_reduction_pct'],
        'angle_rms_difference_rad': out['angle_rms_difference_rad'],
        'common_time_span_s': out['common_time_span_s'],
    }
    if args.plot:
        from tsic_ros.analysis import plots
        result['plots'] = plots.plot_compare(run_a, run_b, args.plot, args.ratio,
                                             labels=('A (baseline)', 'B'))
    if args.json:
        _print_json(result)
    else:
        print('A (baseline)')
        print(_table(result['baseline']))
        print('B')
        print(_table(result['compensated']))
        print('comparison')
        print(f'  {"contact-force reduction":<24}'
              f'{_fmt(result["contact_force_reduction_pct"], "% of peak A", 3)}')
        print(f'  {"angle RMS difference":<24}'
              f'{_fmt(result["angle_rms_difference_rad"], "rad")}'
              f'  (over {result["common_time_span_s"]:.3g} s)')
        for path in result.get('plots', []):
            print(f'wrote {path}')
    return 0


def main(argv=None):
    """Entry point of `tsic-analyze`; returns the exit code."""
    return run_cli(PROG, _main, list(sys.argv[1:] if argv is None else argv))


def _main(argv):
    single, pair = _parsers()
    if argv and argv[0] == 'compare':
        return _compare(pair.parse_args(argv[1:]))
    return _analyze(single.parse_args(argv))


if __name__ == '__main__':
    sys.exit(main())
