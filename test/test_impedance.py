"""Impedance θ̈c = τ/Kf − 2ζτωτ·θ̇c − ωτ²·θc (Jc = Kf, Kc = ωτ²·Kf; eqs. 9–10, SPEC §3.6)."""

import math

import pytest

from tsic_ros.control.impedance import Impedance

TS, W_TAU, ZETA = 1e-3, 20.0, 1.0


def run(imp, tau, kf, seconds):
    out = []
    for _ in range(int(round(seconds / TS))):
        out.append(imp.step(tau, kf))
    return out


@pytest.mark.parametrize('kf', [0.0225, 0.15, 300.0, 1000.0225])
@pytest.mark.parametrize('tau', [0.5, -2.0])
def test_static_deflection_is_tau_over_kc(kf, tau):
    imp = Impedance(W_TAU, ZETA, TS)
    acc, vel, pos = run(imp, tau, kf, 3.0)[-1]
    kc = W_TAU ** 2 * kf
    assert pos == pytest.approx(tau / kc, rel=1e-6)
    assert abs(vel) < 1e-6 * abs(tau / kc) * W_TAU
    assert abs(acc) < 1e-6 * abs(tau / kc) * W_TAU ** 2
    assert (imp.acc, imp.vel, imp.pos) == (acc, vel, pos)


def test_step_response_is_critically_damped_second_order():
    # θc(t) = τ/Kc·(1 − (1 + ωt)·e^{−ωt}) for ζ = 1; semi-implicit Euler at ω·Ts = 0.02
    imp = Impedance(W_TAU, ZETA, TS)
    kf, tau = 0.15, 1.0
    final = tau / (W_TAU ** 2 * kf)
    out = run(imp, tau, kf, 1.0)
    for k in (50, 100, 200, 400):
        t = (k + 1) * TS
        exact = final * (1 - (1 + W_TAU * t) * math.exp(-W_TAU * t))
        assert out[k][2] == pytest.approx(exact, abs=0.02 * final)
    assert max(p for _, _, p in out) <= final * (1 + 1e-9)  # no overshoot at ζ = 1


def test_homogeneous_response_does_not_depend_on_kf():
    runs = []
    for kf in (0.0225, 0.15, 1000.0):
        imp = Impedance(W_TAU, ZETA, TS)
        imp.pos, imp.vel = 0.1, -0.5
        runs.append(run(imp, 0.0, kf, 1.0))
    assert runs[0] == runs[1] == runs[2]
    # and it is the analytic decay x(t) = (x0 + (v0 + ω·x0)·t)·e^{−ωt} for ζ = 1
    for k in (20, 100, 300):
        t = (k + 1) * TS
        exact = (0.1 + (-0.5 + W_TAU * 0.1) * t) * math.exp(-W_TAU * t)
        assert runs[0][k][2] == pytest.approx(exact, abs=2e-3)
    assert abs(runs[0][-1][2]) < 1e-6


def test_switching_kf_keeps_it_stable_and_reset_clears():
    imp = Impedance(W_TAU, ZETA, TS)
    for k in range(5000):  # Kf jumping between its extremes every 7 ms, τ constant
        imp.step(0.3, 0.0225 if (k // 7) % 2 else 1000.0)
    assert abs(imp.pos) < 0.3 / (W_TAU ** 2 * 0.0225)
    imp.reset()
    assert (imp.acc, imp.vel, imp.pos) == (0.0, 0.0, 0.0)
