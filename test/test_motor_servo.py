"""The calibration's motor-side servo: tracks with the DOB, and stops on its limits."""

import math

import pytest

from tsic_ros.control.motor_servo import MotorServo, ServoParams
from tsic_ros.control.params import ControllerParams
from tsic_ros.control.trajectory import Trajectory
from tsic_ros.exceptions import ConfigError
from tsic_ros.plant.actuator import Actuator
from tsic_ros.plant.params import PlantParams, Scenario

TS = 1e-3


def _run(servo, plant, trajectory, duration_s, reverse_load=False):
    """Close the servo's loop on the actuator; [(t, command, θm/n, θl, τ)] per period."""
    rows = []
    n = plant.params.n
    servo.reset(plant.theta_m_rad, plant.theta_l_rad)
    for k in range(int(round(duration_s / TS))):
        t = k * TS
        theta_l = -plant.theta_l_rad if reverse_load else plant.theta_l_rad
        p, v, a = trajectory.sample(t)
        tau = servo.step(plant.theta_m_rad, theta_l, p, v, a)
        rows.append((t, p, plant.theta_m_rad / n, theta_l, tau))
        plant.step(tau)
    return rows


def _servo(**changes):
    return MotorServo(ServoParams.from_controller(ControllerParams(ts_s=TS), **changes))


def test_from_controller_takes_the_joint_constants():
    ctrl = ControllerParams(ts_s=TS, n=50.0, jm_kgm2=1e-5, tau_m_max_nm=0.3)
    p = ServoParams.from_controller(ctrl, travel_rad=1.0)
    assert (p.ts_s, p.n, p.jm_kgm2, p.tau_m_max_nm, p.travel_rad) == (TS, 50.0, 1e-5, 0.3, 1.0)


def test_it_follows_a_move_at_the_motor_whatever_the_load_encoder_says():
    """θm/n follows a quintic within 0.5 mrad, with the load encoder reading backwards."""
    traj = Trajectory([0.1, 1.1], [0.0, 0.2])
    for reverse in (False, True):
        servo = _servo()
        rows = _run(servo, Actuator(PlantParams(), Scenario(), TS), traj, 1.5, reverse)
        assert not servo.fault
        assert max(abs(p - m) for _, p, m, _, _ in rows) < 5e-4
        assert rows[-1][2] == pytest.approx(0.2, abs=1e-4)
        # the load came along (backwards as read when reversed), within the gap
        assert abs(abs(rows[-1][3]) - 0.2) < PlantParams().backlash_rad


def test_the_travel_limit_faults_with_zero_torque_and_names_the_limit():
    servo = _servo(travel_rad=0.05)
    rows = _run(servo, Actuator(PlantParams(), Scenario(), TS),
                Trajectory([0.0, 1.0], [0.0, 0.2]), 1.2)
    assert servo.fault and 'travel_rad' in servo.fault_reason
    first = next(i for i, r in enumerate(rows) if r[4] == 0.0 and r[0] > 0.2)
    assert all(r[4] == 0.0 for r in rows[first:])
    assert servo.snapshot().fault


def test_a_motor_that_does_not_follow_faults_at_once():
    """A command the motor cannot follow (here a jump) is a fault, not a runaway."""
    servo = _servo(max_error_rad=0.01)
    servo.reset(0.0, 0.0)
    assert servo.step(0.0, 0.0, 0.05) == 0.0
    assert servo.fault and 'encoder.direction_m' in servo.fault_reason


def test_non_finite_input_faults_and_sends_zero():
    servo = _servo()
    servo.reset(0.0, 0.0)
    assert servo.step(math.nan, 0.0, 0.0) == 0.0
    assert servo.fault
    assert servo.step(0.0, 0.0, 0.0) == 0.0  # latched until reset
    servo.reset(0.0, 0.0)
    assert not servo.fault and servo.fault_reason == ''


def test_torque_is_saturated_and_retune_is_refused():
    servo = _servo(max_error_rad=10.0)
    servo.reset(0.0, 0.0)
    assert servo.step(0.0, 0.0, 5.0) == pytest.approx(0.64)
    assert servo.step(0.0, 0.0, -5.0) == pytest.approx(-0.64)
    with pytest.raises(ConfigError):
        servo.retune(None)


def test_rest_command_is_the_motor_angle_at_the_load_side():
    servo = _servo()
    assert servo.rest_command_rad(75.8, 3.0) == pytest.approx(1.0)
