"""Stability of the joint: the limit cycle at rest, and the Jc boundary of the impedance.

Two analyses, each checked against the nonlinear closed loop (:func:`simulate`); the
experiment is :func:`stability`, its figures :mod:`tsic_ros.sim.stability_figures`.

**1. The limit cycle at rest (describing function).** At rest the paper's law hunts
through the gear's backlash (0.55 s, load ±1.5 mrad at the defaults). The plain
describing function (DF) of the backlash — python-control's friction-dominated "play",
``friction_backlash_nonlinearity(b)`` with b the *total* gap (it clips at ±b/2) —
against the ideal loop it sees (the DOB makes the motor follow θ̈ref exactly, and the PD
on θl gives θ̈m/n = −(kp + kd·s)·θl: G(s) = (kd·s + kp)/s²) predicts 0.81 s. The play
operator assumes a load that moves with the motor while pushed and stops when not: it
cannot produce what the simulation shows, a motor that swings 4.5 mrad p2p (less than
b = 5.8 mrad) while the load, struck by it, flies 3 mrad across the gap and stops by
its own friction. Two things are missing, and both are friction:

- The motor's Coulomb friction inside the DOB's finite bandwidth. The DOB is
  `τm = n·Jm·θ̈ref·(1 + g_dob/s) − g_dob·Jm·ω̂m` (its low-pass integrates θ̈ref), so a
  motor held by friction winds its torque up until it breaks away: stick-slip. Replaced
  by its DF (an equivalent viscous Bm at the motor's speed amplitude: 8e-4 N·m·s/rad in
  the cycle, near g_dob·Jm = 1e-3), the friction halves the motor's response to θ̈ref
  (g_dob/(g_dob + Bm/Jm)); the simulated fundamental of (θm/n)/θl is 0.53 of the ideal
  G's.
- The load's inertia and Coulomb friction: it coasts after each impact. So the
  nonlinearity is taken as what the plant has, the gear: a dead-zone spring
  `τs = Ks·dz(e) + Ds·ė` (in contact) on the angular transmission error e = θm/n − θl,
  whose DF is N(A)·(Ks + jω·Ds), N(A) that of a unit dead zone of total width b
  (:class:`GearDeadZone`). Its input e is the one signal of the loop that stays close to
  a sinusoid (its simulated p2p is b within 2 %), which is what a DF needs.

The linear part H(s) = −(Ks + Ds·s)·e(s)/τs(s) is the whole loop cut at the gear
(:func:`gear_cut_loop`): the motor (Jm, Bm) under the DOB, the load (Jl, Dl), the
pseudo-derivatives, MEDOB, impedance (Kf at rest), the blend's filter, and the ZOH's half
period (first-order Padé). −1/N(A) is real in (−∞, −1]: a cycle sits where H(jω) is real
and below −1; e's amplitude A solves N(A) = −1/H (≈ b/2: the gear is stiff), and the
load's and motor's amplitudes follow from the loop's ratios θl/e and (θm/n)/e. The
frictions' DFs depend on those speeds, the speeds on the cycle: a harmonic balance
(:func:`harmonic_balance`) solves the three together. The frictions are the plant's laws
*without* their tanh smoothing (0.05 rad/s): the load is still most of the cycle and
moves in bursts at about that speed after each impact, which meet the full Coulomb
level, while the DF of the smoothed law at the load's sinusoidal amplitude (0.017 rad/s,
inside the smoothing) would see a viscous 0.2 N·m·s/rad.

What mattered (the paper law's predicted period at the defaults, `summary['ladder']`):
plain DF 0.81 s; the dead-zone gear with the ideal DOB and the load's friction: only a
load rattling in the gap (0.02 s); + the DOB's finite bandwidth: the same (0.05 s); + the
motor's friction through the DOB: a motor-driven cycle at 0.65 s; + pseudo-derivatives,
MEDOB, impedance and the ZOH: 0.64 s (all far above 11 rad/s); the same with the
smoothed friction laws: rattling only (0.07 s). Simulated: 0.55 s, 14 % below 0.64 s;
the load's amplitude 1.7 mrad predicted, 1.5 mrad simulated. (At Ts = 1 ms: 0.64 s
predicted, 0.75 s simulated.) It is a quasi-linear model of a stick-slip cycle and no
better than that. Off the defaults (predicted / simulated): b = 10 arcmin 0.94 / 1.15 s,
g_dob = 150 rad/s 0.93 / 1.08 s, no Stribeck bump 0.60 / 0.48 s, kp = 75 1.2 / 1.9 s,
kd = 15 0.58 / 0.85 s (the wrong way); where the simulation hunts faster (b = 40 arcmin,
kp = 300, kd = 60, g_dob = 600 rad/s: 0.05-0.22 s) the motor-driven branch is absent or
far off, and the rattling branch is off by up to 2×.

Classified the same way on both sides: a *cycle* is periodic with a period of at most
:data:`CYCLE_MAX_PERIOD_S` (2.5 periods in the 5 s window the simulation is judged on)
and, on the balance's side, motor-driven (the motor's amplitude above the load's: the
branch the play-operator DF describes). The balance's other solutions (the rattling
branch at 0.07 s, which the simulation shows where the load's friction is small or kd
large, an intermediate one at 0.28 s, slow ones) are reported as `other_solutions`. Not
DF limit cycles, and "none" on both sides:

- `dual_loop`: position from the load, damping from the motor. The motor creeps across
  the gap at about kp·(θ* − θl)/kd while the load sticks, and nudges it every ~12 s (a
  ~24 s cycle of ±0.14 mrad at the load over 40 s). The balance's one solution is at
  4.7 s: slower than the class; the 5 s window shows a drift.
- `blend`: the same through the blend's 2 rad/s cross-over: the motor drifts at
  0.06 mrad/s; the balance has no solution faster than 20 s.
- `dual_hold`, `blend_hold`: at rest the hold closes the loop on the motor alone
  (position θm/n + offset, damping θ̇m/n), so θl reaches the motor's command only through
  MEDOB → impedance, with a gain of Jl/Kf ~ 1e-5: the backlash is outside the loop and
  the load hangs on it passively. H(jω) has no crossing below −1.

**2. The linear closed loop at a fixed Jc.** The gear engaged (Ks, Ds, no backlash),
viscous plant friction, ZOH-discretised at Ts (:func:`plant_ss`); a transport delay of d
whole cycles on the torque (:func:`delay_ss`, as over CAN: the observers still see the
command as sent); the controller line by line in state space (:func:`controller_ss`:
backward-Euler pseudo-derivatives, DOB and MEDOB low-passes on the torque sent last
cycle, the semi-implicit impedance with Kf = Jc, eq. 11; the friction model and τ̂bl
off, as in their dead zone and gate at rest; no saturation), closed with
``control.feedback`` (:func:`closed_loop`). Stable where every pole has |z| < 1.

- With the model right, it is stable for every Jc/Jn in [0.01, 1e4] and every delay up
  to 61 cycles: the MEDOB sums both inertias' momenta, so neither the gear nor the
  delay reach τ̂ext at low frequency.
- An inertia error makes small Jc unstable. With the controller's Jl (or n²·Jm) too large
  by ΔJ, the MEDOB reads −ΔJ·θ̈l as an external torque, the impedance turns it into
  θ̈c = −ΔJ·θ̈l/Jc, and the joint's virtual inertia becomes Jc − ΔJ: it diverges for
  Jc < ΔJ (Jc/Jn < ΔJ/Jn: 0.35 for Jl ×2; Jm ×2 gives 0.62, n²Jm/Jn = 0.65). This is a
  DC mismatch: delay and filters barely move it (−0.15 % at 5 cycles).
- Delay destabilises the other end: from 62 cycles (6.2 ms; :func:`delay_onset`) the
  stiff joint (large Jc: the position loop and the DOB, ~180 rad/s) goes unstable, and
  the bound falls with more delay (Jc/Jn 23 at 66 cycles, 6.3 at 81, 3.9 at 100) while
  a small Jc stays stable (the impedance yields to what the MEDOB misreads).
- A faster MEDOB makes small Jc unstable through the observer's discretisation error
  (boundary 0.03 at 1000 rad/s, 0.39 at 30 000 rad/s). So does a longer period: at
  Ts = 1 ms (the nodes' files) the loop with the model right is unstable below
  Jc/Jn = 0.08, and the stiff end from 7 cycles (7 ms: delay counts in time).

The nonlinear checks (`summary['linear']['checks']`) run :func:`simulate` (Jl ×2, on
both sides of its boundary) and simulate()'s `delay_cycles` (1.3× the onset, 81 cycles:
both sides of the stiff end's boundary) on the plant the linear model describes (no
backlash, no Coulomb friction) with a 0.01 rad step: unstable = non-finite, beyond
0.1 rad, or an error that grows.

**3. What would have made Jn/2 unstable** (`summary['jn_half']`): an inertia (or,
equivalently, torque-constant) error of ΔJ ≈ Jn/2 in the controller's model — its Jl
2.4× the link's, or its Jm 1.8× the motor's. No delay does (the stiff end fails first),
nor any pseudo-derivative or DOB bandwidth or gear stiffness alone; the MEDOB would
need g_medob ≈ 7e4 rad/s (g_medob·Ts ≈ 7).
"""

