"""External-force feedback gain Kf = 2·Jc_max / (1 + exp(a·|τ|)) + Jc_min (eq. 13)."""

import math

import pytest

from tsic_ros.control.kf_schedule import FixedKf, KfSchedule

JC_MAX, JC_MIN, A = 1000.0, 0.0225, 17.0  # paper Table II


@pytest.fixture
def kf():
    return KfSchedule(JC_MAX, JC_MIN, A)


def test_no_contact_gives_jc_max_plus_jc_min(kf):
    assert kf.gain(0.0) == JC_MAX + JC_MIN


@pytest.mark.parametrize('tau', [5.0, 50.0, 1e3, 1e6, 1e300, math.inf])
def test_large_torque_gives_jc_min_without_overflow(kf, tau):
    assert kf.gain(tau) == pytest.approx(JC_MIN, rel=1e-9)
    assert kf.gain(-tau) == pytest.approx(JC_MIN, rel=1e-9)


def test_formula_at_intermediate_torque(kf):
    for tau in (0.01, 0.1, 0.4, 1.0):
        assert kf.gain(tau) == pytest.approx(2 * JC_MAX / (1 + math.exp(A * tau)) + JC_MIN,
                                             rel=1e-12)
    # Kf = Jc_max/2 + Jc_min where exp(a·|τ|) = 3
    assert kf.gain(math.log(3) / A) == pytest.approx(JC_MAX / 2 + JC_MIN, rel=1e-12)


def test_monotone_decreasing_and_symmetric(kf):
    taus = [i * 0.005 for i in range(2000)]  # 0 … 10 N·m
    gains = [kf.gain(t) for t in taus]
    assert all(b <= a for a, b in zip(gains, gains[1:]))
    assert gains[1] < gains[0] and gains[-1] < gains[100]
    assert all(kf.gain(-t) == g for t, g in zip(taus, gains))
    assert all(JC_MIN <= g <= JC_MAX + JC_MIN for g in gains)


def test_zero_gradient_is_constant():
    flat = KfSchedule(JC_MAX, JC_MIN, 0.0)
    assert flat.gain(0.0) == flat.gain(1e6) == JC_MAX + JC_MIN


def test_fixed_mode_is_constant():
    fixed = FixedKf(0.15)
    assert {fixed.gain(t) for t in (0.0, -3.0, 1e6, 0.5)} == {0.15}
