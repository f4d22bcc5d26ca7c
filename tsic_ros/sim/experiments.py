"""The paper's experiments, reproduced on the virtual actuator (SPEC §8).

Each experiment returns a JSON-ready summary and, for the figures, the series it ran.
Independent runs go to a process pool so a sweep uses every core.

The configuration is the nodes' (:mod:`tsic_ros.runtime.sections`: `control`, `loop`,
`plant`, `scenario`, `drive`) plus `experiment`. Of `loop` only `rate_hz` counts (it sets
the control period); `drive`, `can` and `encoder` are checked or skipped but play no part,
so the nodes' own files replay here as the nodes run them.
"""

import dataclasses
import math
import os
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from tsic_ros.sim.simulate import simulate
from tsic_ros.control.collision import CollisionParams
from tsic_ros.control.feedback import FEEDBACKS
from tsic_ros.control.friction import fit_friction
from tsic_ros.control.params import ControllerParams
from tsic_ros.control.trajectory import Trajectory, point_to_point
from tsic_ros.exceptions import ConfigError
from tsic_ros.plant.params import PlantParams, Scenario
from tsic_ros.runtime import sections as joint_sections
from tsic_ros.validation import build_dataclass, require_non_negative, require_positive

# Table III: Jc / Jn of the six cases.
TABLE3_RATIOS = (0.5, 0.75, 1.0, 5.0, 10000.0, 100000.0)
# Every section a config may hold here (an unknown one is an error).
SECTIONS = (*joint_sections.SECTIONS, 'experiment')
# What the experiments read of them: a section's keys (None: all of them).
USED = {'control': None, 'loop': ('rate_hz',), 'plant': None, 'scenario': None,
        'experiment': None}


@dataclasses.dataclass(frozen=True)
class ExperimentParams:
    """Geometry and timing of the experiments (paper §IV where it says; else ours)."""

    track_start_s: float = 3.0
    track_end_s: float = 10.0
    track_goal_rad: float = math.pi
    weight_mass_kg: float = 0.5
    weight_radius_m: float = 0.2
    weight_time_s: float = 0.5
    weight_duration_s: float = 4.0
    do_not_move_rad: float = 0.02
    unstable_p2p_rad: float = 0.05
    contact_speed_rad_s: float = 2.0
    contact_ramp_s: float = 0.5
    contact_wall_rad: float = 0.6
    contact_duration_s: float = 1.2
    # The collision reflex on the wall (tsic-experiment reflex): its threshold and cycles.
    reflex_torque_nm: float = 1.0
    reflex_cycles: int = 3
    friction_min_speed_rad_s: float = 20.0
    friction_max_speed_rad_s: float = 300.0
    friction_points: int = 8
    friction_ramp_s: float = 0.3
    friction_hold_s: float = 0.5
    rest_goal_rad: float = 1.0
    rest_move_s: float = 2.0
    rest_hold_s: float = 10.0
    rest_window_s: float = 5.0
    rest_cycle_p2p_rad: float = 0.05e-3
    jobs: int = 0

    def __post_init__(self):
        for name in ('track_start_s', 'weight_time_s', 'contact_ramp_s', 'jobs'):
            require_non_negative(name, getattr(self, name))
        for name in ('weight_duration_s', 'do_not_move_rad', 'unstable_p2p_rad',
                     'contact_speed_rad_s', 'contact_duration_s', 'friction_min_speed_rad_s',
                     'friction_max_speed_rad_s', 'friction_ramp_s', 'friction_hold_s',
                     'rest_move_s', 'rest_hold_s', 'rest_window_s', 'rest_cycle_p2p_rad'):
            require_positive(name, getattr(self, name))
        if not self.track_end_s > self.track_start_s:
            raise ConfigError('track_end_s must be after track_start_s')
        if self.rest_window_s > self.rest_hold_s:
            raise ConfigError('rest_window_s must not exceed rest_hold_s')
        if self.friction_points < 2:
            raise ConfigError('friction_points must be >= 2')


@dataclasses.dataclass(frozen=True)
class Setup:
    """Everything one experiment needs, validated."""

    control: ControllerParams
    plant: PlantParams
    scenario: Scenario
    experiment: ExperimentParams

    @classmethod
    def from_config(cls, config):
        """Build from {section: {key: value}} (see :data:`SECTIONS`).

        Every section given is validated, the unused ones too, so a file the nodes would
        refuse is refused here.

        :raises ConfigError: on an unknown section; naming `section.key` for any bad or
            unknown value.
        """
        joint = joint_sections.joint_parameters(config, known=('experiment',))
        return cls(
            control=joint.control, plant=joint.plant, scenario=joint.scenario,
            experiment=build_dataclass(ExperimentParams, config.get('experiment'),
                                       'experiment'))


