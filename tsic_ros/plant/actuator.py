"""The virtual actuator: two inertias, gear with backlash, true friction, environment."""

import cmath
import dataclasses
import math
import random
from math import cos, exp, floor, tanh

from tsic_ros.constants import GRAVITY_M_S2

TWO_PI = 2.0 * math.pi
# An exact period holds the Coulomb friction of the motor at its start; that is done only
# where its slope s is flat enough for it: s·Ts/Jm <= EXACT_SLOPE_TOL (see `Actuator`).
EXACT_SLOPE_TOL = 0.01
# Beyond |θ̇m| = STRIBECK_SPAN·vs the Stribeck bump exp(−(θ̇m/vs)²) is below 1e-15.
STRIBECK_SPAN = 6.0
# The longest time stepped exactly in one go: a longer control period is split into
# equal parts of at most this, over which the torques held and the stiff friction's mean
# stay accurate (1 ms: five parts, as close to a fine reference as 10 sub-steps or closer,
# for about their cost; 1e-9 spare so that 200 µs is one part).
EXACT_MAX_TS = 200e-6 * (1.0 + 1e-9)
# What a period changes (Actuator.state): the time, both inertias' state, the torques.
STATE_FIELDS = ('t_s', 'theta_m_rad', 'omega_m_rad_s', 'theta_l_rad', 'omega_l_rad_s',
                'tau_m_nm', 'tau_s_nm', 'tau_ext_nm', 'tau_contact_nm')
# Changes of the gear's mode (engage, leave a flank) located within one exact period; a
# period with more is sub-stepped.
MAX_EVENTS = 6


@dataclasses.dataclass
class GroundTruth:
    """What really happened in the last period; for tests and recordings, never control."""

    t_s: float
    theta_m_rad: float
    omega_m_rad_s: float
    theta_l_rad: float
    omega_l_rad_s: float
    tau_m_nm: float
    tau_s_nm: float
    tau_ext_nm: float
    tau_contact_nm: float
    engaged: bool


def expm2(a11, a12, a21, a22, t):
    """exp([[a11, a12], [a21, a22]]·t) as (m11, m12, m21, m22): scaling and squaring of a
    Taylor series (pure Python, for a once-per-plant precomputation)."""
    norm = max(abs(a11) + abs(a12), abs(a21) + abs(a22)) * t
    squarings = max(0, math.ceil(math.log2(norm / 0.1))) if norm > 0.1 else 0
    s = t / 2.0 ** squarings
    b11, b12, b21, b22 = a11 * s, a12 * s, a21 * s, a22 * s
    m11, m12, m21, m22 = 1.0, 0.0, 0.0, 1.0  # the sum of the series
    p11, p12, p21, p22 = 1.0, 0.0, 0.0, 1.0  # its term B^k / k!
    for k in range(1, 20):
        p11, p12, p21, p22 = ((p11 * b11 + p12 * b21) / k, (p11 * b12 + p12 * b22) / k,
                              (p21 * b11 + p22 * b21) / k, (p21 * b12 + p22 * b22) / k)
        m11, m12, m21, m22 = m11 + p11, m12 + p12, m21 + p21, m22 + p22
    for _ in range(squarings):
        m11, m12, m21, m22 = (m11 * m11 + m12 * m21, m11 * m12 + m12 * m22,
                              m21 * m11 + m22 * m21, m21 * m12 + m22 * m22)
    return m11, m12, m21, m22


def speed_threshold(coulomb_nm, eps_rad_s, inertia_kgm2, ts_s, tol=EXACT_SLOPE_TOL):
    """Smallest |ω| above which the smoothed Coulomb friction `coulomb·tanh(ω/eps)` has a
    slope s with s·Ts/J <= tol (0 when even its slope at rest, coulomb/eps, is that flat)."""
    q = tol * inertia_kgm2 * eps_rad_s / (coulomb_nm * ts_s) if coulomb_nm > 0.0 else 2.0
    if q >= 1.0:
        return 0.0
    return eps_rad_s * math.acosh(1.0 / math.sqrt(q))  # where sech²(ω/eps) = q