import dataclasses
import math
import os

import control
import numpy as np
from scipy.optimize import brentq, fsolve

from tsic_ros.control.feedback import FEEDBACKS
from tsic_ros.control.trajectory import point_to_point
from tsic_ros.sim.experiments import (CYCLES_IN_WINDOW, ExperimentParams, classify_cycle,
                                      periodicity)

__all__ = ['CYCLE_MAX_PERIOD_S', 'classify_cycle', 'closed_loop', 'controller_ss', 'delay_onset',
           'delay_ss', 'friction_df', 'gear_cut_loop', 'gear_loop_h', 'GearDeadZone',
           'harmonic_balance', 'jc_boundary', 'plain_describing_function', 'plant_ss',
           'predict_cycle', 'spectral_radius', 'stability',
           'stability_table']

TWO_PI = 2.0 * math.pi

# -- the rest run and what counts as a cycle -------------------------------------------
# The rest runs are experiments.rest_job's, judged by experiments.classify_cycle on the
# last `rest_window_s` of the hold (ExperimentParams' defaults).
REST_WINDOW_S = ExperimentParams.rest_window_s
# A cycle shows at least CYCLES_IN_WINDOW periods in the window; slower solutions of the
# balance, and slower motion in the simulation, are a drift, not a limit cycle.
CYCLE_MAX_PERIOD_S = REST_WINDOW_S / CYCLES_IN_WINDOW
HB_POINTS = 100            # periods scanned by the harmonic balance, 20 s ... 0.02 s

# -- the sweeps of the linear model ------------------------------------------------------
JC_GRID = np.geomspace(0.01, 1e4, 31)   # Jc/Jn, 5 points a decade
BISECTIONS = 12
DELAYS = (0, 1, 2, 3, 4, 5)
# Delays past the onset of the stiff end's instability (:func:`delay_onset`), × the onset.
UPPER_DELAYS = (1.05, 1.15, 1.3, 1.6)
G_MEDOBS = (100.0, 300.0, 1000.0, 3000.0, 10000.0, 30000.0)
G_PDS = (100.0, 300.0, 1000.0, 3000.0, 10000.0)
KS = (100.0, 300.0, 1000.0, 3000.0, 10000.0)
INERTIA_ERRORS = (('jl', 0.5), ('jl', 1.25), ('jl', 1.5), ('jl', 2.0), ('jl', 3.0),
                  ('jl', 4.0), ('jm', 0.5), ('jm', 1.5), ('jm', 2.0), ('jm', 3.0))
# The configuration the nonlinear checks use: the controller's Jl twice the link's.
CHECK_ERROR = ('jl', 2.0)
CHECK_BELOW = (0.3, 0.5, 0.7)           # × the boundary
CHECK_ABOVE = (1.5, 2.5, 4.0)
CHECK_DELAY = 1.3                       # × the onset: the delay of the stiff end's checks
CHECK_DELAY_BELOW = (0.15, 0.3, 0.6)
CHECK_DELAY_ABOVE = (2.0, 4.0, 10.0)
CHECK_STEP_RAD = 0.01
CHECK_STEP_S = 0.1
CHECK_DURATION_S = 1.5
CHECK_BOUND_RAD = 0.1


# == shared: linear maps of small functions =============================================

def _linearise(f, nx, nu):
    """(A, B, C, D) of a linear `f(x, u) -> (x_next or dx/dt, y)`, by unit vectors."""
    x0, u0 = np.zeros(nx), np.zeros(nu)
    a = np.column_stack([f(e, u0)[0] for e in np.eye(nx)])
    b = np.column_stack([f(x0, e)[0] for e in np.eye(nu)])
    c = np.column_stack([f(e, u0)[1] for e in np.eye(nx)])
    d = np.column_stack([f(x0, e)[1] for e in np.eye(nu)])
    return a, b, c, d


def _kf_at_rest(cp):
    """Kf at rest, kg·m²: the schedule's value at τ̂ = 0, or the fixed Jc."""
    if cp.kf_mode == 'fixed':
        return cp.jc_fixed_kgm2
    return cp.jc_max_kgm2 + cp.jc_min_kgm2


def _law(cp, feedback, theta_m, theta_l, wm_hat, wl_hat, gb):
    """(position, speed, damping scale) the position loop uses at rest, load side."""
    xm = theta_m / cp.n
    if feedback == 'paper':
        return theta_l, wl_hat, 1.0
    if feedback == 'dual_loop':
        return theta_l, wm_hat / cp.n, 1.0
    if feedback == 'blend':
        return xm + gb, wm_hat / cp.n, 1.0
    # *_hold at rest, held: the motor angle (+ a constant offset), damping scaled.
    return xm, wm_hat / cp.n, cp.hold_kd_scale


# == 1. describing function =============================================================

