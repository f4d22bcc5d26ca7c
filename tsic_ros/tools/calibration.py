"""The calibration's procedure: four steps run over the drive link (see `tsic-calibrate`).

It runs the controller's own loop (:class:`~tsic_ros.runtime.control_loop.ControlLoop`,
the same drive link, codec and encoders) with a motor-side servo in place of the joint
controller (:class:`~tsic_ros.control.motor_servo.MotorServo`: it needs none of the values
it is about to measure), through four steps:

1. encoders: θl against θm/n over a slow move (slope 1 within 1 %, the sign right);
2. backlash: slow passes back and forth; b from the jump of θm/n − θl at each reversal,
   and the encoders' offset from the middle of the gap;
3. friction: constant-speed runs both ways, the DOB estimate averaged per speed, Dv and
   τfc fitted (paper Fig. 4), and the lowest speed that runs smoothly (the dead zone);
4. load inertia: a sinusoidal speed about a mean, the gear torque against θ̈l
   (:func:`~tsic_ros.control.identification.inertia_regression`).

The math is in :mod:`tsic_ros.control.identification`; this module runs the moves and
stops at once (torque zero, drive disabled) on a fault or a limit; the command around it
is :mod:`tsic_ros.tools.calibrate`.
"""

import dataclasses
import math
import time

import numpy as np

from tsic_ros.control import identification as ident
from tsic_ros.control.friction import FrictionModel, fit_friction
from tsic_ros.control.motor_servo import MotorServo, ServoParams
from tsic_ros.constants import GRAVITY_M_S2
from tsic_ros.control.trajectory import Trajectory
from tsic_ros.exceptions import ConfigError, TsicError
from tsic_ros.runtime.control_loop import ControlLoop, Follow
from tsic_ros.validation import check_ranges, ranged

__all__ = ['STEPS', 'CalibrationFailed', 'CalibrationPlan', 'Report', 'calibrate',
           'truth_of']

STEPS = ('encoders', 'backlash', 'friction', 'inertia')


@dataclasses.dataclass(frozen=True)
class CalibrationPlan:
    """The moves of each step (the `calibrate.*` section); load side unless named motor."""

    encoder_move_rad: float = ranged(0.2, 0.001, 1.0, 'encoder check: move, rad')
    encoder_move_s: float = ranged(1.5, 0.05, 60.0, 'encoder check: its duration, s')
    backlash_amplitude_rad: float = ranged(0.05, 0.0005, 0.5, 'backlash: ± this, rad')
    backlash_pass_s: float = ranged(0.8, 0.05, 60.0, 'backlash: one pass, s')
    backlash_passes: int = ranged(6, 2, 100, 'backlash: passes (reversals + 1)')
    friction_min_speed_rad_s: float = ranged(20.0, 0.1, 10000.0, 'friction fit: motor, rad/s')
    friction_max_speed_rad_s: float = ranged(300.0, 0.1, 10000.0, 'friction fit: motor, rad/s')
    friction_points: int = ranged(6, 2, 100, 'friction fit: speeds')
    smooth_min_speed_rad_s: float = ranged(1.0, 0.01, 10000.0, 'dead zone: lowest speed tried')
    smooth_points: int = ranged(3, 0, 100, 'dead zone: speeds below the fit range')
    ripple_max: float = ranged(0.1, 0.0, 10.0, 'a smooth run: std(ω)/mean(ω) below this')
    friction_ramp_s: float = ranged(0.2, 0.01, 60.0, 'friction: ramp to speed, s')
    friction_hold_s: float = ranged(0.4, 0.05, 60.0, 'friction: time at speed, s')
    inertia_mean_speed_rad_s: float = ranged(0.8, 0.0, 100.0, 'inertia: mean speed, rad/s')
    inertia_amplitude_rad_s: float = ranged(0.6, 0.0, 100.0, 'inertia: speed amplitude, rad/s')
    inertia_frequency_hz: float = ranged(2.0, 0.1, 100.0, 'inertia: excitation, Hz')
    inertia_periods: int = ranged(4, 1, 1000, 'inertia: periods each way')
    inertia_filter_rad_s: float = ranged(30.0, 1.0, 10000.0, 'inertia fit: filter, rad/s')
    gravity: bool = False
    """The link hangs in a vertical plane: fit its weight (m·g·r, at control.horizontal_rad)
    with Jl; the backlash is then not measured."""
    settle_s: float = ranged(0.1, 0.0, 60.0, 'rest between moves, s')
    travel_rad: float = ranged(3.5, 0.0, 1000.0, 'stop beyond this travel from the start, rad')
    max_error_rad: float = ranged(0.02, 0.0, 100.0, 'stop when θm/n lags the command by this')
    step_timeout_s: float = ranged(900.0, 1.0, 86400.0, 'wall-clock limit of one step, s')

    def __post_init__(self):
        check_ranges(self)
        if self.friction_min_speed_rad_s >= self.friction_max_speed_rad_s:
            raise ConfigError('calibrate.friction_min_speed_rad_s must be below '
                              'calibrate.friction_max_speed_rad_s')

    def friction_speeds(self):
        """(smooth-check speeds, fit speeds), motor rad/s, each list increasing."""
        fit = np.linspace(self.friction_min_speed_rad_s, self.friction_max_speed_rad_s,
                          self.friction_points)
        low = np.geomspace(self.smooth_min_speed_rad_s, self.friction_min_speed_rad_s,
                           self.smooth_points + 1)[:-1] if self.smooth_points else []
        return [float(w) for w in low], [float(w) for w in fit]


