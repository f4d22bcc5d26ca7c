"""`tsic-calibrate`: measure an actuator through the bus and write the controller's file.

The procedure is :mod:`tsic_ros.tools.calibration`; this is the command around it: the
joint's parameters from the controller's files, the bus (and with `--virtual` the
virtual plant in this process), the progress line on stderr, and the results:
`calibration.yaml` (a ROS 2 parameter file the controller takes after its own), the
report (`--json`, or text) and the figures (`--plot DIR`).
"""

import datetime
import json
import os
import sys

import numpy as np

from tsic_ros.config import apply_overrides, load_file, package_share_dir
from tsic_ros.console import ArgumentParser, run_cli
from tsic_ros.hal.virtual_drive import VirtualDrive
from tsic_ros.runtime.sections import SECTIONS, joint_parameters
from tsic_ros.tools.calibration import STEPS, CalibrationPlan, calibrate, truth_of
from tsic_ros.validation import build_dataclass

__all__ = ['PROG', 'format_report', 'main', 'parameter_file_text', 'write_figures']

PROG = 'tsic-calibrate'
EXIT_FAILED = 1


# -- the results -------------------------------------------------------------------------

def parameter_file_text(report, where, control):
    """`calibration.yaml`: the identified controller parameters, for any node name.

    Under gravity the weight's moment m·g·r is written as `control.link_mass_kg` for the
    configured `control.link_com_m` (only their product is seen), with the model on.
    """
    import yaml

    from tsic_ros.constants import GRAVITY_M_S2

    f, inertia, b = report.friction, report.inertia, report.backlash
    values = {'dv_nms_rad': f.dv_nms_rad, 'tau_fc_nm': f.tau_fc_nm,
              'jl_kgm2': inertia.jl_kgm2}
    if report.gravity:
        values['gravity_model'] = True
        values['link_mass_kg'] = inertia.moment_nm / (GRAVITY_M_S2 * control.link_com_m)
    values = {k: v if isinstance(v, bool) else float(f'{v:.4g}') for k, v in values.items()}
    body = {'/**': {'ros__parameters': {'control': values}}}
    stamp = datetime.datetime.now().astimezone().isoformat(timespec='seconds')
    measured = (f'backlash {b.backlash_rad:.6g} rad (± {b.spread_rad:.2g}), load encoder '
                f'offset {report.encoder_offset_counts} counts from θm/n at the middle of '
                'the gap,' if b is not None else f'backlash {report.backlash_note},')
    header = [
        f'# Written by {PROG} at {stamp} over {where}.',
        '# Give it after the controller\'s own file:',
        '#   tsic-controller --ros-args --params-file config/controller.yaml '
        '--params-file calibration.yaml',
        '# Measured, not parameters of the controller:',
        f'# {measured}',
        f'# lowest smooth speed {report.omega_dz_suggested_rad_s} rad/s at the motor '
        '(a suggestion for control.omega_dz_rad_s).']
    return '\n'.join(header) + '\n' + yaml.safe_dump(body, sort_keys=False)


def format_report(report):
    """Text lines: each value with its spread, and the truth when known."""
    d = report.as_dict()
    truth = report.truth or {}
    lines = [f'encoders: {"ok" if d["encoder_ok"] else "NOT OK"}'
             + (f' (slope {d["encoder_slope"]:.4f})' if 'encoder_slope' in d else '')]
    lines += [f'  {problem}' for problem in d.get('encoder_problems', [])]
    rows = [('backlash_rad', 'backlash b', 'rad'), ('dv_nms_rad', 'Dv', 'N·m·s/rad'),
            ('tau_fc_nm', 'tau_fc', 'N·m'), ('jl_kgm2', 'Jl', 'kg·m²'),
            ('gravity_moment_nm', 'm·g·r', 'N·m')]
    if d.get('backlash_note'):
        lines.append(f'backlash b  {d["backlash_note"]}')
    for key, label, unit in rows:
        if d.get(key) is None:
            continue
        value, spread = d[key]['value'], d[key].get('spread')
        text = f'{label:<11} {value:.5g} ± {spread:.2g} {unit}'
        if key in truth:
            error = 100.0 * (value - truth[key]) / truth[key]
            text += f'   (true {truth[key]:.5g}, {error:+.1f} %)'
        lines.append(text)
    if 'encoder_offset_counts' in d:
        text = (f'encoder offset {d["encoder_offset_counts"]} counts '
                f'({d["encoder_offset_rad"]["value"]:.3e} rad)')
        if 'encoder_offset_counts' in truth:
            text += f'   (true {truth["encoder_offset_counts"]})'
        lines.append(text)
    if d.get('omega_dz_suggested_rad_s') is not None:
        lines.append(f'lowest smooth speed {d["omega_dz_suggested_rad_s"]:.3g} rad/s '
                     '(motor): a dead zone for control.omega_dz_rad_s')
    lines.append(f'{d["cycles"]} cycles')
    if report.stopped:
        lines.append(f'STOPPED: {report.stopped}; torque zero, drive disabled')
    return lines