class GearDeadZone(control.DescribingFunctionNonlinearity):
    """The gear's backlash as a unit dead zone of total width `b_rad` (rad).

    `dz(e) = e − (b/2)·sgn(e)` outside the gap, 0 inside; τs = Ks·dz(e) + Ds·ė gated
    by the same contact. Its DF is `N(A) = 1 − N_sat(A)`, N_sat the DF of a saturation
    at b/2 (python-control's ``saturation_nonlinearity``), for A > b/2, and 0 below:
    `N = 1 − (2/π)·(asin r + r·√(1 − r²))`, r = b/(2A). The gated damper's DF is the
    same N times Ds·jω (the fraction of cos² that falls outside the gap), so the gear's
    DF is N(A)·(Ks + jω·Ds). A static python-control nonlinearity:
    ``control.describing_function_response`` and ``describing_function_plot`` take it.
    """

    def __init__(self, b_rad):
        super().__init__()
        self.b = b_rad
        self._sat = control.saturation_nonlinearity(b_rad / 2.0)

    def __call__(self, x):
        half = self.b / 2.0
        return x - math.copysign(half, x) if abs(x) > half else 0.0

    def _isstatic(self):
        return True

    def describing_function(self, A):
        """N(A), real, for the amplitude `A` (rad) of e."""
        if A <= self.b / 2.0:
            return 0.0
        return 1.0 - float(np.real(self._sat.describing_function(A)))

    def inverse(self, n):
        """The amplitude A (rad) with N(A) = `n`, 0 < n < 1."""
        half = self.b / 2.0
        hi = 2.0 * half
        while self.describing_function(hi) < n:
            hi *= 2.0
        return brentq(lambda a: self.describing_function(a) - n, half, hi,
                      xtol=half * 1e-15, rtol=1e-14)


def _friction_law(coulomb_nm, viscous, stribeck_nm=0.0, stribeck_speed_rad_s=1.0,
                  smoothing_rad_s=None):
    """A friction law of the speed (rad/s -> N·m): Coulomb (+ Stribeck) and viscous;
    sgn(ω), or tanh(ω/smoothing) as the plant has it when `smoothing_rad_s` is given."""
    def law(w):
        if smoothing_rad_s is None:
            sign = math.copysign(1.0, w) if w else 0.0
        else:
            sign = math.tanh(w / smoothing_rad_s)
        bump = stribeck_nm * math.exp(-(w / stribeck_speed_rad_s) ** 2) if stribeck_nm else 0.0
        return (coulomb_nm + bump) * sign + viscous * w
    return law


class _FrictionDF:
    """The DF of a friction law as an equivalent viscous coefficient, N·m·s/rad, of the
    speed amplitude V (rad/s): python-control's ``describing_function`` on a log grid,
    interpolated in log-log."""

    def __init__(self, law):
        self._lv = np.linspace(math.log(1e-7), math.log(1e3), 241)
        values = np.real(control.describing_function(law, np.exp(self._lv), num_points=256))
        self._lb = np.log(np.maximum(values, 1e-300))

    def __call__(self, speed_amplitude):
        v = np.log(np.clip(speed_amplitude, 1e-7, 1e3))
        return np.exp(np.interp(v, self._lv, self._lb))


def friction_df(coulomb_nm, viscous, speed_amplitude, stribeck_nm=0.0,
                stribeck_speed_rad_s=1.0, smoothing_rad_s=None):
    """Equivalent viscous coefficient (N·m·s/rad) of a friction law at the speed
    amplitude `speed_amplitude` (rad/s): for pure Coulomb 4·Fc/(π·V) + viscous."""
    law = _friction_law(coulomb_nm, viscous, stribeck_nm, stribeck_speed_rad_s,
                        smoothing_rad_s)
    return float(np.real(control.describing_function(law, [speed_amplitude],
                                                     num_points=512)[0]))


def _friction_dfs(pp, smoothed=False):
    """(motor DF, load DF) of the plant's true friction (see the module docstring)."""
    eps = pp.coulomb_smoothing_rad_s if smoothed else None
    motor = _friction_law(pp.tau_c_m_nm, pp.dv_m_nms_rad, pp.stribeck_m_nm,
                          pp.stribeck_speed_rad_s, eps)
    load = _friction_law(pp.tau_c_l_nm, pp.dv_l_nms_rad, smoothing_rad_s=eps)
    return _FrictionDF(motor), _FrictionDF(load)


# State of the gear-cut loop: motor, load, pseudo-derivatives, DOB, MEDOB, impedance,
# blend, Padé of the ZOH.
_CUT_STATES = ('theta_m', 'omega_m', 'theta_l', 'omega_l', 'z_m', 'z_l', 'dob', 'medob',
               'theta_c', 'omega_c', 'blend', 'pade')
# Its outputs: e, ė, θm/n, θl.
_CUT_OUTPUTS = ('e', 'e_dot', 'theta_ml', 'theta_l')


def _cut_matrices(cp, pp, feedback, bm, dl, ideal_dob=False, ideal_filters=False,
                  zoh=True):
    """(A, B, C, D) of the continuous loop cut at the gear (see :func:`gear_cut_loop`)."""
    n, jm, jl = cp.n, cp.jm_kgm2, cp.jl_kgm2
    g_pd, g_dob, g_medob = cp.g_pd_rad_s, cp.g_dob_rad_s, cp.g_medob_rad_s
    kf = _kf_at_rest(cp)
    c1, c0 = 2.0 * cp.zeta_tau * cp.omega_tau_rad_s, cp.omega_tau_rad_s ** 2
    kp, kd = cp.kp_gain, cp.kd_gain
    half_ts = 0.5 * cp.ts_s

    def f(x, u):
        th_m, w_m, th_l, w_l, z_m, z_l, dob, medob, th_c, w_c, gb, pade = x
        tau_s = u[0]
        # pseudo-derivative g·s/(s+g): ω̂ = g·(θ − z), ż = ω̂
        wm_hat = w_m if ideal_filters else g_pd * (th_m - z_m)
        wl_hat = w_l if ideal_filters else g_pd * (th_l - z_l)
        # MEDOB (eq. 8, τf = 0 in the dead zone): τ̂ext = LPF(n·τm + p) − p
        p = g_medob * (jl * wl_hat + n * jm * wm_hat)
        tau_ext = medob - p
        a_c = tau_ext / kf - c1 * w_c - c0 * th_c
        pos, vel, scale = _law(cp, feedback, th_m, th_l, wm_hat, wl_hat, gb)
        d_gb = cp.blend_rad_s * (th_l - th_m / n - gb) if feedback.startswith('blend') else 0.0
        alpha = -a_c + kp * (-pos - th_c) + kd * scale * (-vel - w_c)
        # DOB (eqs. 4-5): τ̂dis = LPF(τm + g·Jm·ω̂m) − g·Jm·ω̂m, τm = n·Jm·θ̈ref + τ̂dis
        tau_m = n * jm * alpha + dob - g_dob * jm * wm_hat
        d_dob = g_dob * (tau_m + g_dob * jm * wm_hat - dob)
        d_medob = g_medob * (n * tau_m + p - medob)
        # the ZOH's half-period delay, first-order Padé: (1 − sT/2)/(1 + sT/2)
        if zoh:
            tau_applied = 2.0 * pade - tau_m
            d_pade = (tau_m - pade) / (0.5 * half_ts)
        else:
            tau_applied, d_pade = tau_m, 0.0
        if ideal_dob:
            acc_m = n * alpha   # the motor follows θ̈ref exactly, whatever loads it
        else:
            acc_m = (tau_applied - tau_s / n - bm * w_m) / pp.jm_kgm2
        acc_l = (tau_s - dl * w_l) / pp.jl_kgm2
        dx = (w_m, acc_m, w_l, acc_l, wm_hat, wl_hat, d_dob, d_medob, w_c, a_c, d_gb,
              d_pade)
        y = (th_m / n - th_l, w_m / n - w_l, th_m / n, th_l)
        return np.array(dx), np.array(y)

    return _linearise(f, len(_CUT_STATES), 1)


