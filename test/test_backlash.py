"""Angular-transmission-error estimator τ̂bl = Jl·d²e/dt², e = θm/n − θl (eqs. 14–15)."""

import pytest

from tsic_ros.control.backlash import AteEstimator

TS, N, JL, G_PD = 100e-6, 75.8, 1.03e-2, 1000.0


def feed(est, theta_m, theta_l, steps):
    """Step `est` with θm(t), θl(t) sampled at k·Ts; returns the outputs."""
    return [est.step(theta_m(k * TS), theta_l(k * TS)) for k in range(steps)]


@pytest.mark.parametrize('c', [5.0, -40.0])
def test_parabolic_error_gives_jl_times_curvature(c):
    # e(t) = c·t²/2 through the motor side only, then through the load side only
    for theta_m, theta_l in ((lambda t: N * c * t * t / 2, lambda t: 0.0),
                             (lambda t: 0.0, lambda t: -c * t * t / 2)):
        est = AteEstimator(N, JL, G_PD, TS)
        out = feed(est, theta_m, theta_l, 1500)
        assert out[-1] == pytest.approx(JL * c, rel=1e-6)
        assert est.error_rad == pytest.approx(c * (1499 * TS) ** 2 / 2, rel=1e-9)


def test_rigid_motion_gives_nothing():
    # θm = n·θl: no transmission error whatever the (even accelerating) motion
    est = AteEstimator(N, JL, G_PD, TS)
    out = feed(est, lambda t: N * (0.4 + 3 * t * t), lambda t: 0.4 + 3 * t * t, 500)
    assert max(abs(x) for x in out) < 1e-9


def test_constant_and_ramp_error_give_zero_after_transient():
    est = AteEstimator(N, JL, G_PD, TS)
    out = feed(est, lambda t: N * (1e-3 + 0.02 * t), lambda t: 0.0, 2000)
    assert abs(out[-1]) < 1e-9


def test_reset_with_angles_primes_both_derivatives():
    est = AteEstimator(N, JL, G_PD, TS)
    feed(est, lambda t: N * 50 * t * t, lambda t: 0.0, 200)
    est.reset(N * 2.01, 2.0)  # a standing 10 mrad windup, no spike
    assert est.error_rad == pytest.approx(0.01)
    assert est.step(N * 2.01, 2.0) == 0.0
    est.reset()
    assert est.error_rad == 0.0
    assert est.step(N * 0.01, 0.0) == 0.0  # unprimed: the first sample only primes
    assert est.step(N * 0.01, 0.0) == 0.0