def ignored(config):
    """The parts of {section: {key: value}} that the experiments do not use.

    :returns: (sections, keys): section names, and `section.key` names of the sections
        read in part (`loop.mode`, ...), each in the config's order
    """
    skipped_sections, skipped_keys = [], []
    for section, body in config.items():
        if section not in USED:
            skipped_sections.append(section)
        elif USED[section] is not None:
            skipped_keys += [f'{section}.{key}' for key in body if key not in USED[section]]
    return skipped_sections, skipped_keys


def _simulate_job(args):
    return simulate(*args)


def run_parallel(setup, function, jobs):
    """[function(job) for job in jobs], in `setup.experiment.jobs` processes (0: a process
    per core); `function` must be importable by name (a module-level function)."""
    workers = setup.experiment.jobs or os.cpu_count() or 1
    if workers == 1 or len(jobs) <= 1:
        return [function(job) for job in jobs]
    with ProcessPoolExecutor(max_workers=min(workers, len(jobs))) as pool:
        return list(pool.map(function, jobs))


def simulate_all(setup, jobs):
    """:func:`~tsic_ros.sim.simulate.simulate` of each job (its argument tuple), in
    parallel (:func:`run_parallel`)."""
    return run_parallel(setup, _simulate_job, jobs)


def _rms(x):
    return float(np.sqrt(np.mean(np.square(x))))


# -- Table III and the proposed Kf ----------------------------------------------------

def _tracking_job(setup, ctrl):
    ex = setup.experiment
    traj = point_to_point(ex.track_start_s, ex.track_end_s, 0.0, ex.track_goal_rad)
    duration = ex.track_end_s + 1.0
    return ctrl, setup.plant, setup.scenario, traj, duration, 10


def weight_job(setup, ctrl):
    ex = setup.experiment
    scenario = dataclasses.replace(
        setup.scenario, weight_mass_kg=ex.weight_mass_kg, weight_radius_m=ex.weight_radius_m,
        weight_time_s=ex.weight_time_s, theta_l0_rad=0.0)
    return ctrl, setup.plant, scenario, Trajectory([0.0], [0.0]), ex.weight_duration_s, 10


def weight_response(setup, run):
    """Deflection under the weight and the paper's verdict on the response."""
    ex = setup.experiment
    err = run['theta_cmd_rad'] - run['theta_l_rad']
    finite = bool(np.all(np.isfinite(err)))
    deflection = float(np.max(np.abs(err))) if finite else float('inf')
    t = run['t_s']
    tail = err[t >= t[-1] - 1.0]
    stable = finite and deflection < math.pi and float(np.ptp(tail)) < ex.unstable_p2p_rad
    if not stable:
        response = 'unstable'
    elif deflection < ex.do_not_move_rad:
        response = 'do not move'
    else:
        response = 'flexible motion'
    return deflection, stable, response


def table3(setup):
    """Table III (six fixed-Jc cases) and the proposed Kf schedule: tracking and weight."""
    jn = setup.control.jn_kgm2
    ctrls = [setup.control.replace(kf_mode='fixed', jc_fixed_kgm2=ratio * jn)
             for ratio in TABLE3_RATIOS]
    ctrls.append(setup.control.replace(kf_mode='schedule'))
    jobs = [_tracking_job(setup, c) for c in ctrls] + [weight_job(setup, c) for c in ctrls]
    runs = simulate_all(setup, jobs)
    tracks, weights = runs[:len(ctrls)], runs[len(ctrls):]
    rows = []
    for i, ratio in enumerate(TABLE3_RATIOS):
        deflection, stable, response = weight_response(setup, weights[i])
        rows.append({
            'case': i + 1, 'ratio': ratio, 'Jc': ratio * jn,
            'rmse_rad': _rms(tracks[i]['theta_cmd_rad'] - tracks[i]['theta_l_rad']),
            'deflection_rad': deflection, 'stable': stable, 'response': response})
    deflection, stable, response = weight_response(setup, weights[-1])
    proposed = {
        'rmse_rad': _rms(tracks[-1]['theta_cmd_rad'] - tracks[-1]['theta_l_rad']),
        'deflection_rad': deflection, 'stable': stable, 'response': response,
        'kf_min_tracking': float(np.min(tracks[-1]['kf'])),
        'kf_min_weight': float(np.min(weights[-1]['kf']))}
    summary = {'Jn': jn, 'cases': rows, 'proposed': proposed}
    return summary, {'tracking': tracks, 'weight': weights}


