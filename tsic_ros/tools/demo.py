"""`tsic-demo`: the main job on any machine, in under two minutes.

Plant and controller close the loop over CAN (python-can's in-process `virtual` bus by
default, `--interface socketcan --channel vcan0` for a real bus), a recorder process
writes each run to a rosbag2 MCAP bag under `runs/`, and the analysis reads them back:

1. tracking: a quintic trajectory 0 → 1 rad in 2 s, published on the controller's topic;
2. contact without the ATE compensation: the link driven at 2 rad/s into a wall;
3. the same contact with it; then `tsic-analyze compare` of the two contact bags.
"""

import datetime
import os
import signal
import subprocess
import sys
import time

from tsic_ros import topics
from tsic_ros.console import ArgumentParser, die_with_parent, run_cli, stop_on
from tsic_ros.exceptions import TsicError

WALL_RAD = 1.6
SPEED_RAD_S = 2.0


def _progress(label, duration_s, start_s):
    state = {'last': -1.0}

    def show(t_s):
        done = t_s - start_s
        if done - state['last'] >= 0.25 or done >= duration_s:
            state['last'] = done
            print(f'\r  {label}: {min(done, duration_s):4.2f} / {duration_s:.2f} s simulated',
                  end='', flush=True)
    return show


def _start_recorder(bag):
    cmd = [os.path.join(os.path.dirname(sys.executable), 'tsic-recorder'), '--ros-args',
           '-p', f'bag:={bag}', '-p', 'use_sim_time:=true', '--log-level', 'warn']
    return subprocess.Popen(cmd, preexec_fn=die_with_parent())


def _stop_recorder(proc):
    # SIGTERM, not SIGINT: it stops a recording as SIGINT does, and a recorder still
    # importing (the demo stopped at once) dies of it quietly, without a traceback.
    proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(60)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait()


def record_run(bag, label, args, phases, controller=None, plant=None):
    """One rig and one recorder; `phases` is [(points or None, sim duration s), ...]."""
    from tsic_ros.nodes.inprocess import InProcessRig, wait_for

    recorder = _start_recorder(bag)
    try:
        with InProcessRig(args.interface, args.channel, controller, plant) as rig:
            rig.wait_running()
            node = rig.controller
            # Every recorded topic matched before anything moves: the bags hold whole runs.
            wait_for(lambda: recorder.poll() is not None or (
                node.count_subscribers(topics.CONTROLLER_STATE) > 0
                and rig.plant.count_subscribers(topics.GROUND_TRUTH) > 0),
                60, 'the recorder to subscribe')
            if recorder.poll() is not None:
                raise TsicError(f'the recorder exited with {recorder.returncode}')
            total = sum(d for _, d in phases)
            show = _progress(label, total, rig.sim_time_s())
            for points, duration in phases:
                if points:
                    rig.follow(points)
                rig.run_for(duration, progress=show)
            print()
            if rig.loop.faulted:
                raise TsicError(f'the control loop faulted: {rig.loop.fault_reason}')
            # Let the recorder take what is still in flight before it stops.
            time.sleep(0.5)
    finally:
        code = _stop_recorder(recorder)
    if code != 0:
        raise TsicError(f'the recorder exited with {code}')
    return bag


class _Analysis:
    """`tsic-analyze ARGV` in a process of its own, started as soon as its bags exist, so
    that it runs beside the next recording (two cores); its output is printed in order."""

    def __init__(self, title, argv):
        self.title = title
        exe = os.path.join(os.path.dirname(sys.executable), 'tsic-analyze')
        self._proc = subprocess.Popen([exe, *argv], stdout=subprocess.PIPE,
                                      stderr=subprocess.PIPE, text=True,
                                      preexec_fn=die_with_parent())

    def report(self):
        """Print its output under its title; returns its exit code."""
        out, err = self._proc.communicate()
        print(f'\n== {self.title}')
        print(out, end='')
        print(err, end='', file=sys.stderr)
        sys.stdout.flush()
        return self._proc.returncode

    def stop(self):
        if self._proc.poll() is None:
            self._proc.kill()
            self._proc.wait()


def run(args):
    stamp = datetime.datetime.now().strftime('%Y_%m_%d-%H_%M_%S')
    out = os.path.join(args.out, f'demo_{stamp}')
    os.makedirs(out, exist_ok=True)
    print(f'tsic-demo: CAN {args.interface}:{args.channel or "(private)"}, bags in {out}')
    ramp = 0.5
    approach = [(ramp, 1.0 + 0.5 * SPEED_RAD_S * ramp, SPEED_RAD_S)]
    wall = {'scenario.wall': True, 'scenario.wall_angle_rad': WALL_RAD}
    plots = os.path.join(out, 'plots')
    analyses = []
    try:
        tracking = record_run(os.path.join(out, 'tracking'), 'tracking', args,
                              [([(2.0, 1.0)], 2.5)])
        analyses.append(_Analysis('tracking', [tracking, '--plot',
                                               os.path.join(plots, 'tracking')]))
        contact_runs = {}
        for name, ate in (('contact_without_ate', False), ('contact_with_ate', True)):
            contact_runs[name] = record_run(
                os.path.join(out, name), name, args,
                [([(1.0, 1.0)], 1.5), (approach, 0.8)],
                controller={'control.ate_compensation': ate,
                            'control.ate_in_impedance': ate},
                plant=wall)
        without, with_ate = contact_runs['contact_without_ate'], contact_runs['contact_with_ate']
        analyses.append(_Analysis('contact with ATE compensation',
                                  [with_ate, '--plot', os.path.join(plots, 'contact')]))
        analyses.append(_Analysis('contact: without vs with ATE compensation',
                                  ['compare', without, with_ate, '--plot',
                                   os.path.join(plots, 'compare')]))
        status = 0
        for analysis in analyses:
            status = analysis.report() or status
        return status
    finally:
        for analysis in analyses:
            analysis.stop()


def main(argv=None):
    # A SIGTERM stops the demo as Ctrl-C does: its recorder and analyses stop with it
    # (and die with it, by die_with_parent, if it is killed outright).
    stop_on(signal.SIGTERM)
    return run_cli('tsic-demo', _main, argv)


def _main(argv):
    parser = ArgumentParser(prog='tsic-demo', description=__doc__.split('\n')[0])
    parser.add_argument('--interface', default='virtual', help='python-can interface')
    parser.add_argument('--channel', default=None,
                        help='CAN channel (default: a private virtual channel)')
    parser.add_argument('--out', default='runs', help='folder for the bags and plots')
    args = parser.parse_args(argv)
    if args.interface != 'virtual' and not args.channel:
        parser.error('--channel is needed with a real interface (e.g. vcan0)')
    from tsic_ros.nodes.ros_params import check_interface

    # Before any folder or process: an unknown interface is one line, nothing left behind.
    check_interface(args.interface, '--interface')
    return run(args)


if __name__ == '__main__':
    sys.exit(main())
