"""The identification math of tsic-calibrate, on signals whose answer is known."""

import math

import numpy as np
import pytest

from tsic_ros.control import identification as ident
from tsic_ros.control.friction import fit_friction

TS = 1e-3


def test_encoder_check_names_a_reversed_and_a_mis_scaled_encoder():
    x = np.linspace(0.0, 0.1, 200)
    ok = ident.encoder_check(x * 75.8, x - 0.003, 75.8)
    assert ok.ok and ok.slope == pytest.approx(1.0) and ok.problems == ()
    rev = ident.encoder_check(x * 75.8, -x, 75.8)
    assert not rev.ok and 'encoder.direction_l' in rev.problems[0]
    half = ident.encoder_check(x * 75.8, 0.5 * x, 75.8)
    assert not half.ok and 'encoder.counts_per_rev_l' in half.problems[0]
    assert not ident.encoder_check(np.zeros(10), np.zeros(10), 75.8).ok


def test_backlash_from_alternating_passes():
    b, centre = 5.8e-3, -1e-4
    means = [centre + (b / 2 if k % 2 else -b / 2) + 1e-6 * k for k in range(6)]
    result = ident.backlash(means)
    assert result.backlash_rad == pytest.approx(b, rel=1e-3)
    assert result.centre_rad == pytest.approx(centre, abs=3e-6)
    assert result.reversals == 5 and result.spread_rad < 1e-5
    with pytest.raises(ValueError):
        ident.backlash([0.0])


def test_speed_ripple():
    assert ident.speed_ripple([1.0, 1.0, 1.0]) == 0.0
    assert ident.speed_ripple([0.9, 1.1]) == pytest.approx(0.1)
    assert ident.speed_ripple([0.0, 0.0]) == math.inf


def test_filtered_derivatives_of_a_sine_are_consistent():
    """Each output is the same filter of x, ẋ, ẍ: ẍ/x = −ω² exactly, whatever the filter."""
    w, g = 2 * math.pi * 2.0, 30.0
    t = np.arange(0, 3.0, TS)
    x = np.sin(w * t)
    xf, vf, af = ident.filtered_derivatives(x, g, TS)
    tail = slice(1000, None)
    assert float(af[tail] @ xf[tail] / (xf[tail] @ xf[tail])) == pytest.approx(-w * w,
                                                                                 rel=0.01)
    # the velocity is the derivative of the filtered position
    assert np.allclose(np.gradient(xf, TS)[tail], vf[tail], atol=0.02 * w)


def test_inertia_fit_recovers_the_load_from_a_two_inertia_model():
    """A rigid two-inertia drive with friction: n·(τm − Jm·θ̈m − τf) = Jl·θ̈l."""
    n, jm, jl = 75.8, 3.3e-6, 0.0103
    t = np.arange(0, 2.0, TS)
    w0, w1, f = 0.8, 0.6, 2.0
    om = 2 * math.pi * f
    theta_l = w0 * t + (w1 / om) * (1 - np.cos(om * t))
    alpha_l = w1 * om * np.cos(om * t)
    omega_m = n * (w0 + w1 * np.sin(om * t))

    def friction(w):
        return 2e-5 * w + 1.3e-3 * math.copysign(1.0, w)
    tau_m = (jm * n * alpha_l + jl * alpha_l / n
             + np.array([friction(w) for w in omega_m]))
    x, y, c = ident.inertia_regression(tau_m, n * theta_l, theta_l, n, jm, friction, 30.0, TS)
    fit = ident.fit_inertia(x, y)
    assert fit.jl_kgm2 == pytest.approx(jl, rel=0.02)
    assert fit.r2 > 0.99 and fit.samples == x.size and fit.moment_nm == 0.0
    # The same link under gravity (m·g·r = 0.49 N·m at θh = 0.3 rad): both come out.
    mgr, horizontal = 0.49, 0.3
    tau_g = tau_m + mgr * np.cos(theta_l - horizontal) / n
    x, y, c = ident.inertia_regression(tau_g, n * theta_l, theta_l, n, jm, friction, 30.0, TS,
                                       horizontal)
    fit = ident.fit_inertia(x, y, c)
    assert fit.jl_kgm2 == pytest.approx(jl, rel=0.02)
    assert fit.moment_nm == pytest.approx(mgr, rel=0.02) and fit.moment_spread_nm >= 0.0
    with pytest.raises(ValueError):
        ident.fit_inertia(np.zeros(100), np.zeros(100))


def test_fit_friction_recovers_viscous_coulomb_and_an_offset():
    w = np.array([-300.0, -200.0, -100.0, -20.0, 20.0, 100.0, 200.0, 300.0])
    tau = 2.2e-5 * w + 1.33e-3 * np.sign(w) + 4e-4
    fit = fit_friction(w, tau)
    assert fit.dv_nms_rad == pytest.approx(2.2e-5)
    assert fit.tau_fc_nm == pytest.approx(1.33e-3)
    assert fit.offset_nm == pytest.approx(4e-4)
    assert fit.residual_rms_nm < 1e-12
    with pytest.raises(ValueError):
        fit_friction([1.0, 2.0, 3.0, 4.0], [1.0, 2.0, 3.0, 4.0])  # one direction only