# -- contact with the aluminium-like wall ---------------------------------------------

def contact_trajectory(ex):
    """Accelerate to the contact speed by a quintic, then go on at constant speed."""
    ramp = max(ex.contact_ramp_s, 1e-3)
    distance = 0.5 * ex.contact_speed_rad_s * ramp
    return Trajectory([0.0, ramp], [0.0, distance], [0.0, ex.contact_speed_rad_s])


def _contact_metrics(run):
    return {
        'peak_sensor_Nm': float(np.max(np.abs(run['tau_sensor_nm']))),
        'peak_contact_Nm': float(np.max(run['tau_contact_nm'])),
        'peak_estimate_Nm': float(np.max(np.abs(run['tau_ext_hat_nm']))),
        'kf_min': float(np.min(run['kf'])),
    }


def contact_arms(control):
    """The contact experiment's three controllers: {'without', 'with', 'with_kf_only'}.

    "with" feeds τ̂bl into the Kf schedule and into the impedance input (the defaults);
    "with_kf_only" feeds it into the schedule alone (the paper's route), for comparison.
    """
    base = control.replace(kf_mode='schedule')
    return {
        'without': base.replace(ate_compensation=False, ate_in_impedance=False),
        'with': base.replace(ate_compensation=True, ate_in_impedance=True),
        'with_kf_only': base.replace(ate_compensation=True, ate_in_impedance=False),
    }


def contact(setup, delay_cycles=0):
    """The link driven into the wall with and without the backlash (ATE) compensation
    (:func:`contact_arms`); `delay_cycles` delays the encoder readings (simulate())."""
    ex = setup.experiment
    scenario = dataclasses.replace(setup.scenario, wall=True, wall_angle_rad=ex.contact_wall_rad)
    traj = contact_trajectory(ex)
    arms = contact_arms(setup.control)
    jobs = [(c, setup.plant, scenario, traj, ex.contact_duration_s, 1, (), delay_cycles)
            for c in arms.values()]
    runs = dict(zip(arms, simulate_all(setup, jobs)))
    summary = {name: _contact_metrics(run) for name, run in runs.items()}
    summary['speed_rad_s'] = ex.contact_speed_rad_s
    without = summary['without']['peak_sensor_Nm']

    def reduction(name):
        return 100.0 * (without - summary[name]['peak_sensor_Nm']) / without

    summary['reduction_pct'] = reduction('with')
    summary['reduction_kf_only_pct'] = reduction('with_kf_only')
    summary['angle_rms_diff_rad'] = _rms(runs['with']['theta_l_rad']
                                         - runs['without']['theta_l_rad'])
    return summary, runs


def reflex(setup):
    """The contact experiment's wall with the collision reflex: the default controller
    without it and with each reaction (comply, stop, fault) at `reflex_torque_nm`."""
    ex = setup.experiment
    scenario = dataclasses.replace(setup.scenario, wall=True, wall_angle_rad=ex.contact_wall_rad)
    traj = contact_trajectory(ex)
    arms = {'without': None}
    for reaction in ('comply', 'stop', 'fault'):
        arms[reaction] = CollisionParams(reaction=reaction, torque_nm=ex.reflex_torque_nm,
                                         cycles=ex.reflex_cycles)
    jobs = [(setup.control, setup.plant, scenario, traj, ex.contact_duration_s, 1, (), 0, c)
            for c in arms.values()]
    runs = dict(zip(arms, simulate_all(setup, jobs)))
    ts = setup.control.ts_s
    summary = {'torque_nm': ex.reflex_torque_nm, 'cycles': ex.reflex_cycles}
    without = float(np.max(np.abs(runs['without']['tau_sensor_nm'])))
    for name, run in runs.items():
        metrics = _contact_metrics(run)
        touched = np.flatnonzero(run['tau_contact_nm'] > 0.0)
        held = np.flatnonzero(run['collision'] > 0.5)
        metrics['contact_s'] = float(touched[0] * ts) if touched.size else None
        # 'fault' leaves no hold behind: its detection shows as the torque going to zero.
        stopped = np.flatnonzero((run['tau_m_nm'] == 0.0) & (run['t_s'] > 0.1))
        detected = held if name != 'fault' else stopped
        metrics['detected_s'] = float(run['t_s'][detected[0]]) if detected.size else None
        metrics['final_contact_Nm'] = float(run['tau_contact_nm'][-1])
        metrics['reduction_pct'] = 100.0 * (without - metrics['peak_sensor_Nm']) / without
        summary[name] = metrics
    return summary, runs