def gear_cut_loop(cp, pp, feedback, bm_nms_rad, dl_nms_rad, **options):
    """The closed loop at rest cut at the gear, continuous time, as ``control.ss``.

    Input: the gear torque τs (N·m; +τs on the load, −τs/n on the motor). Outputs: the
    transmission error e = θm/n − θl (rad), ė (rad/s), θm/n and θl (rad). The motor and
    load friction are the equivalent viscous `bm_nms_rad` (motor side) and `dl_nms_rad`.
    Kf is its value at rest (:func:`_kf_at_rest`); the controller's friction model is
    off (|ω̂m| inside its 3 rad/s dead zone).

    :param options: `ideal_dob` (the motor follows θ̈ref exactly), `ideal_filters`
        (ω̂ = ω), `zoh` (the ZOH's Ts/2 as a Padé, default on)
    """
    return control.ss(*_cut_matrices(cp, pp, feedback, bm_nms_rad, dl_nms_rad, **options),
                      inputs=['tau_s'], outputs=list(_CUT_OUTPUTS), states=list(_CUT_STATES))


def gear_loop_h(cp, pp, feedback, bm_nms_rad, dl_nms_rad, **options):
    """H(s) = −(Ks + Ds·s)·e/τs of :func:`gear_cut_loop` as a SISO ``control.ss``: the
    linear part that the gear's dead zone (:class:`GearDeadZone`, on e) closes."""
    a, b, c, _ = _cut_matrices(cp, pp, feedback, bm_nms_rad, dl_nms_rad, **options)
    out = -(pp.ks_nm_rad * c[0:1] + pp.ds_nms_rad * c[1:2])   # ė = C_ė·x: τs acts on ẍ
    return control.ss(a, b, out, [[0.0]])


def _python_control_cycle(cp, pp, feedback, cycle):
    """python-control's own intersection of H(jω) with −1/N(A) at the linearisation of
    `cycle` (a check of :func:`harmonic_balance`'s last step), nearest to it."""
    h = gear_loop_h(cp, pp, feedback, cycle['bm_nms_rad'], cycle['dl_nms_rad'])
    half_b = 0.5 * pp.backlash_rad
    amps = half_b * (1.0 + np.geomspace(1e-8, 10.0, 400))
    omega = TWO_PI / np.geomspace(20.0, 0.02, 800)
    response = control.describing_function_response(h, GearDeadZone(pp.backlash_rad), amps,
                                                    omega=omega, refine=False)
    if not response.intersections:
        return None
    a, w = min(response.intersections, key=lambda c: abs(c[1] - cycle['omega_rad_s']))
    return {'period_s': TWO_PI / w, 'e_amplitude_rad': a}


class _CutLoop:
    """Fast frequency responses of the gear-cut loop, affine in (bm, dl)."""

    def __init__(self, cp, pp, feedback, **options):
        a0, self.b, self.c, _ = _cut_matrices(cp, pp, feedback, 0.0, 0.0, **options)
        self.a0 = a0
        self.a_bm = _cut_matrices(cp, pp, feedback, 1.0, 0.0, **options)[0] - a0
        self.a_dl = _cut_matrices(cp, pp, feedback, 0.0, 1.0, **options)[0] - a0
        self.ks, self.ds, self.n = pp.ks_nm_rad, pp.ds_nms_rad, cp.n
        self.eye = np.eye(len(a0))

    def response(self, w, bm, dl):
        """(H, (θm/n)/e, θl/e) at ω = `w` rad/s: H = −(Ks + jωDs)·e/τs."""
        a = self.a0 + bm * self.a_bm + dl * self.a_dl
        x = np.linalg.solve(1j * w * self.eye - a, self.b[:, 0])
        g = self.c @ x
        e = g[0]
        return -(self.ks + 1j * w * self.ds) * e, g[2] / e, g[3] / e


def harmonic_balance(cp, pp, feedback, smoothed_friction=False, **options):
    """Every cycle the gear's DF and the frictions' DFs balance on, slowest first.

    Unknowns ω, the motor's speed amplitude Vm (rad/s at the motor) and the load's Vl.
    Given them, Bm = N_fm(Vm) and Dl = N_fl(Vl) make the loop linear; e's amplitude A
    solves N(A) = 1/|H(jω)|; consistency asks Vm = ω·n·|θm/n / e|·A and Vl = ω·|θl/e|·A
    (solved per ω), and the cycle asks arg(−H(jω)) = 0 with |H| > 1 (scanned over
    T = 0.02...20 s, then refined).

    :returns: [{'period_s', 'omega_rad_s', 'e_amplitude_rad', 'load_amplitude_rad',
        'motor_amplitude_rad' (θm/n), 'bm_nms_rad', 'dl_nms_rad', 'h_real'}]
    """
    loop = _CutLoop(cp, pp, feedback, **options)
    df_m, df_l = _friction_dfs(pp, smoothed_friction)
    gear = GearDeadZone(pp.backlash_rad)
    half_b = 0.5 * pp.backlash_rad
    n = cp.n

    def amplitude(h_abs):
        return gear.inverse(1.0 / h_abs) if h_abs > 1.0 else half_b

    def implied(w, log_v):
        vm, vl = np.exp(log_v)
        bm, dl = float(df_m(vm)), float(df_l(vl))
        h, rm, rl = loop.response(w, bm, dl)
        a = amplitude(abs(h))
        return h, a, rm, rl, bm, dl, np.log([w * n * abs(rm) * a, w * abs(rl) * a])

    guess = [None]

    def consistent(w):
        start = guess[0]
        if start is None:
            start = np.log([w * n * half_b, 0.5 * w * half_b])
        log_v, _, ier, _ = fsolve(lambda z: implied(w, z)[-1] - z, start, full_output=True,
                                  xtol=1e-10)
        out = implied(w, log_v)
        if ier != 1 or np.max(np.abs(out[-1] - log_v)) > 1e-6:
            return None
        guess[0] = log_v
        return out

    def phase(w):
        out = consistent(w)
        return np.nan if out is None else float(np.angle(-out[0]))

    omegas = TWO_PI / np.geomspace(20.0, 0.02, HB_POINTS)
    phases = [phase(w) for w in omegas]
    solutions = []
    for i in range(len(omegas) - 1):
        p0, p1 = phases[i], phases[i + 1]
        if not (np.isfinite(p0) and np.isfinite(p1)) or p0 * p1 > 0.0:
            continue
        if abs(p0) > 0.5 * math.pi or abs(p1) > 0.5 * math.pi:
            continue   # a wrap at ±π, not a crossing of the negative real axis
        guess[0] = None
        consistent(omegas[i])
        try:
            w = brentq(phase, omegas[i], omegas[i + 1], xtol=1e-9)
        except (ValueError, RuntimeError):
            continue
        out = consistent(w)
        if out is None:
            continue
        h, a, rm, rl, bm, dl, _ = out
        if not h.real < -1.0:
            continue
        solutions.append({
            'period_s': TWO_PI / w, 'omega_rad_s': w, 'e_amplitude_rad': a,
            'load_amplitude_rad': abs(rl) * a, 'motor_amplitude_rad': abs(rm) * a,
            'bm_nms_rad': bm, 'dl_nms_rad': dl, 'h_real': float(h.real)})
    solutions.sort(key=lambda s: -s['period_s'])
    return solutions