class CalibrationFailed(TsicError):
    """A step could not finish: a fault, a limit, a failed check (exit status 1)."""


def _value(value, spread=None):
    out = {'value': value}
    if spread is not None:
        out['spread'] = spread
    return out


@dataclasses.dataclass
class Report:
    """What the steps found; :meth:`as_dict` is the `--json` output."""

    encoder: ident.EncoderCheck = None
    backlash: ident.BacklashResult = None
    backlash_note: str = ''
    encoder_offset_counts: int = None
    friction: object = None
    friction_points: list = dataclasses.field(default_factory=list)
    omega_dz_suggested_rad_s: float = None
    inertia: ident.InertiaFit = None
    load_rad_per_count: float = None
    gravity: bool = False
    cycles: int = 0
    stopped: str = ''
    truth: dict = None
    backlash_series: dict = None
    """The recording of the backlash passes, for its figure (not in the JSON)."""
    inertia_series: dict = None
    """The regression of the inertia step (θ̈l, gear torque), for its figure."""

    @property
    def complete(self):
        return self.inertia is not None and not self.stopped

    def as_dict(self):
        out = {'encoder_ok': bool(self.encoder and self.encoder.ok), 'complete': self.complete}
        if self.encoder is not None:
            out['encoder_slope'] = self.encoder.slope
            out['encoder_problems'] = list(self.encoder.problems)
        if self.backlash is not None:
            b = self.backlash
            out['backlash_rad'] = _value(b.backlash_rad, b.spread_rad)
            out['encoder_offset_rad'] = _value(-b.centre_rad, self.load_rad_per_count)
            out['encoder_offset_counts'] = self.encoder_offset_counts
        elif self.backlash_note:
            out['backlash_rad'] = None
            out['backlash_note'] = self.backlash_note
        if self.friction is not None:
            f = self.friction
            out['dv_nms_rad'] = _value(f.dv_nms_rad, f.dv_spread_nms_rad)
            out['tau_fc_nm'] = _value(f.tau_fc_nm, f.tau_fc_spread_nm)
            out['friction_offset_nm'] = f.offset_nm
            out['omega_dz_suggested_rad_s'] = self.omega_dz_suggested_rad_s
            out['friction_points'] = self.friction_points
        if self.inertia is not None:
            out['jl_kgm2'] = _value(self.inertia.jl_kgm2, self.inertia.spread_kgm2)
            out['jl_fit_r2'] = self.inertia.r2
            if self.gravity:
                out['gravity_moment_nm'] = _value(self.inertia.moment_nm,
                                                  self.inertia.moment_spread_nm)
        out['cycles'] = self.cycles
        if self.stopped:
            out['stopped'] = self.stopped
        if self.truth is not None:
            out['truth'] = self.truth
        return out


# -- the moves ---------------------------------------------------------------------------

class _Recording:
    """Each cycle's sample, as the loop hands it over (list appends are atomic)."""

    def __init__(self):
        self.rows = []

    def __call__(self, sample):
        s = sample.state
        self.rows.append((sample.t_s, sample.theta_m_rad, sample.theta_l_rad,
                          sample.tau_m_nm, s.omega_m_rad_s, s.tau_dis_nm,
                          sample.theta_cmd_rad))

    @property
    def last_t_s(self):
        rows = self.rows
        return rows[-1][0] if rows else -math.inf

    def window(self, t0_s, t1_s):
        """{'t_s', 'theta_m_rad', 'theta_l_rad', 'tau_m_nm', 'omega_m_rad_s',
        'tau_dis_nm', 'theta_cmd_rad'}: numpy arrays of the cycles with t0 ≤ t < t1."""
        rows = np.array([r for r in self.rows[:] if t0_s <= r[0] < t1_s])
        names = ('t_s', 'theta_m_rad', 'theta_l_rad', 'tau_m_nm', 'omega_m_rad_s',
                 'tau_dis_nm', 'theta_cmd_rad')
        if rows.size == 0:
            return {name: np.empty(0) for name in names}
        return {name: rows[:, i] for i, name in enumerate(names)}