def motor_friction(p):
    """The motor's true friction (as the sub-steps have it) as a function of the speed
    returning (N·m, its slope in N·m·s/rad)."""
    tc, dv, inv_eps = p.tau_c_m_nm, p.dv_m_nms_rad, 1.0 / p.coulomb_smoothing_rad_s
    st, inv_st_w = p.stribeck_m_nm, 1.0 / p.stribeck_speed_rad_s

    def friction(w):
        th = tanh(w * inv_eps)
        sech2 = 1.0 - th * th
        if st:
            u = w * inv_st_w
            bump = st * exp(-u * u)
            return ((tc + bump) * th + dv * w,
                    (tc + bump) * sech2 * inv_eps + dv - 2.0 * bump * th * u * inv_st_w)
        return tc * th + dv * w, tc * sech2 * inv_eps + dv

    return friction


def friction_shift(friction, slope_0, w_m1, f_0, r_w, tol):
    """How much to add to the motor friction `f_0` (N·m) held over a period that starts
    where its slope is `slope_0` (N·m·s/rad) and, with `f_0` held, ends at the speed
    `w_m1`; `r_w` is the end speed's response to a held motor torque (rad/s per N·m);
    `friction` is :func:`motor_friction`'s. None if Newton's method does not converge to
    `tol` (N·m).

    The friction held becomes f_0 + δ = (1 − θ)·f(w0) + θ·f(w1), w1 the end speed that
    it implies: θ·f(w1) is solved for on the true friction f, so a speed that crosses the
    Coulomb smoothing is followed through it; θ makes this exact for a friction linear in
    the speed with the slope s at w0 (the speed relaxing by exp(−s·r_w)): it is ½ for a
    flat slope and tends to 1 (implicit) for a stiff one, stable for any slope.
    """
    z = slope_0 * r_w
    if z > 1e-3:
        decay = exp(-z)
        theta = (1.0 - (1.0 - decay) / z) / (1.0 - decay)
    else:
        theta = 0.5 + z / 12.0
    theta_r = theta * r_w
    delta = 0.0
    for _ in range(10):
        f, slope = friction(w_m1 - delta * r_w)
        step = (delta - theta * (f - f_0)) / (1.0 + theta_r * slope)
        delta -= step
        if abs(step) <= tol:
            return delta
    return None


def roots_in(c2, c1, c0, t_end):
    """Real roots of c2·t² + c1·t + c0 in (0, t_end]."""
    if c2 == 0.0:
        roots = [-c0 / c1] if c1 else []
    else:
        disc = c1 * c1 - 4.0 * c2 * c0
        if disc < 0.0:
            return []
        q = -0.5 * (c1 + math.copysign(math.sqrt(disc), c1))
        roots = [q / c2, c0 / q] if q else [0.0]
    return [r for r in roots if 0.0 < r <= t_end]