def predict_cycle(solutions):
    """The cycle the balance predicts, or None: the motor-driven solution (the motor's
    amplitude above the load's) with a period of at most :data:`CYCLE_MAX_PERIOD_S`, the
    largest if several. :returns: (prediction or None, the other solutions)."""
    fits = [s for s in solutions if s['period_s'] <= CYCLE_MAX_PERIOD_S
            and s['motor_amplitude_rad'] >= s['load_amplitude_rad']]
    if not fits:
        return None, list(solutions)
    best = max(fits, key=lambda s: s['motor_amplitude_rad'])
    return best, [s for s in solutions if s is not best]


def _plain_g(cp, feedback):
    """The ideal loop the play operator sees, θl -> −θm/n, or None (held: no θl)."""
    kp, kd, wb = cp.kp_gain, cp.kd_gain, cp.blend_rad_s
    if feedback == 'paper':
        return control.tf([kd, kp], [1.0, 0.0, 0.0])
    if feedback == 'dual_loop':
        return control.tf([kp], [1.0, kd, 0.0])
    if feedback == 'blend':
        # θ̈m/n = −kp·(θm/n + L·(θl − θm/n)) − kd·θ̇m/n, L = wb/(s + wb)
        return control.tf([kp * wb], [1.0, kd + wb, kd * wb + kp, 0.0])
    return None


def plain_describing_function(cp, pp, feedback, omega=None):
    """The plain DF: python-control's friction-dominated backlash (total gap b) against
    the ideal loop (:func:`_plain_g`). :returns: ({'period_s', 'amplitude_rad' (load:
    the play's output amplitude A − b/2), 'motor_amplitude_rad'} or None, the response
    (a ``DescribingFunctionResponse``) or None)."""
    g = _plain_g(cp, feedback)
    if g is None:
        return None, None
    b = pp.backlash_rad
    amps = 0.5 * b * (1.0 + np.geomspace(1e-4, 50.0, 300))
    omega = TWO_PI / np.geomspace(20.0, 0.05, 800) if omega is None else omega
    response = control.describing_function_response(
        g, control.friction_backlash_nonlinearity(b), amps, omega=omega, refine=True)
    cycles = [(a, w) for a, w in response.intersections
              if w > 0.0 and a > 0.5 * b and TWO_PI / w <= 20.0]
    if not cycles:
        return None, response
    a, w = max(cycles, key=lambda c: c[0])
    return {'period_s': TWO_PI / w, 'amplitude_rad': a - 0.5 * b,
            'motor_amplitude_rad': a}, response


# -- the simulated side ------------------------------------------------------------------

def _rest_scenario(setup):
    return dataclasses.replace(setup.scenario, gravity=False, weight_mass_kg=0.0, wall=False,
                               user_torque_nm=0.0, theta_l0_rad=0.0)


# == 2. the linear discrete-time loop at a fixed Jc ====================================

_CTRL_STATES = ('omega_m', 'theta_m_prev', 'omega_l', 'theta_l_prev', 'medob', 'omega_c',
                'theta_c', 'dob', 'tau_applied', 'blend')


def _controller_matrices(cp, feedback, inv_kf):
    ts, n, jm, jl = cp.ts_s, cp.n, cp.jm_kgm2, cp.jl_kgm2

    def lowpass(g):
        a = 1.0 / (1.0 + g * ts)
        return a, g * ts * a

    a_pd, _ = lowpass(cp.g_pd_rad_s)
    ga_pd = cp.g_pd_rad_s * a_pd
    a_q, b_q = lowpass(cp.g_medob_rad_s)
    a_d, b_d = lowpass(cp.g_dob_rad_s)
    a_b, b_b = lowpass(cp.blend_rad_s)
    g_medob, g_dob = cp.g_medob_rad_s, cp.g_dob_rad_s
    c1, c0 = 2.0 * cp.zeta_tau * cp.omega_tau_rad_s, cp.omega_tau_rad_s ** 2
    kp, kd = cp.kp_gain, cp.kd_gain
    blend = feedback.startswith('blend')

    def f(x, u):
        w_m, xm_prev, w_l, xl_prev, medob, w_c, th_c, dob, tau_applied, gb = (
            list(x) + [0.0])[:len(_CTRL_STATES)]
        th_m, th_l = u
        # 1. pseudo-derivatives: w[k] = a·w[k-1] + g·a·(θ[k] − θ[k-1])
        w_m = a_pd * w_m + ga_pd * (th_m - xm_prev)
        w_l = a_pd * w_l + ga_pd * (th_l - xl_prev)
        # 3. MEDOB on the torque in force (sent last cycle), τf = 0 (dead zone)
        p = g_medob * (jl * w_l + n * jm * w_m)
        medob = a_q * medob + b_q * (n * tau_applied + p)
        tau_ext = medob - p
        # 6. impedance, semi-implicit Euler, Kf = Jc
        a_c = tau_ext * inv_kf - c1 * w_c - c0 * th_c
        w_c = w_c + a_c * ts
        th_c = th_c + w_c * ts
        # 7. eq. 11 on the chosen feedback (command 0: the loop's deviation)
        if blend:
            gb = a_b * gb + b_b * (th_l - th_m / n)
        pos, vel, scale = _law(cp, feedback, th_m, th_l, w_m, w_l, gb)
        alpha = -a_c + kp * (-pos - th_c) + kd * scale * (-vel - w_c)
        # 8. DOB on the torque in force, then the reference torque
        q = g_dob * jm * w_m
        dob = a_d * dob + b_d * (tau_applied + q)
        tau = n * jm * alpha + dob - q
        x_next = [w_m, th_m, w_l, th_l, medob, w_c, th_c, dob, tau] + ([gb] if blend else [])
        return np.array(x_next), np.array([tau])

    nx = len(_CTRL_STATES) - (0 if blend else 1)
    return _linearise(f, nx, 2)


def controller_ss(cp, feedback=None, kf_kgm2=None):
    """The joint controller at rest as a discrete ``control.ss`` (dt = Ts).

    Inputs (θm rad at the motor, θl rad), output the torque τm (N·m) sent this cycle;
    states :data:`_CTRL_STATES` (the blend's only for the blends). It is
    :class:`JointController` line by line with Kf fixed (`kf_kgm2`, default the fixed Jc),
    the friction model in its dead zone, τ̂bl off, and no saturation; for a `*_hold`
    law, the held state (the loop on the motor).
    """
    feedback = cp.feedback if feedback is None else feedback
    kf = cp.jc_fixed_kgm2 if kf_kgm2 is None else kf_kgm2
    a, b, c, d = _controller_matrices(cp, feedback, 1.0 / kf)
    return control.ss(a, b, c, d, cp.ts_s, inputs=['theta_m', 'theta_l'], outputs=['tau_m'],
                      states=list(_CTRL_STATES[:len(a)]))


def plant_ss(pp, ts_s, delay_cycles=0):
    """The two-inertia plant with the gear engaged (Ks, Ds, no backlash) and viscous
    friction, ZOH-discretised at `ts_s`, after a delay of `delay_cycles` on the torque.

    Input τm (N·m at the motor), outputs (θm rad at the motor, θl rad); states
    (θm, θ̇m, θl, θ̇l) and the delay line.
    """
    n, jm, jl, ks, ds = pp.n, pp.jm_kgm2, pp.jl_kgm2, pp.ks_nm_rad, pp.ds_nms_rad

    def f(x, u):
        th_m, w_m, th_l, w_l = x
        tau_s = ks * (th_m / n - th_l) + ds * (w_m / n - w_l)
        dx = (w_m, (u[0] - tau_s / n - pp.dv_m_nms_rad * w_m) / jm, w_l,
              (tau_s - pp.dv_l_nms_rad * w_l) / jl)
        return np.array(dx), np.array([th_m, th_l])

    plant = control.c2d(control.ss(*_linearise(f, 4, 1)), ts_s, method='zoh')
    return control.series(delay_ss(delay_cycles, ts_s), plant)