class _Session:
    """The loop with the servo on a drive link, and one move after another on it."""

    def __init__(self, link, encoders, loop_config, servo_params, plan, progress):
        self.recording = _Recording()
        self.loop = ControlLoop(link, MotorServo(servo_params), encoders[0], encoders[1],
                                loop_config, publish=self.recording)
        self.plan = plan
        self.progress = progress

    def start(self):
        self.loop.start()
        self._wait(lambda: self.recording.rows, 'the first reply from the drive', 'start')

    def stop(self):
        self.loop.stop()

    def move(self, step, make, fraction=(0.0, 1.0)):
        """Follow the trajectory `make(t0_s, p0_rad)` → (trajectory, duration_s) to its end
        and rest `settle_s`; returns (t0_s, t1_s). `fraction`: this move's share of the step.

        :raises CalibrationFailed: on a loop fault (its reason) or the step's time limit.
        """
        box = {}

        def build(t_now_s, current):
            trajectory, duration = make(t_now_s, current[0])
            box['t'] = (t_now_s, t_now_s + duration)
            return trajectory

        self.loop.submit(Follow(build))
        settle = self.plan.settle_s

        def done():
            if 't' not in box:
                return False
            t0, t1 = box['t']
            now = self.recording.last_t_s
            share = min(max((now - t0) / max(t1 + settle - t0, 1e-9), 0.0), 1.0)
            self.progress(step, fraction[0] + share * (fraction[1] - fraction[0]))
            return now >= t1 + settle

        self._wait(done, f'the {step} step', step)
        return box['t']

    def _wait(self, condition, what, step):
        deadline = time.monotonic() + self.plan.step_timeout_s
        while not condition():
            if self.loop.faulted:
                raise CalibrationFailed(f'{step}: {self.loop.fault_reason}')
            if time.monotonic() > deadline:
                raise CalibrationFailed(f'{step}: timed out after '
                                        f'{self.plan.step_timeout_s:g} s waiting for {what}')
            time.sleep(0.02)
        if self.loop.faulted:
            raise CalibrationFailed(f'{step}: {self.loop.fault_reason}')


def _rest_to_rest(distance_rad, duration_s):
    def make(t0, p0):
        return Trajectory([t0, t0 + duration_s], [p0, p0 + distance_rad]), duration_s
    return make


def _passes(offsets_rad, pass_s):
    """Rest-to-rest passes to p0 + each offset in turn, `pass_s` each."""
    def make(t0, p0):
        times = [t0 + k * pass_s for k in range(len(offsets_rad) + 1)]
        return Trajectory(times, [p0] + [p0 + o for o in offsets_rad]), times[-1] - t0
    return make


def _constant_speed(omega_l, ramp_s, hold_s):
    """Ramp to `omega_l` (rad/s), hold, ramp down: waypoints with their velocities."""
    def make(t0, p0):
        d_ramp = 0.5 * omega_l * ramp_s
        times = [t0, t0 + ramp_s, t0 + ramp_s + hold_s, t0 + 2 * ramp_s + hold_s]
        points = [p0, p0 + d_ramp, p0 + d_ramp + omega_l * hold_s,
                  p0 + 2 * d_ramp + omega_l * hold_s]
        return Trajectory(times, points, [0.0, omega_l, omega_l, 0.0]), times[-1] - t0
    return make


def _excitation(sign, plan, ramp_s):
    """Speed sign·(ω0 + ω1·sin(2πft)) for whole periods, between ramps from and to rest."""
    w0, w1 = sign * plan.inertia_mean_speed_rad_s, sign * plan.inertia_amplitude_rad_s
    omega = 2.0 * math.pi * plan.inertia_frequency_hz
    period = 1.0 / plan.inertia_frequency_hz
    per_period = 16

    def make(t0, p0):
        times, points, vels, accs = [t0], [p0], [0.0], [0.0]
        ps = p0 + 0.5 * w0 * ramp_s
        count = plan.inertia_periods * per_period
        for k in range(count + 1):
            tau = k * period / per_period
            times.append(t0 + ramp_s + tau)
            points.append(ps + w0 * tau + (w1 / omega) * (1.0 - math.cos(omega * tau)))
            vels.append(w0 + w1 * math.sin(omega * tau))
            accs.append(w1 * omega * math.cos(omega * tau))
        t_end = times[-1] + ramp_s
        times.append(t_end)
        points.append(points[-1] + 0.5 * w0 * ramp_s)
        vels.append(0.0)
        accs.append(0.0)
        return Trajectory(times, points, vels, accs), t_end - t0
    return make