def write_figures(report, out_dir, n):
    """calibration_friction.png (as Fig. 4), calibration_backlash.png (the hysteresis),
    calibration_inertia.png (the fit of Jl); returns their paths."""
    from tsic_ros.sim.figures import friction_figure, pyplot, save_figure

    plt = pyplot()
    os.makedirs(out_dir, exist_ok=True)
    paths = []
    if report.friction is not None:
        f = report.friction
        pts = report.friction_points
        paths += friction_figure({
            'points': [[p['omega_m_rad_s'], p['tau_nm']] for p in pts if p['fit']],
            'unfitted': [[p['omega_m_rad_s'], p['tau_nm']] for p in pts if not p['fit']],
            'identified': {'Dv': f.dv_nms_rad, 'tau_fc': f.tau_fc_nm, 'offset': f.offset_nm}},
            out_dir, 'calibration_friction.png')
    if report.backlash_series is not None:
        s = report.backlash_series
        fig, ax = plt.subplots(figsize=(6, 4))
        # θm/n − θl rather than θl: the gap is a few mrad on a travel of a hundred.
        ax.plot(s['theta_m_rad'] / n * 1e3, (s['theta_m_rad'] / n - s['theta_l_rad']) * 1e3,
                lw=0.8)
        ax.set_xlabel('θm/n [mrad]')
        ax.set_ylabel('θm/n − θl [mrad]')
        ax.grid(True)
        ax.set_title(f'backlash b = {report.backlash.backlash_rad * 1e3:.3f} mrad '
                     f'(± {report.backlash.spread_rad * 1e3:.1g})')
        paths.append(save_figure(fig, out_dir, 'calibration_backlash.png'))
    if report.inertia is not None:
        fit = report.inertia_series
        fig, ax = plt.subplots(figsize=(6, 4))
        ax.plot(fit['alpha_l_rad_s2'], fit['tau_gear_nm'], '.', ms=1.5,
                label='n·(τm − Jm·θ̈m − τf) against θ̈l')
        grid = np.linspace(fit['alpha_l_rad_s2'].min(), fit['alpha_l_rad_s2'].max(), 2)
        ax.plot(grid, report.inertia.jl_kgm2 * grid, '-',
                label=f'Jl = {report.inertia.jl_kgm2:.4g} kg·m² (r² {report.inertia.r2:.3f})')
        ax.set_xlabel('θ̈l (filtered) [rad/s²]')
        ax.set_ylabel('gear torque to the load [N·m]')
        ax.grid(True)
        ax.legend(fontsize=8)
        paths.append(save_figure(fig, out_dir, 'calibration_inertia.png'))
    return paths


# -- the command -------------------------------------------------------------------------

def build_parser():
    parser = ArgumentParser(
        prog=PROG,
        description='Measure the encoders, backlash, friction and load inertia of one '
                    'joint through the bus and write the controller\'s calibration.yaml. '
                    'The controller must not be active on the same bus.')
    parser.add_argument('--params-file', metavar='FILE', action='append', default=[],
                        help='the controller\'s parameter file(s) (default: '
                             'config/controller.yaml); later files win')
    parser.add_argument('--set', metavar='SECTION.KEY=VALUE', action='append', default=[],
                        dest='overrides',
                        help='override a value: can.*, encoder.*, control.*, loop.*, '
                             'calibrate.*, and with --virtual plant.*, scenario.*')
    parser.add_argument('--virtual', action='store_true',
                        help='calibrate the virtual plant, run in this process on the bus '
                             '(adds its true values under "truth")')
    parser.add_argument('--interface', help='python-can interface (default: can.interface)')
    parser.add_argument('--channel', help='its channel (default: can.channel)')
    parser.add_argument('--out', default='calibration.yaml',
                        help='the parameter file to write (default: %(default)s)')
    parser.add_argument('--json', action='store_true', help='the report as JSON on stdout')
    parser.add_argument('--plot', metavar='DIR', help='write the figures into DIR')
    parser.add_argument('--quiet', action='store_true', help='no progress line')
    return parser


