"""The collision reflex (issue 11, item 2): the detector, each reaction, and the loop."""

import math

import numpy as np
import pytest

from tsic_ros.control.collision import CollisionDetector, CollisionParams
from tsic_ros.control.params import ControllerParams
from tsic_ros.control.trajectory import point_to_point
from tsic_ros.exceptions import ConfigError
from tsic_ros.plant.params import PlantParams, Scenario
from tsic_ros.sim.simulate import simulate
from tsic_ros.tools.loop_rig import LoopRig

TS = 1e-3
WALL = Scenario(wall=True, wall_angle_rad=0.3)
REFLEX = {r: CollisionParams(reaction=r, torque_nm=1.0, cycles=3)
          for r in ('comply', 'stop', 'fault')}


def test_detector_needs_the_cycles_in_a_row_and_latches():
    d = CollisionDetector(CollisionParams(reaction='comply', torque_nm=1.0, cycles=3))
    assert [d.step(x) for x in (2.0, 2.0, 0.5, 2.0, -2.0)] == [False] * 5
    assert d.step(3.0) and d.active and d.peak_nm == 3.0 and d.count == 1
    assert not d.step(5.0)  # latched: one detection per collision
    d.clear()
    assert not d.active and d.count == 1
    off = CollisionDetector(CollisionParams())
    assert not any(off.step(100.0) for _ in range(10)) and off.count == 0


@pytest.mark.parametrize('changes, named', [({'reaction': 'bounce'}, 'reaction'),
                                            ({'torque_nm': -1.0}, 'torque_nm'),
                                            ({'cycles': 0}, 'cycles')])
def test_params_are_validated_by_name(changes, named):
    with pytest.raises(ConfigError, match=named):
        CollisionParams(**changes)


@pytest.fixture(scope='module')
def wall_runs():
    """Driven into the wall at 0.3 rad, 1 ms: without the reflex and with each reaction."""
    ctrl = ControllerParams(ts_s=TS)
    traj = point_to_point(0.2, 1.2, 0.0, 0.6)
    return {name: simulate(ctrl, PlantParams(), WALL, traj, 2.0, collision=c)
            for name, c in {'without': None, **REFLEX}.items()}


def test_comply_and_stop_leave_the_wall_and_hold_where_they_hit(wall_runs):
    pressed = wall_runs['without']['tau_contact_nm'][-1]
    assert pressed > 0.2  # the plain schedule keeps pushing on the wall (0.55 N·m)
    for name in ('comply', 'stop'):
        run = wall_runs[name]
        held = np.flatnonzero(run['collision'] > 0.5)
        assert held.size and run['collision'][-1] == 1.0
        first_contact = np.flatnonzero(run['tau_contact_nm'] > 0.0)[0]
        assert held[0] - first_contact <= 10  # within 10 ms of the touch
        # off the wall at the end, between the start and the wall: comply yields to the
        # bounce (Kf at Jc_min, θc returns at ωτ), stop holds by the wall
        assert run['tau_contact_nm'][-1] == 0.0 and 0.0 < run['theta_l_rad'][-1] < 0.3
        kf_held = run['kf'][held[0]:]
        if name == 'comply':
            assert np.all(kf_held == pytest.approx(0.0225))  # Jc_min
        else:
            assert np.max(kf_held) > 100.0  # the schedule's stiff Kf once free again


def test_the_ate_term_detects_the_touch_sooner():
    """|τ̂| counts τ̂bl where the ATE compensation adds it: the backlash closes before the
    MEDOB sees the contact, so the reflex comes cycles sooner than on τ̂ext alone."""
    traj = point_to_point(0.2, 1.2, 0.0, 0.6)
    first = {}
    for ate in (True, False):
        run = simulate(ControllerParams(ts_s=TS, ate_compensation=ate), PlantParams(), WALL,
                       traj, 0.8, collision=CollisionParams(reaction='stop', torque_nm=3.0,
                                                            cycles=2))
        first[ate] = np.flatnonzero(run['collision'] > 0.5)[0]
        touch = np.flatnonzero(run['tau_contact_nm'] > 0.0)[0]
    assert first[True] - touch <= 3
    assert first[False] - first[True] >= 2, first


def test_fault_zeroes_the_torque_for_good(wall_runs):
    run = wall_runs['fault']
    zero = np.flatnonzero((run['tau_m_nm'] == 0.0) & (run['t_s'] > 0.3))
    assert zero.size and np.all(run['tau_m_nm'][zero[0]:] == 0.0)


def test_fault_reason_names_the_threshold():
    rig = LoopRig(collision=REFLEX['fault'], scenario=WALL)
    try:
        rig.run(0.05)
        rig.move([1.0], [0.6])
        rig.run(1.5)
        controller = rig.loop.controller
        assert controller.fault and 'collision.torque_nm = 1' in controller.fault_reason
        assert rig.loop.fault_reason == controller.fault_reason
        assert controller.step(0.3, 0.3, 0.6) == 0.0  # latched: nothing until a reset
    finally:
        rig.close()


def test_a_new_command_after_the_reflex_starts_where_it_held():
    rig = LoopRig(collision=REFLEX['comply'], scenario=WALL)
    try:
        rig.run(0.05)
        rig.move([1.0], [0.6])
        rig.run(1.5)
        held = rig.loop.controller.reflex_hold_rad
        assert held is not None and abs(held - 0.3) < 0.02
        assert rig.samples[-1].state.collision
        before = len(rig.samples)
        rig.move([1.0], [0.0])
        rig.run(3.0)
        after = rig.samples[before]
        # no jump: the new trajectory leaves from the held position, the reflex let go
        assert after.theta_cmd_rad == pytest.approx(held, abs=1e-3)
        assert rig.loop.controller.reflex_hold_rad is None
        assert not rig.samples[-1].state.collision
        assert abs(rig.plant.theta_l_rad) < 5e-3, rig.plant.theta_l_rad
        assert all(math.isfinite(s.tau_m_nm) and abs(s.tau_m_nm) <= 0.64 for s in rig.samples)
    finally:
        rig.close()


def test_tsic_experiment_reflex_reports_each_reaction(capsys):
    """The wall at the node's 1 ms: the peak is the impact's (the same with or without the
    reflex), detected 3 ms after the touch; the reflex ends the pressing, fault included."""
    from tsic_ros.sim.experiment_cli import main

    assert main(['reflex', '--json', '--set', 'loop.rate_hz=1000',
                 '--set', 'experiment.jobs=1']) == 0
    import json
    out = json.loads(capsys.readouterr().out)
    assert out['without']['detected_s'] is None and out['without']['final_contact_Nm'] > 0.2
    for reaction in ('comply', 'stop', 'fault'):
        m = out[reaction]
        assert 0.0 <= m['detected_s'] - m['contact_s'] <= 0.01
        assert m['final_contact_Nm'] == 0.0
        assert m['peak_sensor_Nm'] <= 1.01 * out['without']['peak_sensor_Nm']
