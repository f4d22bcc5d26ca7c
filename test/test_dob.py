"""Disturbance observer (paper eqs. 4–5) closed on a pure motor inertia Jm·θ̈ = τ − d."""

import pytest

from tsic_ros.control.dob import DisturbanceObserver
from tsic_ros.control.filters import PseudoDerivative

TS, JM, G_DOB, G_PD = 100e-6, 3.33e-6, 300.0, 1000.0


def run_loop(d_nm, alpha_cmd, steps, k_step, measured=True):
    """Acceleration control τ = Jm·α_cmd + τ̂dis on Jm·θ̈ = τ − d (semi-implicit Euler).

    The disturbance steps from 0 to `d_nm` at sample `k_step`. The DOB sees the torque in
    force during the period and the speed from the pseudo-derivative of θ (`measured`) or
    the true speed. Returns per sample (τ̂dis, true acceleration over the period).
    """
    dob = DisturbanceObserver(JM, G_DOB, TS)
    pd = PseudoDerivative(G_PD, TS)
    theta = omega = tau = 0.0
    out = []
    for k in range(steps):
        d = d_nm if k >= k_step else 0.0
        omega_hat = pd.step(theta) if measured else omega
        tau_dis = dob.step(tau, omega_hat)
        tau = JM * alpha_cmd + tau_dis
        alpha = (tau - d) / JM
        omega += alpha * TS
        theta += omega * TS
        out.append((tau_dis, alpha))
    return out


@pytest.mark.parametrize('d_nm', [1e-3, -0.02])
def test_step_disturbance_is_rejected(d_nm):
    alpha_cmd, k_step = 50.0, 1000
    out = run_loop(d_nm, alpha_cmd, k_step + 2000, k_step)
    assert out[k_step - 1][1] == pytest.approx(alpha_cmd, rel=1e-6)  # nominal before d
    # the step throws the acceleration off at first ...
    assert abs(out[k_step + 5][1] - alpha_cmd) > 0.5 * abs(d_nm) / JM
    # ... and after ~60 DOB time constants the estimate is d and the command holds again
    tau_dis, alpha = out[-1]
    assert tau_dis == pytest.approx(d_nm, rel=0.01)
    assert alpha == pytest.approx(alpha_cmd, rel=0.01, abs=1e-3 * abs(d_nm) / JM)


def test_estimate_is_first_order_lag_of_disturbance_with_true_speed():
    # With the true speed, eq. 4 reduces to τ̂dis = g/(s+g)·d: the backward-Euler step
    # response, one period late (the torque in force is last period's).
    d_nm, k_step = 1e-3, 500
    out = run_loop(d_nm, 20.0, k_step + 1500, k_step, measured=False)
    for j in (0, 1, 10, 33, 100, 1000):
        expected = d_nm * (1 - (1 + G_DOB * TS) ** -j)
        assert out[k_step + j][0] == pytest.approx(expected, rel=1e-9, abs=1e-15)


def test_no_disturbance_no_estimate_and_reset():
    # a nominal plant (true speed) accelerating under command shows no disturbance
    out = run_loop(0.0, 500.0, 3000, 0, measured=False)
    assert max(abs(t) for t, _ in out) < 1e-12
    assert all(a == pytest.approx(500.0) for _, a in out)
    dob = DisturbanceObserver(JM, G_DOB, TS)
    assert dob.step(1.0, 0.0) != 0.0
    dob.reset()
    assert dob.step(0.0, 0.0) == 0.0