# -- friction identification (Fig. 4) -------------------------------------------------

def friction(setup):
    """Constant-speed runs; the DOB estimate averaged per speed; Dv and τfc fitted."""
    ex = setup.experiment
    plant = setup.plant
    n = plant.n
    speeds = np.linspace(ex.friction_min_speed_rad_s, ex.friction_max_speed_rad_s,
                         ex.friction_points)
    motor_speeds = [float(s) for s in np.concatenate([-speeds[::-1], speeds])]
    # Stiff position control (no compliance) so the joint holds its speed.
    ctrl = setup.control.replace(kf_mode='fixed', jc_fixed_kgm2=setup.control.jc_max_kgm2)
    scenario = dataclasses.replace(setup.scenario, wall=False, weight_mass_kg=0.0,
                                   gravity=False)
    duration = ex.friction_ramp_s + ex.friction_hold_s
    jobs = []
    for w_m in motor_speeds:
        w_l = w_m / n
        traj = Trajectory([0.0, ex.friction_ramp_s],
                          [0.0, 0.5 * w_l * ex.friction_ramp_s], [0.0, w_l])
        jobs.append((ctrl, plant, scenario, traj, duration, 1))
    runs = simulate_all(setup, jobs)
    points = []
    for w_m, run in zip(motor_speeds, runs):
        hold = run['t_s'] >= ex.friction_ramp_s + 0.2 * ex.friction_hold_s
        points.append([w_m, float(np.mean(run['tau_dis_nm'][hold]))])
    pts = np.array(points)
    fit = fit_friction(pts[:, 0], pts[:, 1])
    dv, tau_fc = fit.dv_nms_rad, fit.tau_fc_nm
    # What the DOB sees at constant speed is the friction of the whole drive train at the
    # motor: the motor's own plus the load side's, reflected through the gear.
    true = {'Dv': plant.dv_m_nms_rad + plant.dv_l_nms_rad / n ** 2,
            'tau_fc': plant.tau_c_m_nm + plant.tau_c_l_nm / n}
    summary = {
        'true': true, 'identified': {'Dv': float(dv), 'tau_fc': float(tau_fc)},
        'error_pct': {'Dv': 100.0 * abs(dv - true['Dv']) / true['Dv'],
                      'tau_fc': 100.0 * abs(tau_fc - true['tau_fc']) / true['tau_fc']},
        'points': points}
    return summary, {'points': pts}


# -- at rest after a move (issue 9) ---------------------------------------------------

def rest_job(setup, ctrl, gravity=False):
    """A move to `rest_goal_rad` and a hold: simulate()'s arguments.

    With `gravity` the link's weight acts on the plant and the controller models it right
    (the scenario's link mass and centre of mass).
    """
    ex = setup.experiment
    scenario = dataclasses.replace(setup.scenario, wall=False, weight_mass_kg=0.0,
                                   gravity=gravity)
    if gravity:
        ctrl = ctrl.replace(gravity_model=True, link_mass_kg=scenario.link_mass_kg,
                            link_com_m=scenario.link_com_m, payload_mass_kg=0.0,
                            horizontal_rad=0.0)
    traj = point_to_point(0.0, ex.rest_move_s, scenario.theta_l0_rad, ex.rest_goal_rad)
    return ctrl, setup.plant, scenario, traj, ex.rest_move_s + ex.rest_hold_s, 10


# A cycle repeats: the periods between its up-crossings agree within this fraction.
CYCLE_MAX_CV = 0.25
# ... and at least 2.5 of them fit in the window judged.
CYCLES_IN_WINDOW = 2.5


def _up_crossings(x, t_s, hysteresis):
    ups, high = [], x[0] > 0.0
    for xi, ti in zip(x, t_s):
        if high and xi < -hysteresis:
            high = False
        elif not high and xi > hysteresis:
            high = True
            ups.append(ti)
    return np.array(ups)