def delay_ss(delay_cycles, ts_s):
    """A delay of `delay_cycles` whole periods as a discrete ``control.ss``."""
    d = int(delay_cycles)
    if d == 0:
        return control.ss([], [], [], [[1.0]], ts_s)
    a = np.eye(d, k=-1)
    b = np.zeros((d, 1))
    b[0, 0] = 1.0
    c = np.zeros((1, d))
    c[0, -1] = 1.0
    return control.ss(a, b, c, [[0.0]], ts_s)


def closed_loop(cp, pp, delay_cycles=0, feedback=None, kf_kgm2=None, plant=None):
    """The discrete closed loop (``control.feedback``, positive: τ = K·θ), as
    ``control.ss``; its `.poles()` are the loop's eigenvalues."""
    plant = plant_ss(pp, cp.ts_s, delay_cycles) if plant is None else plant
    return control.feedback(plant, controller_ss(cp, feedback, kf_kgm2), sign=1)


def spectral_radius(cp, pp, delay_cycles=0, feedback=None, kf_kgm2=None, plant=None):
    """The largest |eigenvalue| of :func:`closed_loop` (> 1: unstable)."""
    poles = closed_loop(cp, pp, delay_cycles, feedback, kf_kgm2, plant).poles()
    return float(np.max(np.abs(poles)))


class _Sweep:
    """Spectral radius across Jc for one configuration: the plant built once, the
    controller's matrices affine in 1/Kf (only the impedance's input scales with it)."""

    def __init__(self, cp, pp, delay_cycles=0, feedback='paper', jn_kgm2=None):
        self.ts = cp.ts_s
        self.jn = cp.jn_kgm2 if jn_kgm2 is None else jn_kgm2
        self.plant = plant_ss(pp, cp.ts_s, delay_cycles)
        zero = _controller_matrices(cp, feedback, 0.0)
        one = _controller_matrices(cp, feedback, 1.0)
        self._k0 = zero
        self._k1 = [m1 - m0 for m0, m1 in zip(zero, one)]

    def radius(self, ratio):
        inv_kf = 1.0 / (ratio * self.jn)
        k = control.ss(*[m0 + inv_kf * m1 for m0, m1 in zip(self._k0, self._k1)], self.ts)
        poles = control.feedback(self.plant, k, sign=1).poles()
        return float(np.max(np.abs(poles)))

    def unstable(self, ratio):
        return self.radius(ratio) > 1.0


def jc_boundary(cp, pp, delay_cycles=0, feedback='paper', jn_kgm2=None, grid=JC_GRID):
    """Where the loop at a fixed Jc changes stability across Jc/Jn (`grid`, bisected).

    :returns: {'below': Jc/Jn under which it is unstable (None: stable at the grid's
        low end), 'above': Jc/Jn over which it is unstable (None: stable at the high
        end), 'unstable_everywhere': bool}
    """
    sweep = _Sweep(cp, pp, delay_cycles, feedback, jn_kgm2)
    flags = [sweep.unstable(r) for r in grid]
    out = {'below': None, 'above': None, 'unstable_everywhere': all(flags)}
    if out['unstable_everywhere']:
        return out

    def bisect(lo, hi, unstable_low):
        for _ in range(BISECTIONS):
            mid = math.sqrt(lo * hi)
            if sweep.unstable(mid) == unstable_low:
                lo = mid
            else:
                hi = mid
        return math.sqrt(lo * hi)

    if flags[0]:
        i = flags.index(False)
        out['below'] = bisect(grid[i - 1], grid[i], True)
    if flags[-1]:
        i = len(flags) - 1 - flags[::-1].index(False)
        out['above'] = bisect(grid[i], grid[i + 1], False)
    return out


def delay_onset(cp, pp, jn_kgm2=None, feedback='paper', limit=1000):
    """The smallest transport delay (whole cycles) at which the stiff end of the grid
    (Jc/Jn = 1e4) is unstable, or None up to `limit`; the stable range shrinks from
    there on."""
    def unstable(d):
        return _Sweep(cp, pp, d, feedback, jn_kgm2).unstable(float(JC_GRID[-1]))

    if unstable(0):
        return 0
    lo, hi = 0, 1
    while not unstable(hi):
        lo, hi = hi, 2 * hi
        if hi > limit:
            return None
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if unstable(mid):
            hi = mid
        else:
            lo = mid
    return hi


def _with_error(cp, error):
    name, factor = error
    field = 'jl_kgm2' if name == 'jl' else 'jm_kgm2'
    return cp.replace(**{field: getattr(cp, field) * factor})


def _error_key(error):
    return f'{error[0]}_x{error[1]:g}'


# -- the nonlinear checks ----------------------------------------------------------------

def _linear_plant(pp):
    """The plant the linear model describes: no backlash, no Coulomb friction."""
    return dataclasses.replace(pp, backlash_arcmin=0.0, tau_c_m_nm=0.0, stribeck_m_nm=0.0,
                               tau_c_l_nm=0.0)


def _linear_controller(cp):
    """The controller the linear model describes: paper law, Kf fixed, no friction
    model, no τ̂bl."""
    return cp.replace(feedback='paper', kf_mode='fixed', tau_fc_nm=0.0, dv_nms_rad=0.0,
                      ate_compensation=False, ate_in_impedance=False)


def _check_job(setup, cp, ratio, jn):
    """simulate()'s arguments for a check: a 0.01 rad step at Jc = `ratio`·Jn, on the
    plant the linear model describes."""
    traj = point_to_point(0.0, CHECK_STEP_S, 0.0, CHECK_STEP_RAD)
    ctrl = _linear_controller(cp).replace(jc_fixed_kgm2=ratio * jn)
    return (ctrl, _linear_plant(setup.plant), _rest_scenario(setup), traj, CHECK_DURATION_S,
            10)


def _check_verdict(run):
    """Stable unless non-finite, beyond :data:`CHECK_BOUND_RAD`, or the error over the
    last 0.25 s exceeds twice its peak over the 0.25 s after the step."""
    err = run['theta_cmd_rad'] - run['theta_l_rad']
    if not np.all(np.isfinite(err)):
        return False, None
    t = run['t_s']
    early = np.max(np.abs(err[(t >= CHECK_STEP_S) & (t < CHECK_STEP_S + 0.25)]))
    late = np.max(np.abs(err[t >= t[-1] - 0.25]))
    growth = float(late / max(early, 1e-12))
    return not (np.max(np.abs(err)) > CHECK_BOUND_RAD or growth > 2.0), growth


# == 3. Jn/2 on the paper's rig ========================================================

def _first(values, predicate):
    for v in values:
        if predicate(v):
            return v
    return None


def _bisect_needed(lo, hi, unstable, steps=16, log=True):
    """The smallest value in (lo, hi] at which `unstable(value)` holds (None if not at
    hi), assuming one change of verdict."""
    if not unstable(hi):
        return None
    if unstable(lo):
        return lo
    for _ in range(steps):
        mid = math.sqrt(lo * hi) if log else 0.5 * (lo + hi)
        if unstable(mid):
            hi = mid
        else:
            lo = mid
    return hi


