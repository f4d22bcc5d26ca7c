"""LowPass g/(s+g) and PseudoDerivative g·s/(s+g), backward Euler (SPEC §3)."""

import cmath
import math

import pytest

from tsic_ros.control.filters import LowPass, PseudoDerivative
from tsic_ros.exceptions import ConfigError

TS = 100e-6


def lowpass_gain(g, ts, omega):
    """|H(e^{jωTs})| of the backward-Euler recursion y = (y⁻ + g·Ts·u) / (1 + g·Ts)."""
    z_inv = cmath.exp(-1j * omega * ts)
    return abs(g * ts / (1.0 + g * ts - z_inv))


def crossing(gain, level, lo, hi):
    """The frequency where the decreasing `gain(ω)` crosses `level` (log bisection)."""
    for _ in range(200):
        mid = math.sqrt(lo * hi)
        if gain(mid) > level:
            lo = mid
        else:
            hi = mid
    return lo


def simulated_gain(filt, omega, ts, periods=20):
    """Steady-state output amplitude for a unit sinusoid at ω, measured in the last period."""
    n_per = int(round(2 * math.pi / (omega * ts)))
    peak = 0.0
    for k in range(periods * n_per):
        y = filt.step(math.sin(omega * k * ts))
        if k >= (periods - 1) * n_per:
            peak = max(peak, abs(y))
    return peak


@pytest.mark.parametrize('g', [30.0, 300.0, 1000.0])
def test_lowpass_step_settles_to_input(g):
    f = LowPass(g, TS)
    for _ in range(int(20 / (g * TS))):
        y = f.step(2.5)
    assert y == pytest.approx(2.5, rel=1e-8)
    assert f.output == y


def test_lowpass_first_step_and_time_constant():
    g = 300.0
    f = LowPass(g, TS)
    assert f.step(1.0) == pytest.approx(g * TS / (1 + g * TS), rel=1e-12)
    f.reset()
    for _ in range(int(round(1 / (g * TS)))):
        y = f.step(1.0)
    # one time constant: 1 − e⁻¹ for the continuous filter, close for g·Ts = 0.03
    assert y == pytest.approx(1 - math.exp(-1), abs=0.01)


@pytest.mark.parametrize('g', [300.0, 1000.0])
def test_lowpass_minus_3db_point_within_5_percent(g):
    w3 = crossing(lambda w: lowpass_gain(g, TS, w), 1 / math.sqrt(2), 1.0, 0.5 * math.pi / TS)
    assert abs(w3 / g - 1) < 0.05
    # the formula agrees with the filter itself driven by a sinusoid at ω = g
    assert simulated_gain(LowPass(g, TS), g, TS) == pytest.approx(
        lowpass_gain(g, TS, g), rel=2e-3)
    assert abs(lowpass_gain(g, TS, g) * math.sqrt(2) - 1) < 0.05


def test_lowpass_reset_restores_initial_value():
    f = LowPass(100.0, TS, y0=3.0)
    assert f.output == 3.0
    f.step(10.0)
    f.reset(-1.0)
    assert f.output == -1.0
    assert f.step(-1.0) == pytest.approx(-1.0)


@pytest.mark.parametrize('slope', [0.7, -12.0])
def test_pseudo_derivative_of_ramp_is_slope(slope):
    d = PseudoDerivative(1000.0, TS)
    for k in range(2000):
        w = d.step(4.0 + slope * k * TS)
    assert w == pytest.approx(slope, rel=1e-9)


def test_pseudo_derivative_low_frequency_gain_is_omega():
    g, omega = 1000.0, 20.0
    amp = simulated_gain(PseudoDerivative(g, TS), omega, TS, periods=3)
    assert amp == pytest.approx(omega / math.sqrt(1 + (omega / g) ** 2), rel=2e-3)


def test_pseudo_derivative_no_spike_on_first_sample():
    d = PseudoDerivative(1000.0, TS)
    assert d.step(123.4) == 0.0  # fresh: a non-zero start is not a step
    assert d.step(123.4) == 0.0
    d.step(200.0)
    assert d.output != 0.0
    d.reset()
    assert d.output == 0.0
    assert d.step(-55.0) == 0.0  # after reset: the first sample only primes
    assert d.step(-55.0) == 0.0
    d.reset(x0=7.0)
    assert d.step(7.0) == 0.0  # primed by reset: no spike either
    assert d.step(7.0 + 1e-3) == pytest.approx(1000.0 * 1e-3 / (1 + 1000.0 * TS))


@pytest.mark.parametrize('cls', [LowPass, PseudoDerivative])
@pytest.mark.parametrize('g, ts', [(0.0, TS), (-1.0, TS), (100.0, 0.0), (math.nan, TS)])
def test_filters_reject_bad_constants(cls, g, ts):
    with pytest.raises(ConfigError):
        cls(g, ts)
