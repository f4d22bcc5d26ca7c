"""Closed-loop offline simulation: the joint controller on the virtual actuator.

Exactly the loop the CAN nodes run in lockstep: read the encoders, step the controller,
hold its torque on the plant for one period. The controller sees only encoder counts.
"""

import collections
import math
from array import array

from tsic_ros.control.joint_controller import JointController
from tsic_ros.plant.actuator import Actuator

TWO_PI = 2.0 * math.pi

SIGNALS = ('t_s', 'theta_cmd_rad', 'theta_l_rad', 'theta_m_rad', 'tau_m_nm', 'tau_ext_hat_nm',
           'tau_bl_nm', 'kf', 'theta_c_rad', 'tau_dis_nm', 'tau_sensor_nm', 'tau_s_nm',
           'tau_ext_true_nm', 'tau_contact_nm', 'ate_rad', 'collision')


def simulate(ctrl_params, plant_params, scenario, trajectory, duration_s, decimate=1,
             retunes=(), delay_cycles=0, collision=None):
    """Run the loop for `duration_s` and return {signal: numpy array} for `SIGNALS`.

    :param trajectory: any object with `sample(t) -> (pos, vel, acc)` in rad, rad/s, rad/s²
    :param decimate: keep every `decimate`-th period in the record
    :param retunes: (t_s, ControllerParams) pairs: from the first period at or after t_s
        the controller runs with those parameters, switched live as the node does
    :param delay_cycles: whole periods by which both encoder readings are old when the
        controller steps on them (a transport delay, as a bus adds); 0: none
    :param collision: the collision reflex (CollisionParams; None: none). Its hold lasts to
        the end: the trajectory is given up front, so no new command clears it
    :raises ConfigError: if a retune changes a structural parameter
    """
    import numpy as np

    ts = ctrl_params.ts_s
    plant = Actuator(plant_params, scenario, ts)
    ctrl = JointController(ctrl_params, collision)
    rad_m = TWO_PI / plant_params.counts_per_rev_m
    rad_l = TWO_PI / plant_params.counts_per_rev_l
    ctrl.reset(plant.motor_counts() * rad_m, plant.load_counts() * rad_l)
    if delay_cycles:
        line = collections.deque([(plant.motor_counts(), plant.load_counts())] * delay_cycles)

        def read():
            line.append((plant.motor_counts(), plant.load_counts()))
            return line.popleft()
    else:
        def read():
            return plant.motor_counts(), plant.load_counts()
    # One flat record, a row of len(SIGNALS) values per kept period (one C call each).
    record = array('d')
    extend = record.extend
    steps = int(round(duration_s / ts))
    sample = trajectory.sample
    plant_step = plant.step
    ctrl_step, snapshot = ctrl.step, ctrl.snapshot
    sensor_torque = plant.sensor_torque_nm
    pending = sorted(retunes, key=lambda item: item[0])
    for k in range(steps):
        t = k * ts
        while pending and pending[0][0] <= t:
            ctrl.retune(pending.pop(0)[1])
        p_cmd, v_cmd, a_cmd = sample(t)
        counts_m, counts_l = read()
        tau = ctrl_step(counts_m * rad_m, counts_l * rad_l, p_cmd, v_cmd, a_cmd)
        if k % decimate == 0:
            s = snapshot()
            extend((t, p_cmd, plant.theta_l_rad, plant.theta_m_rad, tau, s.tau_ext_nm,
                    s.tau_bl_nm, s.kf_kgm2, s.theta_c_rad, s.tau_dis_nm, sensor_torque(),
                    plant.tau_s_nm, plant.tau_ext_nm, plant.tau_contact_nm, s.ate_rad,
                    1.0 if s.collision else 0.0))
        plant_step(tau)
    rows = np.frombuffer(record, dtype=float).reshape(-1, len(SIGNALS))
    return {name: np.ascontiguousarray(rows[:, i]) for i, name in enumerate(SIGNALS)}
