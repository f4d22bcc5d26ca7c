"""Identifying the actuator from the signals of a calibration run (numpy, batch use).

Each function takes the arrays one step of `tsic-calibrate` recorded (per cycle: the
motor and load angles from the encoders, the torque sent, the DOB estimate) and returns a
named result with the value and its spread. The derivations are next to each function;
the friction fit is :func:`tsic_ros.control.friction.fit_friction`.
"""

from typing import NamedTuple, Tuple

import numpy as np

from tsic_ros.control.filters import LowPass, PseudoDerivative

__all__ = ['BacklashResult', 'EncoderCheck', 'InertiaFit', 'backlash', 'encoder_check',
           'filtered_derivatives', 'fit_inertia', 'inertia_regression', 'speed_ripple']

SLOPE_TOLERANCE = 0.01
"""|slope − 1| allowed between θl and θm/n (the issue's 1 %)."""


class EncoderCheck(NamedTuple):
    """θl against θm/n over a slow move, and what is wrong if they disagree."""

    slope: float
    """dθl / d(θm/n) by least squares: 1 when senses, resolutions and n agree."""
    ok: bool
    problems: Tuple[str, ...]
    """Each problem named by the parameters that can cause it; empty when ok."""


def encoder_check(theta_m_rad, theta_l_rad, n):
    """Compare the encoders over a slow move in one direction (gear engaged on one side).

    While the gear is engaged θl = θm/n − b/2 − τs/Ks: a slope of 1 up to the elastic part,
    which at a slow constant speed is a constant.
    """
    x = np.asarray(theta_m_rad, dtype=float) / n
    y = np.asarray(theta_l_rad, dtype=float)
    if np.ptp(x) <= 0.0:
        return EncoderCheck(float('nan'), False, ('the motor did not move: no slope',))
    slope = float(np.polyfit(x, y, 1)[0])
    problems = []
    if slope < 0.0:
        problems.append(f'the load encoder counts against the motor encoder (slope '
                        f'{slope:+.3f}): encoder.direction_l or encoder.direction_m')
    if abs(abs(slope) - 1.0) > SLOPE_TOLERANCE:
        problems.append(f'the load moved {abs(slope):.3f}× θm/n (1 expected): '
                        'encoder.counts_per_rev_l, encoder.counts_per_rev_m or control.n')
    return EncoderCheck(slope, not problems, tuple(problems))


class BacklashResult(NamedTuple):
    """The gap from the reversals of a slow back-and-forth move."""

    backlash_rad: float
    spread_rad: float
    """Standard deviation over the reversals."""
    centre_rad: float
    """θm/n − θl at the middle of the gap: minus the load encoder's offset, rad."""
    reversals: int


def backlash(e_rad_per_pass):
    """b from θm/n − θl on each constant-speed pass, alternating in direction.

    Driving one way the gear rests on one flank, e = +b/2 + τs/Ks; the other way on the
    other, e = −b/2 − τs/Ks. Each reversal gives |e_before − e_after| = b + 2·|τs|/Ks;
    at a slow speed τs is the load's friction, a few µrad of elastic deflection here.

    :param e_rad_per_pass: the mean of θm/n − θl on each pass, in the order run
    """
    e = np.asarray(e_rad_per_pass, dtype=float)
    if e.size < 2:
        raise ValueError('the backlash needs at least two passes')
    jumps = np.abs(np.diff(e))
    spread = float(np.std(jumps, ddof=1)) if jumps.size > 1 else 0.0
    return BacklashResult(float(np.mean(jumps)), spread,
                          float(0.5 * (np.mean(e[::2]) + np.mean(e[1::2]))), int(jumps.size))


def speed_ripple(omega_rad_s):
    """Standard deviation of a speed over its mean: how smoothly a constant-speed run ran."""
    w = np.asarray(omega_rad_s, dtype=float)
    mean = float(np.mean(w))
    return float(np.std(w)) / abs(mean) if mean else float('inf')


def filtered_derivatives(x, g_rad_s, ts_s):
    """(x, ẋ, ẍ), each through the same g²/(s+g)², by the filters of SPEC §3.

    A pseudo-derivative is s·g/(s+g) and a low-pass g/(s+g): two low-passes give x, one
    pseudo-derivative and one low-pass ẋ, two pseudo-derivatives ẍ, all with the one
    g²/(s+g)², so a regression between any of them (or any other signal filtered by the
    first output) has no phase error.
    """
    x = np.asarray(x, dtype=float)
    lp_a, lp_b, lp_v = (LowPass(g_rad_s, ts_s, x[0]), LowPass(g_rad_s, ts_s, x[0]),
                        LowPass(g_rad_s, ts_s))
    pd_x, pd_v = PseudoDerivative(g_rad_s, ts_s), PseudoDerivative(g_rad_s, ts_s)
    pd_x.reset(x[0])
    pd_v.reset(0.0)
    out = np.empty((3, x.size))
    for k, value in enumerate(x):
        v = pd_x.step(value)
        out[0, k] = lp_b.step(lp_a.step(value))
        out[1, k] = lp_v.step(v)
        out[2, k] = pd_v.step(v)
    return out[0], out[1], out[2]