def periodicity(t_s, x):
    """(peak-to-peak of `x` detrended, its period s or None, its drift per s).

    A period is given when the detrended signal crosses its mean upwards (hysteresis a
    tenth of its swing) at least three times at intervals that agree within
    :data:`CYCLE_MAX_CV`, and :data:`CYCLES_IN_WINDOW` of them fit in the record: a slow
    drift or a one-off settling is no cycle.
    """
    slope, offset = np.polyfit(t_s, x, 1)
    detrended = x - (slope * t_s + offset)
    p2p = float(np.ptp(detrended))
    periods = np.diff(_up_crossings(detrended, t_s, 0.1 * p2p))
    if len(periods) < 2 or p2p == 0.0:
        return p2p, None, float(slope)
    mean = float(np.mean(periods))
    longest = (t_s[-1] - t_s[0]) / CYCLES_IN_WINDOW
    if np.std(periods) > CYCLE_MAX_CV * mean or mean > longest:
        return p2p, None, float(slope)
    return p2p, mean, float(slope)


def classify_cycle(run, n, window_s=ExperimentParams.rest_window_s,
                   threshold_rad=ExperimentParams.rest_cycle_p2p_rad):
    """Is there a limit cycle in the last `window_s` of `run` (a :func:`simulate` record)?

    A cycle: the load or the motor (θm/n), detrended, moves more than `threshold_rad`
    p2p, periodically (:func:`periodicity`).

    :param n: the plant's reduction ratio
    :returns: ({'period_s', 'amplitude_rad' (half the p2p of θl)} or None, details: the
        p2p of θl and θm/n, and per signal its detrended p2p, drift and period)
    """
    t = run['t_s']
    keep = t >= t[-1] - window_s
    t = t[keep]
    load = run['theta_l_rad'][keep]
    motor = run['theta_m_rad'][keep] / n
    details = {'load_p2p_rad': float(np.ptp(load)), 'motor_p2p_rad': float(np.ptp(motor))}
    period = None
    for name, x in (('load', load), ('motor', motor)):
        p2p, per, drift = periodicity(t, x)
        details[f'{name}_detrended_p2p_rad'] = p2p
        details[f'{name}_drift_rad_s'] = drift
        details[f'{name}_period_s'] = per
        if period is None and per is not None and p2p > threshold_rad:
            period = per
    if period is None:
        return None, details
    return {'period_s': period, 'amplitude_rad': 0.5 * details['load_p2p_rad']}, details


def rest_metrics(setup, run):
    """Peak-to-peak of θl and θm/n, the largest |θcmd − θl| and the cycle's period over
    the last `rest_window_s` of a rest run (rad, s; period None without a cycle)."""
    ex = setup.experiment
    cycle, details = classify_cycle(run, setup.plant.n, ex.rest_window_s,
                                    ex.rest_cycle_p2p_rad)
    t = run['t_s']
    window = t >= t[-1] - ex.rest_window_s
    error = run['theta_cmd_rad'][window] - run['theta_l_rad'][window]
    return {'load_p2p_rad': details['load_p2p_rad'], 'motor_p2p_rad': details['motor_p2p_rad'],
            'static_error_rad': float(np.max(np.abs(error))),
            'period_s': None if cycle is None else cycle['period_s']}


def rest(setup):
    """Each feedback law at rest after a move, without and with gravity (and its model).

    :returns: ({'default': the configured law, 'laws': {law: metrics + 'gravity':
        metrics}}, {law: (run, gravity run)})
    """
    jobs = []
    for law in FEEDBACKS:
        ctrl = setup.control.replace(feedback=law)
        jobs += [rest_job(setup, ctrl), rest_job(setup, ctrl, gravity=True)]
    runs = simulate_all(setup, jobs)
    laws, series = {}, {}
    for i, law in enumerate(FEEDBACKS):
        plain, heavy = runs[2 * i], runs[2 * i + 1]
        laws[law] = dict(rest_metrics(setup, plain), gravity=rest_metrics(setup, heavy))
        series[law] = (plain, heavy)
    return {'default': setup.control.feedback, 'laws': laws}, series


def _ate_route(setup):
    from tsic_ros.sim.ate_route import ate_route  # it builds on this module
    return ate_route(setup)


def _stability(setup):
    from tsic_ros.sim.stability import stability  # it builds on this module
    return stability(setup)


EXPERIMENTS = {'friction': friction, 'table3': table3, 'contact': contact, 'rest': rest,
               'stability': _stability, 'ate_route': _ate_route, 'reflex': reflex}
