"""The composed joint controller (SPEC §3 steps 1–8): eq. 11, eq. 5, saturation, faults."""

import math

import pytest

from tsic_ros.control import ControllerParams, JointController
from tsic_ros.control.dob import DisturbanceObserver
from tsic_ros.control.kf_schedule import KfSchedule

STIFF = dict(kf_mode='fixed', jc_fixed_kgm2=1e6)  # θc ≈ 0: pure position control


class RigidJoint:
    """Motor and link on a rigid, backlash-free gear: (Jm + Jl/n²)·θ̈m = τm."""

    def __init__(self, p):
        self.n, self.ts = p.n, p.ts_s
        self.j = p.jm_kgm2 + p.jl_kgm2 / p.n ** 2
        self.theta_m = self.omega_m = 0.0

    @property
    def theta_l(self):
        return self.theta_m / self.n

    def step(self, tau):
        self.omega_m += tau / self.j * self.ts
        self.theta_m += self.omega_m * self.ts


def test_first_step_is_eq11_through_eq5():
    p = ControllerParams(omega_p_rad_s=20.0, zeta_p=0.7, **STIFF)
    c = JointController(p)
    c.reset(p.n * 0.2, 0.2)
    tau = c.step(p.n * 0.2, 0.2, 0.25, 0.1)
    s = c.snapshot()
    # at rest, nothing estimated yet: θ̈ref = kp·Δθ + kd·θ̇cmd (kp = ωp², kd = 2ζp·ωp)
    assert s.alpha_ref_rad_s2 == pytest.approx(400.0 * 0.05 + 28.0 * 0.1, rel=1e-9)
    assert tau == s.tau_m_ref_nm == pytest.approx(p.n * p.jm_kgm2 * s.alpha_ref_rad_s2)
    assert (s.tau_dis_nm, s.tau_ext_nm, s.tau_bl_nm, s.omega_m_rad_s) == (0, 0, 0, 0)
    assert not s.saturated and not s.fault


def test_at_rest_on_target_sends_nothing_even_from_non_zero_start():
    c = JointController(ControllerParams())
    assert c.snapshot() is None
    c.reset(75.8 * 1.3, 1.3)
    assert c.step(75.8 * 1.3, 1.3, 1.3) == 0.0
    c.reset()  # unprimed: the first sample primes the derivatives, no spike either
    assert c.step(75.8 * 1.3, 1.3, 1.3) == 0.0
    assert c.snapshot().kf_kgm2 == 1000.0225  # no contact: stiff


def test_feedforward_adds_command_acceleration():
    on = JointController(ControllerParams(feedforward=True))
    off = JointController(ControllerParams())
    on.step(0.0, 0.0, 0.0, 0.0, 3.0)
    off.step(0.0, 0.0, 0.0, 0.0, 3.0)
    assert on.snapshot().alpha_ref_rad_s2 - off.snapshot().alpha_ref_rad_s2 == 3.0


@pytest.mark.parametrize('ate, gate', [(True, 0.0), (True, 0.2), (True, 5.0), (False, 0.0)])
def test_kf_is_driven_by_tau_ext_plus_tau_bl_only_with_ate_compensation(ate, gate):
    # SPEC §3.4: τ̂c = τ̂ext + τ̂bl with compensation on (here only while |τ̂ext| reaches
    # ate_gate_nm; 0 is the paper's form), τ̂ext alone with it off
    p = ControllerParams(ate_compensation=ate, ate_gate_nm=gate)
    c = JointController(p)
    kf = KfSchedule(p.jc_max_kgm2, p.jc_min_kgm2, p.a_per_nm)
    for k in range(300):  # the motor winds up the gear with e = 5·t²/2, link held
        c.step(p.n * 2.5 * (k * p.ts_s) ** 2, 0.0, 0.0)
    s = c.snapshot()
    assert s.tau_bl_nm == pytest.approx(p.jl_kgm2 * 5.0, rel=1e-3)
    assert 0.2 < abs(s.tau_ext_nm) < 5.0
    with_bl, without = kf.gain(s.tau_ext_nm + s.tau_bl_nm), kf.gain(s.tau_ext_nm)
    assert abs(with_bl / without - 1) > 0.1  # the two rules are told apart here
    assert s.kf_kgm2 == (with_bl if ate and gate < 5.0 else without)


def test_saturation_without_wind_up():
    p = ControllerParams(tau_m_max_nm=0.02, **STIFF)
    c = JointController(p)
    replica = DisturbanceObserver(p.jm_kgm2, p.g_dob_rad_s, p.ts_s)
    plant = RigidJoint(p)
    sent = 0.0
    # a 100 rad command error for 0.3 s: clamped output, and the DOB (replayed here from
    # the torques actually sent) sees the clamped value, so τ̂dis stays inside the limit
    for _ in range(3000):
        tau = c.step(plant.theta_m, plant.theta_l, 100.0)
        s = c.snapshot()
        assert tau == 0.02 and s.saturated and s.tau_m_ref_nm > 0.02
        assert s.tau_dis_nm == pytest.approx(replica.step(sent, s.omega_m_rad_s), abs=1e-15)
        assert abs(s.tau_dis_nm) < 0.02
        sent = tau
        plant.step(tau)
    # the error removed (command follows the link): off the limit at once, and the torque
    # decays with the DOB (1/g_dob = 33 periods), no integrator to unwind
    taus = []
    for _ in range(200):
        taus.append(c.step(plant.theta_m, plant.theta_l, plant.theta_l,
                           c.snapshot().omega_l_rad_s))
        plant.step(taus[-1])
    assert all(abs(t) < 0.02 for t in taus)
    assert abs(taus[3 * 33]) < 0.05 * 0.02
    assert c.step(plant.theta_m, plant.theta_l, -100.0) == -0.02  # and the other way


def test_stalled_motor_estimate_saturates_at_the_limit_not_beyond():
    # encoders frozen (motor blocked): a DOB fed the unclamped τref would integrate
    # without bound; fed the clamped torque it converges to the limit itself
    c = JointController(ControllerParams(tau_m_max_nm=0.05, **STIFF))
    for _ in range(5000):
        assert c.step(0.0, 0.0, 10.0) == 0.05
    assert c.snapshot().tau_dis_nm == pytest.approx(0.05, rel=1e-6)
    assert c.snapshot().tau_dis_nm <= 0.05 * (1 + 1e-12)


@pytest.mark.parametrize('bad', ['theta_m', 'theta_l', 'cmd'])
def test_nan_input_gives_zero_and_latches_fault_until_reset(bad):
    c = JointController(ControllerParams())
    c.step(0.0, 0.0, 0.1)
    args = {'theta_m': 0.0, 'theta_l': 0.0, 'cmd': 0.5}
    args[bad] = math.nan
    assert c.step(args['theta_m'], args['theta_l'], args['cmd']) == 0.0
    assert c.fault and c.snapshot().fault and not c.snapshot().saturated
    for _ in range(10):  # good data again: still latched, still nothing sent
        assert c.step(0.0, 0.0, 0.5) == 0.0
        assert c.fault
    c.reset()
    assert not c.fault
    c.step(0.0, 0.0, 0.5)
    assert c.step(0.0, 0.0, 0.5) > 0.0