def _jn_half(cp, pp, jn, stiff_end):
    """What moves the boundary above Jc = Jn/2, one factor at a time (others default)."""
    half = 0.5

    def at_half(c=cp, p=pp, d=0):
        return _Sweep(c, p, d, 'paper', jn).unstable(half)

    delays = (0, 1, 2, 5, 10, 20, 40, 60, 80, 100, 150, 200)
    delay_half = _first(delays, lambda d: at_half(d=d))
    out = {
        'delay_cycles_needed': delay_half,
        'delay_cycles_swept': max(delays),
        'delay_cycles_stiff_end_unstable': stiff_end,
        'g_medob_rad_s_needed': _bisect_needed(
            cp.g_medob_rad_s, 1e6, lambda g: at_half(c=cp.replace(g_medob_rad_s=g))),
        'g_pd_rad_s_needed': _first(
            (10.0, 30.0, 100.0, 300.0, 3000.0, 1e4, 3e4, 1e5),
            lambda g: at_half(c=cp.replace(g_pd_rad_s=g))),
        'g_dob_rad_s_needed': _first(
            (30.0, 100.0, 1000.0, 3000.0, 1e4, 3e4),
            lambda g: at_half(c=cp.replace(g_dob_rad_s=g))),
        'jl_factor_needed': _bisect_needed(
            1.0, 10.0, lambda f: at_half(c=cp.replace(jl_kgm2=cp.jl_kgm2 * f))),
        'jm_factor_needed': _bisect_needed(
            1.0, 10.0, lambda f: at_half(c=cp.replace(jm_kgm2=cp.jm_kgm2 * f))),
        'ks_nm_rad_needed': _first(
            (1e6, 1e5, 3e4, 1e4, 1000.0, 300.0, 100.0, 30.0, 10.0),
            lambda k: at_half(p=dataclasses.replace(pp, ks_nm_rad=k))),
    }
    out['g_medob_ts_needed'] = (None if out['g_medob_rad_s_needed'] is None
                                else out['g_medob_rad_s_needed'] * cp.ts_s)
    if out['jl_factor_needed'] is not None:
        out['inertia_error_needed_over_jn'] = (out['jl_factor_needed'] - 1.0) * cp.jl_kgm2 / jn
    return out


# == the experiment ====================================================================

def _rounded(x, digits=4):
    return None if x is None else float(f'{x:.{digits}g}')


def _ladder(cp, pp, full):
    """The paper law's predicted period as the model is refined (see the docstring);
    `full` is the prediction of the whole model, already made."""
    steps = [
        ('gear_ideal_dob', {'ideal_dob': True, 'ideal_filters': True, 'zoh': False}),
        ('gear_dob', {'ideal_filters': True, 'zoh': False, 'no_motor_friction': True}),
        ('gear_dob_motor_friction', {'ideal_filters': True, 'zoh': False}),
        ('full', None),
        ('full_smoothed_friction', {'smoothed_friction': True}),
    ]
    out = {}
    for name, opts in steps:
        if opts is None:
            out[name] = {'period_s': None if full is None else _rounded(full['period_s'])}
            continue
        opts = dict(opts)
        if opts.pop('no_motor_friction', False):
            pp_step = dataclasses.replace(pp, tau_c_m_nm=0.0, stribeck_m_nm=0.0)
        else:
            pp_step = pp
        cycle, others = predict_cycle(harmonic_balance(cp, pp_step, 'paper', **opts))
        out[name] = {'period_s': None if cycle is None else _rounded(cycle['period_s']),
                     'other_periods_s': [_rounded(o['period_s']) for o in others]}
    return out


def _nyquist_data(cp, pp, feedback, linearisation):
    """H(jω) per ω (the figure's curve) at the (bm, dl) of `linearisation`."""
    loop = _CutLoop(cp, pp, feedback)
    omega = np.geomspace(0.3, 3000.0, 600)
    h = np.array([loop.response(w, linearisation['bm_nms_rad'],
                                linearisation['dl_nms_rad'])[0] for w in omega])
    data = {'omega_rad_s': omega, 'h': h}
    g = _plain_g(cp, feedback)
    if g is not None:
        data['g_plain'] = np.array([complex(g(1j * w)) for w in omega])
    return data


def _describing_functions(cp, pp, rest_runs):
    """{feedback: prediction, simulation, ...} and the paper law's cycle (or None)."""
    df, paper_cycle = {}, None
    for name in FEEDBACKS:
        predicted, others = predict_cycle(harmonic_balance(cp, pp, name))
        plain, _ = plain_describing_function(cp, pp, name)
        simulated, details = classify_cycle(rest_runs[name], pp.n)
        if name == 'paper':
            paper_cycle = predicted
        df[name] = {
            'predicted': None if predicted is None else {
                'period_s': predicted['period_s'],
                'amplitude_rad': predicted['load_amplitude_rad'],
                'motor_amplitude_rad': predicted['motor_amplitude_rad'],
                'e_amplitude_rad': predicted['e_amplitude_rad'],
                'bm_nms_rad': predicted['bm_nms_rad'], 'dl_nms_rad': predicted['dl_nms_rad']},
            'simulated': simulated,
            'plain': plain,
            'python_control': (None if predicted is None
                               else _python_control_cycle(cp, pp, name, predicted)),
            'other_solutions': [{k: s[k] for k in ('period_s', 'load_amplitude_rad',
                                                  'motor_amplitude_rad')} for s in others],
            'details': details,
        }
    return df, paper_cycle


def _boundaries(base, pp, jn):
    """The lower Jc/Jn boundary ({sweep: {value: boundary or None}}) of the paper law
    across delay, g_medob, g_pd, inertia error and Ks, some also with the checks' error."""
    error = _with_error(base, CHECK_ERROR)
    key = _error_key(CHECK_ERROR)

    def below(cp, p=pp, d=0):
        return jc_boundary(cp, p, d, 'paper', jn)['below']

    def ks(k):
        return dataclasses.replace(pp, ks_nm_rad=k)

    return {
        'delay_cycles': {str(d): below(base, d=d) for d in DELAYS},
        f'delay_cycles_{key}': {str(d): below(error, d=d) for d in DELAYS},
        'g_medob_rad_s': {f'{g:g}': below(base.replace(g_medob_rad_s=g)) for g in G_MEDOBS},
        'g_pd_rad_s': {f'{g:g}': below(base.replace(g_pd_rad_s=g)) for g in G_PDS},
        f'g_pd_rad_s_{key}': {f'{g:g}': below(error.replace(g_pd_rad_s=g)) for g in G_PDS},
        'inertia_error': {_error_key(e): below(_with_error(base, e)) for e in INERTIA_ERRORS},
        'ks_nm_rad': {f'{k:g}': below(base, ks(k)) for k in KS},
        f'ks_nm_rad_{key}': {f'{k:g}': below(error, ks(k)) for k in KS},
    }