class InertiaFit(NamedTuple):
    """Jl (and the link's weight, when fitted) from the gear torque and the load's motion."""

    jl_kgm2: float
    spread_kgm2: float
    """Standard deviation of the estimates over pieces of the run."""
    r2: float
    """Share of the gear torque's variance the fit explains."""
    samples: int
    moment_nm: float = 0.0
    """m·g·r of the link's weight (its torque at the horizontal), N·m; 0 when not fitted."""
    moment_spread_nm: float = 0.0


def inertia_regression(tau_m_nm, theta_m_rad, theta_l_rad, n, jm_kgm2, friction, g_rad_s,
                       ts_s, horizontal_rad=0.0):
    """(θ̈l, n·(τm − Jm·θ̈m − τf(θ̇m)), cos(θl − θh)) of an excitation: Jl is the ratio of
    the first two for a free link; under gravity the third carries the weight.

    Motor: Jm·θ̈m = τm − τs/n − τf,m; load: Jl·θ̈l = τs − τf,l − m·g·r·cos(θl − θh). With the
    drive train's friction identified at the motor as τf = τf,m + τf,l/n (the friction
    step), eliminating τs gives `n·(τm − Jm·θ̈m − τf) = Jl·θ̈l + m·g·r·cos(θl − θh)`. Both
    equations hold in the gap as well (τs = 0 there), so no sample needs leaving out:
    only the friction's sign must not change, which a speed that never reverses ensures.
    Every signal goes through the same g²/(s+g)² (see :func:`filtered_derivatives`); a g a
    few times the excitation's keeps the impacts at the flanks (the gear's resonance)
    out. The filters' first 4/g s are left out.

    :param friction: callable ω_m → τf in N·m (the fitted model)
    :param horizontal_rad: θh, the load angle at which the link is horizontal
    :returns: numpy arrays: θ̈l in rad/s², the gear torque to the load in N·m, the cosine
    """
    tau_f, _, _ = filtered_derivatives(tau_m_nm, g_rad_s, ts_s)
    _, omega_m, alpha_m = filtered_derivatives(theta_m_rad, g_rad_s, ts_s)
    _, _, alpha_l = filtered_derivatives(theta_l_rad, g_rad_s, ts_s)
    cos_l, _, _ = filtered_derivatives(np.cos(np.asarray(theta_l_rad) - horizontal_rad),
                                       g_rad_s, ts_s)
    friction_nm = np.array([friction(w) for w in omega_m])
    start = int(round(4.0 / (g_rad_s * ts_s)))
    tau_gear = n * (tau_f - jm_kgm2 * alpha_m - friction_nm)
    return alpha_l[start:], tau_gear[start:], cos_l[start:]


def fit_inertia(alpha_l_rad_s2, tau_gear_nm, cos_l=None, windows=8):
    """Jl by least squares (through the origin); with `cos_l`, the weight's m·g·r too.

    The spreads are the standard deviations of the same fit over `windows` pieces.

    :raises ValueError: with too few samples or no acceleration
    """
    x = np.asarray(alpha_l_rad_s2, dtype=float)
    y = np.asarray(tau_gear_nm, dtype=float)
    if x.size < 10 or not np.any(x):
        raise ValueError('too few samples with acceleration to fit Jl')
    design = x[:, None] if cos_l is None else np.column_stack([x, cos_l])

    def solve(a, b):
        return np.linalg.lstsq(a, b, rcond=None)[0]

    coef = solve(design, y)
    residual = y - design @ coef
    r2 = 1.0 - float(residual @ residual) / float(((y - y.mean()) ** 2).sum() or 1.0)
    parts = np.array([solve(a, b) for a, b in zip(np.array_split(design, windows),
                                                  np.array_split(y, windows))])
    spread = np.std(parts, axis=0, ddof=1) if len(parts) > 1 else np.zeros(coef.size)
    moment = (float(coef[1]), float(spread[1])) if cos_l is not None else (0.0, 0.0)
    return InertiaFit(float(coef[0]), float(spread[0]), r2, int(x.size), *moment)