def exact_stepper(p, sc, ts, hung, modal):
    """The exact period (see :class:`Actuator`) for plant `p`, scenario `sc`, period `ts`,
    with the weight hanging or not: a function (actuator, τm) -> True when done, False
    (nothing changed) where it does not apply. `modal` caches the oscillator's transition
    matrix per link inertia."""
    n = p.n
    inv_n = 1.0 / n
    half_b = 0.5 * p.backlash_rad
    ks, ds = p.ks_nm_rad, p.ds_nms_rad
    tau_dis = p.tau_dis_m_nm
    tc_m, dv_m, inv_eps = p.tau_c_m_nm, p.dv_m_nms_rad, 1.0 / p.coulomb_smoothing_rad_s
    st_m = p.stribeck_m_nm
    inv_st_w = 1.0 / p.stribeck_speed_rad_s
    span2 = STRIBECK_SPAN ** 2
    tc_l, dv_l = p.tau_c_l_nm, p.dv_l_nms_rad
    jm = p.jm_kgm2
    wm_min = speed_threshold(p.tau_c_m_nm + p.stribeck_m_nm, p.coulomb_smoothing_rad_s, jm,
                             ts)
    wl_min = speed_threshold(p.tau_c_l_nm, p.coulomb_smoothing_rad_s, p.jl_kgm2, ts)
    flat_knee = wm_min == 0.0  # the motor's Coulomb smoothing is never stiff
    friction = motor_friction(p)
    shift_tol = 1e-10 * (p.tau_c_m_nm + p.stribeck_m_nm) + 1e-16
    user, wall, th_w = sc.user_torque_nm, sc.wall, sc.wall_angle_rad
    half_ts = 0.5 * ts
    j_weight = sc.weight_mass_kg * sc.weight_radius_m ** 2 if hung else 0.0
    jl = p.jl_kgm2 + j_weight
    inv_jl = 1.0 / jl
    mgl = sc.link_mass_kg * GRAVITY_M_S2 * sc.link_com_m if sc.gravity else 0.0
    if hung:
        mgl += sc.weight_mass_kg * GRAVITY_M_S2 * sc.weight_radius_m
    # Engaged, at the load: the motor's inertia j1 and the link's j2, their sum j; the
    # deflection x past the flank oscillates with ω0² = Ks/μ, μ = j1·j2/j.
    j1, j2 = n * n * jm, jl
    j = j1 + j2
    r1, r2 = j1 / j, j2 / j
    mu = j1 * j2 / j
    w02 = ks / mu
    if jl not in modal:
        modal[jl] = expm2(0.0, 1.0, -w02, -ds / mu, ts)
    a11, a12, a21, a22 = modal[jl]
    b11, b22 = a11 - 1.0, a22 - 1.0
    c_m, c_l, ts_j = 1.0 / (j1 * w02), 1.0 / (j2 * w02), ts / j
    r1_ts_n, r2_ts, n_r2 = r1 * ts * inv_n, r2 * ts, n * r2
    # The end state (θm, θ̇m, θl, θ̇l) per N·m more motor torque held over the period:
    # engaged (re_*) and in the gap (rf_*).
    dx, ddx = c_m * n * (1.0 - a11), -a21 * c_m * n
    d_centre, dw = half_ts * ts * n / j, ts * n / j
    re_th_m, re_w_m = n * (d_centre + r2 * dx), n * (dw + r2 * ddx)
    re_th_l, re_w_l = d_centre - r1 * dx, dw - r1 * ddx
    rf_th_m, rf_w_m = half_ts * ts / jm, ts / jm
    half_dv_m, half_inv_eps = 0.5 * dv_m, 0.5 * inv_eps
    # The oscillator's eigenvalues, for its transition matrix over any time (events).
    c_osc = ds / mu
    root = cmath.sqrt(complex(0.25 * c_osc * c_osc - w02))
    lam1, lam2 = -0.5 * c_osc + root, -0.5 * c_osc - root
    distinct = abs(lam1 - lam2) > 1e-6 * math.sqrt(w02)

    t_tiny = 1e-9 * ts

    def oscillator(t):
        """exp([[0, 1], [−ω0², −Ds/μ]]·t)."""
        if t == ts:
            return a11, a12, a21, a22
        if not distinct:
            return expm2(0.0, 1.0, -w02, -c_osc, t)
        e1, e2 = cmath.exp(lam1 * t), cmath.exp(lam2 * t)
        d = lam1 - lam2
        m12 = ((e1 - e2) / d).real
        return ((lam1 * e2 - lam2 * e1) / d).real, m12, -w02 * m12, \
            ((lam1 * e1 - lam2 * e2) / d).real

    def propagate(state, mode, tm, tl, t):
        """The state (θm, θ̇m, θl, θ̇l) after `t` s in `mode` (the flank, ±1, or 0 in the
        gap) with the torques `tm` on the motor and `tl` on the link held."""
        th_m, w_m, th_l, w_l = state
        if mode:
            m11, m12, m21, m22 = oscillator(t)
            f1 = n * tm
            acc_t = (f1 + tl) * t / j
            de = w_m * inv_n - w_l
            y = th_m * inv_n - th_l - mode * half_b - f1 * c_m + tl * c_l
            dx = (m11 - 1.0) * y + m12 * de
            ddx = m21 * y + (m22 - 1.0) * de
            d_centre = (r1 * w_m * inv_n + r2 * w_l) * t + 0.5 * acc_t * t
            return (th_m + n * d_centre + n_r2 * dx, w_m + n * acc_t + n_r2 * ddx,
                    th_l + d_centre - r1 * dx, w_l + acc_t - r1 * ddx)
        a_m, a_l = tm / jm * t, tl * inv_jl * t
        return (th_m + (w_m + 0.5 * a_m) * t, w_m + a_m,
                th_l + (w_l + 0.5 * a_l) * t, w_l + a_l)

    def engage_time(state, tm, tl, t_end, t_min):
        """(t, flank) of the first time in [0, t_end] at which the gear, in the gap (or
        separating), engages; None if it does not. e(t) is a parabola here: exact. Just
        after an event (`t_min` > 0) the flank just left is not taken again."""
        th_m, w_m, th_l, w_l = state
        e0, de0 = th_m * inv_n - th_l, w_m * inv_n - w_l
        acc = tm / jm * inv_n - tl * inv_jl  # ë
        times = []
        for flank in (1, -1):
            x0 = e0 - flank * half_b
            times += roots_in(0.5 * acc, de0, x0, t_end)  # x = 0
            times += roots_in(0.5 * ks * acc, ks * de0 + ds * acc, ks * x0 + ds * de0,
                              t_end)  # τs = 0
        times.sort()
        for start, stop in zip([0.0] + times, times + [t_end]):
            mid = 0.5 * (start + stop)
            if mid <= t_min:
                continue
            e, de = e0 + (de0 + 0.5 * acc * mid) * mid, de0 + acc * mid
            for flank in (1, -1):
                x = e - flank * half_b
                if flank * x > 0.0 and flank * (ks * x + ds * de) > 0.0:
                    return start, flank
        return None

    def leave_time(state, mode, tm, tl, t_end):
        """The first time in (0, t_end] at which the engaged gear leaves its flank `mode`
        (x, the deflection past it, or τs reaches 0); None if it does not."""
        th_m, w_m, th_l, w_l = state
        x_eq = n * tm * c_m - tl * c_l
        x0, dx0 = th_m * inv_n - th_l - mode * half_b, w_m * inv_n - w_l

        def at(t):  # mode·x, mode·τs and their rates at t
            m11, m12, m21, m22 = oscillator(t)
            y = x0 - x_eq
            x, dx = x_eq + m11 * y + m12 * dx0, m21 * y + m22 * dx0
            ddx = -w02 * (x - x_eq) - c_osc * dx
            return (mode * x, mode * dx), (mode * (ks * x + ds * dx), mode * (ks * dx + ds * ddx))

        ends = at(t_end)
        first = None
        for k in (0, 1):
            hi = t_end if ends[k][0] <= 0.0 else None
            if hi is None and k == 0 and mode * dx0 < 0.0 < ends[0][1]:
                t_turn = t_end * dx0 / (dx0 - mode * ends[0][1])  # x turns in between
                if at(t_turn)[0][0] <= 0.0:
                    hi = t_turn
            if hi is None:
                continue
            lo, t = 0.0, 0.5 * hi  # safeguarded Newton on the sign change in (lo, hi]
            for _ in range(60):
                value, rate = at(t)[k]
                if value > 0.0:
                    lo = t
                else:
                    hi = t
                step = t - value / rate if rate else lo - 1.0
                if not lo < step < hi:
                    step = 0.5 * (lo + hi)
                converged = abs(step - t) <= t_tiny * 1e-3
                t = step
                if converged or hi - lo <= t_tiny * 1e-3:
                    break
            first = t if first is None else min(first, t)
        return first

    def store(act, th_m1, w_m1, th_l1, w_l1, tau_m_nm, tau_s, tau_env, tau_link):
        """The state at the end of an exact period, and what it reports; True."""
        act.theta_m_rad = th_m1
        act.omega_m_rad_s = w_m1
        act.theta_l_rad = th_l1
        act.omega_l_rad_s = w_l1
        act.tau_m_nm = tau_m_nm
        act.tau_s_nm = tau_s
        act.tau_contact_nm = 0.0
        act.tau_ext_nm = tau_env + j_weight * (tau_s + tau_link) * inv_jl if hung else tau_env
        return True

    def events(act, tau_m_nm, state, tm, tl, tau_env, mode):
        """The period with its changes of mode located: exact segments between them."""
        t_left = ts
        for _ in range(MAX_EVENTS):
            if mode:
                t_event, after = leave_time(state, mode, tm, tl, t_left), 0
            else:
                found = engage_time(state, tm, tl, t_left, 0.0 if t_left == ts else t_tiny)
                t_event, after = found if found else (None, 0)
            if t_event is None:
                state = propagate(state, mode, tm, tl, t_left)
                break
            state = propagate(state, mode, tm, tl, t_event)
            t_left -= t_event
            mode = after
        else:
            return False
        th_m1, w_m1, th_l1, w_l1 = state
        if (wall and th_l1 > th_w) or (wl_min and -wl_min <= w_l1 <= wl_min):
            return False
        if mode:
            x1 = th_m1 * inv_n - th_l1 - mode * half_b
            tau_s = ks * x1 + ds * (w_m1 * inv_n - w_l1)
            tau_s = max(tau_s, 0.0) if mode > 0 else min(tau_s, 0.0)
        else:
            tau_s = 0.0
        return store(act, th_m1, w_m1, th_l1, w_l1, tau_m_nm, tau_s, tau_env, tl)

    def exact(act, tau_m_nm):
        th_m = act.theta_m_rad
        w_m = act.omega_m_rad_s
        th_l = act.theta_l_rad
        w_l = act.omega_l_rad_s
        if (wall and th_l > th_w) or (wl_min and -wl_min <= w_l <= wl_min):
            return False
        # The torques held: friction at the start of the period (the motor's corrected
        # below), gravity half a period on (2nd order in Ts), the user's.
        th = tanh(w_m * inv_eps)
        if st_m:
            u = w_m * inv_st_w
            uu = u * u
            bump = st_m * exp(-uu) if uu < span2 else 0.0
        else:
            u = bump = 0.0
        f_m = (tc_m + bump) * th + dv_m * w_m
        tau_env = user + mgl * cos(th_l + half_ts * w_l) if mgl else user
        tau_motor = tau_m_nm - tau_dis - f_m                            # on the motor
        tau_link = -tau_env - tc_l * tanh(w_l * inv_eps) - dv_l * w_l  # on the link
        # The gear's deflection e (at the load), its rate, and the flank that pushes.
        e = th_m * inv_n - th_l
        de = w_m * inv_n - w_l
        x = e - half_b
        if x > 0.0 and ks * x + ds * de > 0.0:
            flank = 1
        else:
            x = e + half_b
            flank = -1 if x < 0.0 and ks * x + ds * de < 0.0 else 0
        if flank:
            # Engaged: the centre of inertia accelerates uniformly, x is a damped
            # oscillator about x_eq = g/ω0² (y = x − x_eq).
            f1 = n * tau_motor
            acc_ts = (f1 + tau_link) * ts_j
            y = x - f1 * c_m + tau_link * c_l
            dx = b11 * y + a12 * de
            ddx = a21 * y + b22 * de
            d_centre = r1_ts_n * w_m + r2_ts * w_l + half_ts * acc_ts
            th_m1 = th_m + n * d_centre + n_r2 * dx
            w_m1 = w_m + n * acc_ts + n_r2 * ddx
            th_l1 = th_l + d_centre - r1 * dx
            w_l1 = w_l + acc_ts - r1 * ddx
        else:
            # Two free inertias, each under a constant torque.
            th_m1 = th_m + w_m * ts + tau_motor * rf_th_m
            w_m1 = w_m + tau_motor * rf_w_m
            a_l = tau_link * inv_jl * ts
            th_l1 = th_l + (w_l + 0.5 * a_l) * ts
            w_l1 = w_l + a_l
        # The motor's friction is held at (1 − θ)·f(w0) + θ·f(w1) instead, θ ≈ ½: more
        # by delta.
        stiff = False
        if flat_knee or (w_m > wm_min and w_m1 > wm_min) or (w_m < -wm_min and w_m1 < -wm_min):
            # Clear of the Coulomb smoothing f is nearly linear over the period (slope s,
            # s·Ts/Jm < EXACT_SLOPE_TOL): its trapezoid mean, f(w0) + s·(w1 − w0)/2.
            if bump or th * th < 1.0:
                delta = (half_dv_m + (tc_m + bump) * (1.0 - th * th) * half_inv_eps
                         - inv_st_w * bump * th * u) * (w_m1 - w_m)
            else:
                delta = half_dv_m * (w_m1 - w_m)
        else:
            # In, or slowing into, the smoothing, whose slope is stiff: solve for f(w1).
            slope = dv_m + (tc_m + bump) * (1.0 - th * th) * inv_eps \
                - 2.0 * inv_st_w * bump * th * u
            delta = friction_shift(friction, slope, w_m1, f_m, re_w_m if flank else rf_w_m,
                                   shift_tol)
            if delta is None:
                return False
            stiff = True
        if flank:
            th_m1 -= delta * re_th_m
            w_m1 -= delta * re_w_m
            th_l1 -= delta * re_th_l
            w_l1 -= delta * re_w_l
        else:
            th_m1 -= delta * rf_th_m
            w_m1 -= delta * rf_w_m
        if (wall and th_l1 > th_w) or (wl_min and not (
                w_l1 > wl_min if w_l > 0.0 else w_l1 < -wl_min)):
            return False  # reaches the wall, or the link slows into its Coulomb smoothing
        # Does the gear keep its mode over the whole period? If not, locate the changes
        # (not with the stiff friction: sub-steps then).
        e1 = th_m1 * inv_n - th_l1
        de1 = w_m1 * inv_n - w_l1
        if flank > 0:
            x1 = e1 - half_b
            tau_s = ks * x1 + ds * de1
            if x1 <= 0.0 or tau_s <= 0.0 or (  # leaves the flank, or dips into the gap
                    de < 0.0 < de1 and x - de * de * ts / (2.0 * (de1 - de)) <= 0.0):
                return not stiff and events(act, tau_m_nm, (th_m, w_m, th_l, w_l),
                                            tau_motor - delta, tau_link, tau_env, flank)
        elif flank:
            x1 = e1 + half_b
            tau_s = ks * x1 + ds * de1
            if x1 >= 0.0 or tau_s >= 0.0 or (
                    de > 0.0 > de1 and x - de * de * ts / (2.0 * (de1 - de)) >= 0.0):
                return not stiff and events(act, tau_m_nm, (th_m, w_m, th_l, w_l),
                                            tau_motor - delta, tau_link, tau_env, flank)
        else:
            if ((e1 > half_b and ks * (e1 - half_b) + ds * de1 > 0.0)
                    or (e1 < -half_b and ks * (e1 + half_b) + ds * de1 < 0.0)
                    or (de * de1 < 0.0 and not  # e turns within the period, at a flank?
                        -half_b <= e - de * de * ts / (2.0 * (de1 - de)) <= half_b)):
                return not stiff and events(act, tau_m_nm, (th_m, w_m, th_l, w_l),
                                            tau_motor - delta, tau_link, tau_env, 0)
            tau_s = 0.0
        return store(act, th_m1, w_m1, th_l1, w_l1, tau_m_nm, tau_s, tau_env, tau_link)

    return exact