# -- the steps ---------------------------------------------------------------------------

def _step_encoders(session, report, n, plan):
    T = plan.encoder_move_s
    t0, t1 = session.move('encoders', _rest_to_rest(plan.encoder_move_rad, T), (0.0, 0.5))
    # While the motor accelerates it drives the load on one flank; slowing down, a load
    # with little friction of its own may coast into the gap (see _step_backlash).
    fwd = session.recording.window(t0 + 0.3 * T, t0 + 0.5 * T)
    session.move('encoders', _rest_to_rest(-plan.encoder_move_rad, T), (0.5, 1.0))
    report.encoder = ident.encoder_check(fwd['theta_m_rad'], fwd['theta_l_rad'], n)
    if not report.encoder.ok:
        raise CalibrationFailed('encoder check: ' + '; '.join(report.encoder.problems))


def _step_backlash(session, report, n, plan):
    a, T, count = plan.backlash_amplitude_rad, plan.backlash_pass_s, plan.backlash_passes
    session.move('backlash', _rest_to_rest(a, 0.5 * T), (0.0, 0.1))
    # From the top: down by 2a, up by 2a, ... (offsets from the top).
    offsets = [-2.0 * a if k % 2 == 0 else 0.0 for k in range(count)]
    t0, t1 = session.move('backlash', _passes(offsets, T), (0.1, 0.9))
    means = []
    for k in range(count):
        # While the motor accelerates, after the gap is crossed (the quintic starts slowly;
        # 2a = 0.1 rad crosses 12 mrad by 27 % of the pass): it drives the load on one
        # flank. Once it slows down a load with little friction may coast into the gap.
        w = session.recording.window(t0 + (k + 0.33) * T, t0 + (k + 0.5) * T)
        means.append(float(np.mean(w['theta_m_rad'] / n - w['theta_l_rad'])))
    report.backlash_series = session.recording.window(t0, t1)
    session.move('backlash', _rest_to_rest(a if count % 2 else -a, 0.5 * T), (0.9, 1.0))
    report.backlash = ident.backlash(means)
    report.encoder_offset_counts = int(round(-report.backlash.centre_rad
                                             / report.load_rad_per_count))


def _step_friction(session, report, n, plan):
    low, fit = plan.friction_speeds()
    speeds = low + fit
    points = []
    for i, w_m in enumerate(speeds):
        for sign in (1.0, -1.0):
            share = (2 * i + (sign < 0)) / (2 * len(speeds))
            t0, _ = session.move(
                'friction', _constant_speed(sign * w_m / n, plan.friction_ramp_s,
                                            plan.friction_hold_s),
                (share, share + 1.0 / (2 * len(speeds))))
            start = t0 + plan.friction_ramp_s
            # The same middle of the hold both ways: the same travel, so a weight's
            # torque averages alike in both directions and goes to the fit's offset.
            w = session.recording.window(start + 0.1 * plan.friction_hold_s,
                                         start + 0.9 * plan.friction_hold_s)
            points.append({'omega_m_rad_s': float(np.mean(w['omega_m_rad_s'])),
                           'tau_nm': float(np.mean(w['tau_dis_nm'])),
                           'ripple': ident.speed_ripple(w['omega_m_rad_s']),
                           'fit': w_m in fit})
    # Fitted on the half-differences of each pair of runs (+ω then −ω over the same
    # travel): what does not change with the direction (a weight, which differs from
    # speed to speed as the travel does) drops out of each pair.
    pairs = [(fwd, back) for fwd, back in zip(points[::2], points[1::2]) if fwd['fit']]
    w = [0.5 * (f['omega_m_rad_s'] - b['omega_m_rad_s']) for f, b in pairs]
    d = [0.5 * (f['tau_nm'] - b['tau_nm']) for f, b in pairs]
    report.friction = fit_friction(w + [-x for x in w], d + [-x for x in d])._replace(
        offset_nm=float(np.mean([0.5 * (f['tau_nm'] + b['tau_nm']) for f, b in pairs])))
    report.friction_points = points
    # The dead zone: the lowest speed from which every faster run (both ways) was smooth.
    smooth = None
    for w_m in sorted(speeds, reverse=True):
        runs = [p for p in points if abs(abs(p['omega_m_rad_s']) - w_m) < 0.5 * w_m]
        if all(p['ripple'] <= plan.ripple_max for p in runs):
            smooth = w_m
        else:
            break
    report.omega_dz_suggested_rad_s = smooth