def stability(setup):
    """The describing-function and linear stability analyses, checked by simulation.

    An experiment like :func:`~tsic_ros.sim.experiments.table3`: the rest runs and the
    nonlinear checks go to the process pool (`experiment.jobs`); 20-30 s on two cores.

    :param setup: :class:`~tsic_ros.sim.experiments.Setup`
    :returns: (summary, runs). summary (JSON-ready; periods s, amplitudes rad at the
        load, Jc as Jc/Jn, bandwidths rad/s):

        - `describing_function`: {feedback: {'predicted', 'simulated' (each
          {'period_s', 'amplitude_rad', ...} or None), 'plain' (the play-operator DF),
          'python_control' (its own DF intersection at the same linearisation),
          'other_solutions', 'details'}} for every law of FEEDBACKS
        - `ladder`: the paper law's predicted period as the model is refined
        - `linear`: {'jn_kgm2', 'range_jc_over_jn', 'boundary_jc_over_jn' ({sweep:
          {value: Jc/Jn below which unstable, or None}}), 'upper_boundary_jc_over_jn'
          (above which unstable), 'checks' ([{'jc_over_jn', 'delay_cycles',
          'predicted_stable', 'simulated_stable', ...}])}
        - `jn_half`: what, alone, makes Jc = Jn/2 unstable

        runs: {'rest': {feedback: simulate() record}, 'checks': [record], 'df': the
        frequency responses the figures draw}
    """
    # Imported here: experiments may list this experiment (no import cycle).
    from tsic_ros.sim.experiments import rest_job, simulate_all

    cp, pp = setup.control, setup.plant
    jn = cp.jn_kgm2
    base, lin_pp = _linear_controller(cp), _linear_plant(pp)
    error = _with_error(base, CHECK_ERROR)
    # Where the checks go: both sides of the inertia error's boundary, and of the stiff
    # end's at a delay past the onset.
    onset = delay_onset(base, lin_pp, jn)
    below = jc_boundary(error, lin_pp, 0, 'paper', jn)['below']
    points = [] if below is None else [(below * f, 0) for f in CHECK_BELOW + CHECK_ABOVE]
    delay = None if onset is None else math.ceil(CHECK_DELAY * onset)
    above = None if delay is None else jc_boundary(base, lin_pp, delay, 'paper', jn)['above']
    delayed = ([] if above is None
               else [(above * f, delay) for f in CHECK_DELAY_BELOW + CHECK_DELAY_ABOVE])
    # The simulations: the rest runs and the checks, the delayed ones with simulate()'s
    # delay line (on the readings; for the loop's stability the same as on the torque).
    rest = dataclasses.replace(setup, scenario=_rest_scenario(setup))
    sims = simulate_all(setup, [rest_job(rest, setup.control.replace(feedback=name))
                                for name in FEEDBACKS]
                        + [_check_job(setup, error, r, jn) for r, _ in points]
                        + [_check_job(setup, base, r, jn) + ((), d) for r, d in delayed])
    rest_runs = dict(zip(FEEDBACKS, sims[:len(FEEDBACKS)]))
    check_runs = sims[len(FEEDBACKS):]

    df, paper_cycle = _describing_functions(cp, pp, rest_runs)
    checks = []
    for (ratio, d), run in zip(points + delayed, check_runs):
        radius = _Sweep(base if d else error, lin_pp, d, 'paper', jn).radius(ratio)
        stable, growth = _check_verdict(run)
        checks.append({
            'jc_over_jn': ratio, 'delay_cycles': d,
            'inertia_error': None if d else _error_key(CHECK_ERROR),
            'spectral_radius': radius, 'predicted_stable': radius <= 1.0,
            'simulated_stable': stable, 'error_growth': growth})
    upper_delays = ([] if onset is None
                    else sorted({math.ceil(f * onset) for f in UPPER_DELAYS}))
    summary = {
        'describing_function': df,
        'ladder': {
            'plain': {'period_s': _rounded((df['paper']['plain'] or {}).get('period_s'))},
            **_ladder(cp, pp, paper_cycle),
            'simulated': {
                'period_s': _rounded((df['paper']['simulated'] or {}).get('period_s'))}},
        'linear': {
            'jn_kgm2': jn, 'range_jc_over_jn': [float(JC_GRID[0]), float(JC_GRID[-1])],
            'boundary_jc_over_jn': _boundaries(base, lin_pp, jn),
            'upper_boundary_jc_over_jn': {
                'delay_onset_cycles': onset,
                'delay_cycles': {str(d): jc_boundary(base, lin_pp, d, 'paper', jn)['above']
                                 for d in upper_delays}},
            'checks': checks},
        'jn_half': _jn_half(base, lin_pp, jn, onset),
    }
    linearisation = paper_cycle or {'bm_nms_rad': 1e-3, 'dl_nms_rad': 0.5}
    curves = {'backlash_rad': pp.backlash_rad, 'ks_nm_rad': pp.ks_nm_rad, 'n': pp.n,
              'linearisation': {k: linearisation[k] for k in ('bm_nms_rad', 'dl_nms_rad')},
              'curves': {name: _nyquist_data(cp, pp, name, linearisation)
                         for name in FEEDBACKS}}
    return summary, {'rest': rest_runs, 'checks': check_runs, 'df': curves}


def _cycle_text(cycle, amplitude='amplitude_rad'):
    if cycle is None:
        return 'none'
    return '{:.3f} s / {:.2f} mrad'.format(cycle['period_s'], 1e3 * cycle[amplitude])


def _value_text(value, digits=3):
    return '-' if value is None else f'{value:.{digits}g}'


def stability_table(summary):
    """Human-readable lines of :func:`stability`'s summary (for the experiment CLI)."""
    lines = ['limit cycle at rest (period / load amplitude)',
             '  law          plain DF              predicted             simulated']
    for name, entry in summary['describing_function'].items():
        plain, predicted, simulated = (_cycle_text(entry[k])
                                       for k in ('plain', 'predicted', 'simulated'))
        lines.append(f'  {name:<11}  {plain:<20}  {predicted:<20}  {simulated}')
    ladder = ', '.join('{} {}'.format(k, _value_text(v['period_s']))
                       for k, v in summary['ladder'].items())
    lines.append(f'  paper law as the model is refined [s]: {ladder}')
    lin = summary['linear']
    jn = lin['jn_kgm2']
    lines.append(f'linear loop at a fixed Jc (Jn = {jn:.4f} kg·m²): Jc/Jn below which it is '
                 'unstable')
    for sweep, table in lin['boundary_jc_over_jn'].items():
        cells = ', '.join(f'{k}: {_value_text(v, 4)}' for k, v in table.items())
        lines.append(f'  {sweep:<22} {cells}')
    upper = lin['upper_boundary_jc_over_jn']
    onset = upper['delay_onset_cycles']
    cells = ', '.join(f'{k}: {_value_text(v)}' for k, v in upper['delay_cycles'].items())
    lines.append(f'  above which (delay in cycles; onset {onset}): {cells}')
    checks = lin['checks']
    agree = sum(c['predicted_stable'] == c['simulated_stable'] for c in checks)
    lines.append(f'  nonlinear checks: {agree}/{len(checks)} agree with the linear model')
    half = summary['jn_half']
    needed = {k: _value_text(half[k]) for k in (
        'jl_factor_needed', 'jm_factor_needed', 'g_medob_rad_s_needed', 'delay_cycles_needed',
        'g_pd_rad_s_needed', 'g_dob_rad_s_needed', 'ks_nm_rad_needed')}
    lines.append('Jc = Jn/2 unstable with, alone: controller Jl x{jl_factor_needed} or Jm '
                 'x{jm_factor_needed}; g_medob {g_medob_rad_s_needed} rad/s; delay '
                 '{delay_cycles_needed}; g_pd {g_pd_rad_s_needed}, g_dob {g_dob_rad_s_needed}, '
                 'Ks {ks_nm_rad_needed}'.format(**needed))
    lines.append('  (the stiff end is unstable from {} cycles of delay)'.format(
        half['delay_cycles_stiff_end_unstable']))
    return lines