def _never(act, tau_m_nm):
    return False


class Actuator:
    """SPEC §4: `Jm·θ̈m = τm − τs/n − τf,m − τdis`, `Jl·θ̈l = τs − τext − τf,l`.

    `τs = Ks·dz(θm/n − θl) + Ds·(θ̇m/n − θ̇l)` while the gear is engaged, 0 in the gap; it
    never pulls (a flank can only push). The motor torque is held over each period.

    Stepping (`params.stepping`):

    - ``'substeps'``: every period in `params.substeps` semi-implicit Euler sub-steps.
    - ``'adaptive'`` (default): a period with the link off the wall is solved exactly
      for the torques held over it. Those are: the motor's, the user's, gravity at the
      link's angle half a period on, the load friction at the start of the period, and
      the motor's friction at a weighted mean of its values at the two ends of the period
      (its trapezoid mean where it is nearly linear in the speed; where the speed is in,
      or crosses, the stiff Coulomb smoothing, the mean that is exact for a linear
      friction of that slope, solved for by Newton's method). In the backlash gap (or with
      the flanks separating) the inertias are free under constant torque; engaged, the
      centre of inertia accelerates uniformly and the deflection past the flank is a
      damped oscillator, whose transition matrix over Ts is precomputed. Where the gear
      engages or leaves a flank within the period, the instant is located (exactly in the
      gap, by Newton's method on the oscillator's closed form) and the period solved in
      segments. A period that starts or ends against the wall (stiff contact), changes
      mode while the motor is in its stiff Coulomb smoothing, or changes mode more than
      `MAX_EVENTS` times is sub-stepped as above, from the same start (so is every
      period if the viscous friction is too stiff to hold, s·Ts/J > `EXACT_SLOPE_TOL`,
      and one with the link slow where its own Coulomb smoothing is).

    A control period longer than `EXACT_MAX_TS` (200 µs) is stepped so in equal parts of
    at most that (five at 1 ms, for about the cost of the 10 sub-steps there).

    An exact period reports τs of the state at its end; a sub-stepped one, as before, τs
    of its last sub-step. At Ts = 100 µs the exact periods are 2nd order in Ts in all but
    the motor's stiff Coulomb smoothing, and agree with 10 sub-steps about as well as 40
    sub-steps do (test_actuator, test_simulate).

    :param params: :class:`~tsic_ros.plant.params.PlantParams`
    :param scenario: :class:`~tsic_ros.plant.params.Scenario` (may be swapped between
        periods: it is read at the start of each)
    :param ts_s: control period, s
    """

    def __init__(self, params, scenario, ts_s):
        if not ts_s > 0.0:
            raise ValueError(f'ts_s must be > 0, got {ts_s!r}')
        self.params = params
        self.ts_s = ts_s
        self.substepped = 0
        """Periods (or parts of a long one) stepped in sub-steps: not exactly."""
        self._h = ts_s / params.substeps
        self._half_b = 0.5 * params.backlash_rad
        self._rng = random.Random(params.seed)
        self._gauss = self._rng.gauss
        self._sensor = (params.sensor_noise_nm, params.sensor_resolution_nm)
        self._counts_per_rad_m = params.counts_per_rev_m / TWO_PI
        self._counts_per_rad_l = params.counts_per_rev_l / TWO_PI
        self._dir_l = params.encoder_direction_l
        self._offset_l = params.encoder_offset_l_counts
        self._modal = {}
        self.scenario = scenario
        self.reset()

    @property
    def scenario(self):
        return self._scenario

    @scenario.setter
    def scenario(self, scenario):
        self._scenario = scenario
        p, sc = self.params, scenario
        self._weight_from_s = sc.weight_time_s if sc.weight_mass_kg > 0.0 else math.inf
        mgl = sc.link_mass_kg * GRAVITY_M_S2 * sc.link_com_m if sc.gravity else 0.0
        j_weight = sc.weight_mass_kg * sc.weight_radius_m ** 2
        # (jl, j_weight, mgl) of the sub-steps without and with the weight hanging
        self._link = ((p.jl_kgm2, 0.0, mgl),
                      (p.jl_kgm2 + j_weight, j_weight,
                       mgl + sc.weight_mass_kg * GRAVITY_M_S2 * sc.weight_radius_m))
        part = min(self.ts_s, EXACT_MAX_TS)
        flat = (p.dv_m_nms_rad * part / p.jm_kgm2 <= EXACT_SLOPE_TOL
                and p.dv_l_nms_rad * part / p.jl_kgm2 <= EXACT_SLOPE_TOL)
        adaptive = p.stepping == 'adaptive' and flat
        self._parts = max(1, math.ceil(self.ts_s / EXACT_MAX_TS)) if adaptive else 1
        self._exact = (tuple(exact_stepper(p, sc, self.ts_s / self._parts, hung, self._modal)
                             for hung in (False, True))
                       if adaptive else (_never, _never))

    def state(self):
        """Everything a period changes, for :meth:`restore` (an undo of periods run ahead
        of time: the drive that steps as soon as it has its torque)."""
        return tuple(getattr(self, name) for name in STATE_FIELDS)

    def restore(self, state):
        """Back to a :meth:`state`: the next period starts from there."""
        for name, value in zip(STATE_FIELDS, state):
            setattr(self, name, value)

    def reset(self):
        """Rest at the scenario's starting angle, gear centred in its backlash."""
        theta_l0 = self.scenario.theta_l0_rad
        self.t_s = 0.0
        self.theta_m_rad = theta_l0 * self.params.n
        self.omega_m_rad_s = 0.0
        self.theta_l_rad = theta_l0
        self.omega_l_rad_s = 0.0
        self.tau_m_nm = 0.0
        self.tau_s_nm = 0.0
        self.tau_ext_nm = 0.0
        self.tau_contact_nm = 0.0

    # -- sensors -----------------------------------------------------------------------

    def motor_counts(self):
        """Motor-encoder reading, counts (quantised, floor)."""
        return floor(self.theta_m_rad * self._counts_per_rad_m)

    def load_counts(self):
        """Load-encoder reading, counts (quantised, floor; mounted as the params say)."""
        return self._dir_l * floor(self.theta_l_rad * self._counts_per_rad_l) + self._offset_l

    def sensor_torque_nm(self):
        """Reference torque-sensor reading of τs, N·m, with noise and resolution."""
        noise, resolution = self._sensor
        value = self.tau_s_nm
        if noise > 0.0:
            value += self._gauss(0.0, noise)
        return round(value / resolution) * resolution

    def ground_truth(self):
        return GroundTruth(
            t_s=self.t_s, theta_m_rad=self.theta_m_rad, omega_m_rad_s=self.omega_m_rad_s,
            theta_l_rad=self.theta_l_rad, omega_l_rad_s=self.omega_l_rad_s,
            tau_m_nm=self.tau_m_nm, tau_s_nm=self.tau_s_nm, tau_ext_nm=self.tau_ext_nm,
            tau_contact_nm=self.tau_contact_nm,
            engaged=abs(self.theta_m_rad / self.params.n - self.theta_l_rad) > self._half_b)

    # -- dynamics ----------------------------------------------------------------------

    def step(self, tau_m_nm):
        """Advance one control period with the motor torque `tau_m_nm` (N·m) held."""
        t = self.t_s
        parts = self._parts
        if parts == 1:
            if not self._exact[t >= self._weight_from_s](self, tau_m_nm):
                self._substeps(tau_m_nm, t, self._h)
                self.substepped += 1
        else:
            # A long period is stepped in parts of at most EXACT_MAX_TS, each as a period.
            part = self.ts_s / parts
            for k in range(parts):
                t_k = t + k * part
                if not self._exact[t_k >= self._weight_from_s](self, tau_m_nm):
                    self._substeps(tau_m_nm, t_k, part / self.params.substeps)
                    self.substepped += 1
        self.t_s = t + self.ts_s

    def _substeps(self, tau_m_nm, t_s, h):
        """Sub-steps of `h` s over one period (or part of one) that starts at `t_s`."""
        p = self.params
        sc = self._scenario
        n = p.n
        inv_n = 1.0 / n
        half_b = self._half_b
        ks, ds = p.ks_nm_rad, p.ds_nms_rad
        jm = p.jm_kgm2
        tc_m, dv_m, eps = p.tau_c_m_nm, p.dv_m_nms_rad, p.coulomb_smoothing_rad_s
        st_m, st_w = p.stribeck_m_nm, p.stribeck_speed_rad_s
        tc_l, dv_l = p.tau_c_l_nm, p.dv_l_nms_rad
        tau_motor = tau_m_nm - p.tau_dis_m_nm
        # Environment constants for this period: the weight hangs from its time on and
        # adds its inertia to the link; its reaction is part of the true τext.
        jl, j_weight, mgl = self._link[t_s >= self._weight_from_s]
        wall = sc.wall
        k_w, d_w, th_w = sc.wall_stiffness_nm_rad, sc.wall_damping_nms_rad, sc.wall_angle_rad
        hunt = sc.wall_model == 'hunt_crossley'
        expo = sc.wall_exponent
        user = sc.user_torque_nm

        th_m, w_m = self.theta_m_rad, self.omega_m_rad_s
        th_l, w_l = self.theta_l_rad, self.omega_l_rad_s
        tau_s = tau_c = tau_env = alpha_l = 0.0
        for _ in range(p.substeps):
            e = th_m * inv_n - th_l
            if e > half_b:
                tau_s = ks * (e - half_b) + ds * (w_m * inv_n - w_l)
                if tau_s < 0.0:
                    tau_s = 0.0
            elif e < -half_b:
                tau_s = ks * (e + half_b) + ds * (w_m * inv_n - w_l)
                if tau_s > 0.0:
                    tau_s = 0.0
            else:
                tau_s = 0.0
            th = tanh(w_m / eps)
            f_m = tc_m * th + dv_m * w_m
            if st_m > 0.0:
                f_m += st_m * th * exp(-(w_m / st_w) ** 2)
            f_l = tc_l * tanh(w_l / eps) + dv_l * w_l
            tau_env = user + (mgl * cos(th_l) if mgl else 0.0)
            tau_c = 0.0
            if wall:
                pen = th_l - th_w
                if pen > 0.0:
                    if hunt:
                        pe = pen ** expo
                        tau_c = k_w * pe + d_w * pe * w_l
                    else:
                        tau_c = k_w * pen + d_w * w_l
                    if tau_c < 0.0:
                        tau_c = 0.0
                tau_env += tau_c
            alpha_m = (tau_motor - tau_s * inv_n - f_m) / jm
            alpha_l = (tau_s - tau_env - f_l) / jl
            w_m += alpha_m * h
            th_m += w_m * h
            w_l += alpha_l * h
            th_l += w_l * h
        self.theta_m_rad, self.omega_m_rad_s = th_m, w_m
        self.theta_l_rad, self.omega_l_rad_s = th_l, w_l
        self.tau_m_nm = tau_m_nm
        self.tau_s_nm = tau_s
        self.tau_contact_nm = tau_c
        self.tau_ext_nm = tau_env + j_weight * alpha_l