def _step_inertia(session, report, control, plan):
    ramp = 0.3
    n = control.n
    friction = FrictionModel(report.friction.dv_nms_rad, report.friction.tau_fc_nm, 0.0)
    runs = []
    for i, sign in enumerate((1.0, -1.0)):
        t0, t1 = session.move('inertia', _excitation(sign, plan, ramp),
                              (0.5 * i, 0.5 * (i + 1)))
        runs.append(session.recording.window(t0 + ramp, t1 - ramp))
    # Each run filtered on its own (no jump between them), then both fitted together.
    parts = [ident.inertia_regression(w['tau_m_nm'], w['theta_m_rad'], w['theta_l_rad'], n,
                                      control.jm_kgm2, friction.torque,
                                      plan.inertia_filter_rad_s, control.ts_s,
                                      control.horizontal_rad) for w in runs]
    x, y, c = (np.concatenate([p[i] for p in parts]) for i in range(3))
    report.inertia = ident.fit_inertia(x, y, c if plan.gravity else None)
    # The weight's part taken out, the rest is Jl·θ̈l: what the figure shows.
    report.inertia_series = {'alpha_l_rad_s2': x,
                             'tau_gear_nm': y - report.inertia.moment_nm * c}


def calibrate(link, joint, plan=None, progress=None):
    """Run the four steps over `link` (an open DriveLink) with the joint's parameters.

    :param joint: :class:`~tsic_ros.runtime.sections.JointParameters` (control, loop,
        encoder: the controller's own view of the rig)
    :param progress: callable(step, fraction) while a step runs
    :returns: :class:`Report` (``stopped`` says why when a step could not finish)
    :raises KeyboardInterrupt: after stopping the loop (torque zero, drive disabled)
    """
    plan = plan or CalibrationPlan()
    progress = progress or (lambda step, fraction: None)
    control, loop = joint.control, joint.loop
    encoders = joint.encoder.encoders()
    servo = ServoParams.from_controller(control, travel_rad=plan.travel_rad,
                                        max_error_rad=plan.max_error_rad)
    # The calibration is what checks the encoders: the loop's own check would fault first.
    loop = dataclasses.replace(loop, max_encoder_disagreement_rad=0.0)
    session = _Session(link, encoders, loop, servo, plan, progress)
    report = Report(load_rad_per_count=encoders[1].resolution_rad, gravity=plan.gravity)
    n = control.n
    try:
        session.start()
        _step_encoders(session, report, n, plan)
        if plan.gravity:
            # Held on one flank by the weight, the gear never crosses its gap in a slow
            # move: neither b nor the middle of the gap can be seen.
            report.backlash_note = ('not measured under gravity: the weight holds the gear '
                                    'on one flank (measure it with the axis vertical)')
        else:
            _step_backlash(session, report, n, plan)
        _step_friction(session, report, n, plan)
        _step_inertia(session, report, control, plan)
    except CalibrationFailed as exc:
        report.stopped = str(exc)
    except ValueError as exc:  # an identification without enough data
        report.stopped = f'identification failed: {exc}'
    finally:
        session.stop()
        report.cycles = session.loop.stats.cycles
    return report


def truth_of(plant, scenario):
    """The virtual plant's true values, as the calibration should find them.

    What the DOB sees at constant speed is the friction of the whole drive train at the
    motor: the motor's own plus the load side's, reflected through the gear.
    """
    truth = {'backlash_rad': plant.backlash_rad,
             'dv_nms_rad': plant.dv_m_nms_rad + plant.dv_l_nms_rad / plant.n ** 2,
             'tau_fc_nm': plant.tau_c_m_nm + plant.tau_c_l_nm / plant.n,
             'jl_kgm2': plant.jl_kgm2,
             'encoder_offset_counts': plant.encoder_offset_l_counts,
             'encoder_direction_l': plant.encoder_direction_l}
    if scenario.gravity:
        truth['gravity_moment_nm'] = scenario.link_mass_kg * GRAVITY_M_S2 * scenario.link_com_m
    return truth