class _Progress:
    """One line on stderr: the step running and how far it is (rewritten on a tty)."""

    def __init__(self, enabled, stream=sys.stderr):
        self._enabled = enabled
        self._stream = stream
        self._tty = stream.isatty()
        self._last = None

    def __call__(self, step, fraction):
        if not self._enabled:
            return
        index = STEPS.index(step) + 1 if step in STEPS else 0
        percent = int(100 * fraction)
        if self._tty:
            self._stream.write(f'\r{PROG}: [{index}/{len(STEPS)}] {step:<9} {percent:3d} %')
            self._stream.flush()
        elif (step, percent // 25) != self._last:
            self._stream.write(f'{PROG}: [{index}/{len(STEPS)}] {step} {percent} %\n')
        self._last = (step, percent // 25)

    def done(self):
        if self._enabled and self._tty:
            self._stream.write('\n')


def _joint(args):
    files = args.params_file or [os.path.join(package_share_dir(), 'config',
                                              'controller.yaml')]
    config = load_file(*files)
    sections = {name: dict(body) for name, body in config.sections.items()}
    apply_overrides(sections, args.overrides, tuple(SECTIONS) + ('calibrate',))
    plan = build_dataclass(CalibrationPlan, sections.pop('calibrate', {}), 'calibrate')
    can = sections.setdefault('can', {})
    if args.interface:
        can['interface'] = args.interface
    if args.channel:
        can['channel'] = args.channel
    if args.virtual and not any(o.strip().startswith('loop.mode=') for o in args.overrides):
        # In lockstep with the plant in this process (a timer would skip the cycles a
        # stalled host loses, while the plant, which only steps on SYNC, would not).
        sections.setdefault('loop', {})['mode'] = 'free_run'
        if can.get('interface', 'virtual') == 'virtual' and not args.channel:
            can['channel'] = f'tsic-calibrate-{os.getpid()}'
    return joint_parameters(sections), plan


class _VirtualRig:
    """The virtual drive and plant on the calibration's bus, answering in this thread.

    Each frame the controller's link sends is one frame for the drive (SYNC or
    TORQUE_CMD): the link's `on_sent` hands the drive exactly that frame, through the bus
    (the kernel's on socketcan), so the lockstep needs no second thread to wake.
    """

    RECV_TIMEOUT_S = 1.0

    def __init__(self, joint):
        self.transport = joint.can.open()
        self.drive = VirtualDrive.for_joint(self.transport, joint, joint.loop.period_s)
        self.actuator = self.drive.actuator

    def serve_sent(self):
        self.drive.serve_one(self.RECV_TIMEOUT_S)

    def close(self):
        self.transport.close()


def _main(argv):
    args = build_parser().parse_args(argv)
    joint, plan = _joint(args)
    rig = _VirtualRig(joint) if args.virtual else None
    transport = None
    try:
        transport = joint.can.open()
        link = joint.drive_link(transport, supervise_heartbeat=False,
                                on_sent=rig.serve_sent if rig else None)
        progress = _Progress(not args.quiet)
        try:
            report = calibrate(link, joint, plan, progress)
        finally:
            progress.done()
    finally:
        if transport is not None:
            transport.close()
        if rig is not None:
            rig.close()
    if args.virtual:
        report.truth = truth_of(joint.plant, joint.scenario)
    where = f'{joint.can.interface} {joint.can.channel} (node {joint.can.node_id})'
    if report.complete:
        with open(args.out, 'w', encoding='utf-8') as handle:
            handle.write(parameter_file_text(report, where, joint.control))
    if args.plot:
        write_figures(report, args.plot, joint.control.n)
    if args.json:
        out = report.as_dict()
        if report.complete:
            out['parameter_file'] = os.path.abspath(args.out)
        print(json.dumps(out, indent=2))
        if report.stopped:  # the text report says it; in the JSON a user could miss it
            print(f'{PROG}: {report.stopped}; torque zero, drive disabled', file=sys.stderr)
    else:
        for line in format_report(report):
            print(line)
        if report.complete:
            print(f'wrote {args.out}')
    return 0 if report.complete else EXIT_FAILED


def main(argv=None):
    return run_cli(PROG, _main, sys.argv[1:] if argv is None else argv)


if __name__ == '__main__':
    sys.exit(main())
