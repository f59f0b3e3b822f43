"""The bench's power stage and motor as one kernel: a non-ideal inverter, the DC link, main-flux
saturation and the motor integrated together. Plain functions that run as they are or
compiled (:mod:`fastpath`); :class:`host.power_stage.PowerStage` wraps them.

**Phase voltage windows.** Each inverter leg x = a, b, c is described, over an interval in
which its gates do not change, by a window: its pole voltage (referred to the negative rail)
is ``lo - r_on i_x`` while the phase current i_x > 0, ``hi - r_on i_x`` while i_x < 0, and any
value in [lo, hi] while i_x = 0, with ``lo = alo v + blo``, ``hi = ahi v + bhi`` (v the DC
link). The coefficients are those of the leg's state (docs/realism.md):

=========== ===================================== =====================================
leg state   i_x > 0 (lo)                          i_x < 0 (hi)
=========== ===================================== =====================================
upper on    upper IGBT: v - v_on                  upper diode: v + v_d
lower on    lower diode: -v_d                     lower IGBT: v_on
dead time   lower diode: -v_d                     upper diode: v + v_d
averaged    (d - t_d f)(v - v_on)                 (d + t_d f)(v + v_d)
            - (1 - d + t_d f) v_d                 + (1 - d - t_d f) v_on
=========== ===================================== =====================================

The last row is the per-period average (duty d, dead time t_d, carrier f): the dead-time
error -v t_d f sign(i) and the drops, the averaged inverter with non-linearities.

**Zero current.** A phase whose current reaches zero in a leg whose window is open (lo < hi:
a dead time, device drops, or their average) is *clamped*: its current stays exactly zero
and its voltage is whatever the machine imposes, as long as that voltage lies in the window
(the diodes block); when the machine needs more, the current leaves zero on the side the
window edge gives. This is the complementarity (Filippov) solution of the discontinuous
circuit; it is what a real inverter does near the current's zero crossing, where the dead
time decides the voltage. With one phase clamped, its voltage u_x = (3 v*_x + u_y + u_z)/2
holds di_x/dt = 0, v*_x = -Re(conj(a_x) r0)/f1 with r0 = di_s/dt at u_s = 0; with all three
at zero, the common mode c solves sum_x (clamp(v*_x + c) - v*_x - c) = 0 (Kirchhoff).

**Integration.** The state (i_s, psi_R, w_m, theta_m, v) and the energy accumulators are
integrated by classical RK4 over each interval between switching instants (the voltage
windows are constant there, the right-hand side smooth); a current zero crossing or a speed
zero crossing (Coulomb brake) ends a step early at the crossing (secant-located), where the
clamp or the stick test takes over. On intervals of a few to 50 us the RK4 error is below
1e-12 relative (tests/test_power_stage.py checks 1e-9 against a reference 64 times finer).

Motor equations: host/motor.py (M1)-(M4), with a22 = R_R/L_M(|psi_R|) under saturation:
L_M(psi) = L_M0/(1 + beta |psi|^S), normalised so that L_M(psi_rated) is the motor set's L_M.

Inside the kernels: ``prm`` = (a11, a21, a22, f1, p, 1.5 p/J, F/J, 1/J), a
:class:`host.motor_kernel.MotorCoefficients` as a tuple; ``sat`` = (beta, L_M(psi_rated)/L_M0,
S) (beta = 0: linear), :class:`host.power_stage.SaturationCoefficients`; ``dcl`` = (C, R_src,
u_src) (C = 0: stiff DC link); ``acc`` = (E_dc, E_inv, E_cus, E_cur, E_mech, U_int): energies
from the DC link, lost in the inverter, in the stator and rotor copper, converted to
mechanical (J), and the integral of u_s (V s); ``win`` = (alo, blo, ahi, bhi) of legs a, b, c.
These stay plain tuples: the pure-Python path unpacks them in every right-hand side, where a
NamedTuple's unpacking costs CPython about three times a tuple's.

Between the kernel and :class:`~host.power_stage.PowerStage`: two float64 arrays (cheap to
pass to numba), ``st`` (the stage's state) and ``par`` (its parameters), whose slots are
named by the ``ST_*`` and ``PAR_*`` constants below (compile-time constants for numba).
"""

from __future__ import annotations

from fastpath import jitable

_SQ3_2 = 0.8660254037844386
_INV_SQ3 = 0.5773502691896258
LOW, DEAD, UP = 0, 1, 2
_MAX_EVENTS = 24

# ``st``, the power stage's own state (the motor's, i_s, psi_R, w_m, theta_m, is passed and returned)
ST_V = 0                        # DC-link voltage v (V)
ST_E_DC, ST_E_INV, ST_E_CUS, ST_E_CUR, ST_E_MECH = 1, 2, 3, 4, 5     # the energies of ``acc`` (J)
ST_U_RE, ST_U_IM = 6, 7         # the integral of u_s (V s)
ST_STK = 8                      # the clamped-phase mask (bit x: phase x at zero current)
STATE_SIZE = 9
# ``par``, its parameters
PAR_A11, PAR_A21, PAR_A22, PAR_F1, PAR_P, PAR_CTJ, PAR_KF, PAR_INVJ = 0, 1, 2, 3, 4, 5, 6, 7  # MotorCoefficients
PAR_CT = 8                      # 1.5 p
PAR_BETA, PAR_INV_RATIO, PAR_S = 9, 10, 11     # SaturationCoefficients
PAR_C, PAR_R_SRC, PAR_U_SRC = 12, 13, 14       # DC link: capacitance, source resistance and voltage
PAR_T_D, PAR_V_ON, PAR_V_D, PAR_R_ON, PAR_T_MIN = 15, 16, 17, 18, 19
"""The inverter: dead time, IGBT and diode thresholds, slope resistance, minimum pulse; averaged:
t_d f_pwm and t_min f_pwm (fractions of the carrier period), switching: t_d and t_min (s)."""
PAR_N = 20                      # RK4 intervals per sample (averaged: n_sub) or carrier periods (switching)
PAR_PERIOD = 21                 # the sample period (averaged) or the carrier period (switching)
PAR_SIZE = 22


@jitable
def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else (hi if x > hi else x)


@jitable
def _common_mode(va: float, vb: float, vc: float, la: float, ha: float, lb: float, hb: float,
                 lc: float, hc: float) -> float:
    """c with sum_x (clamp(v_x + c, lo_x, hi_x) - v_x - c) = 0 (all three phases at zero)."""
    c_lo = max(la - va, max(lb - vb, lc - vc))
    c_hi = min(ha - va, min(hb - vb, hc - vc))
    if c_lo <= c_hi:
        return 0.5 * (c_lo + c_hi)          # every phase inside its window: stays at zero
    a = min(la - va, min(lb - vb, lc - vc))
    b = max(ha - va, max(hb - vb, hc - vc))
    for _ in range(60):                     # g(c) is non-increasing: bisection
        c = 0.5 * (a + b)
        g = (_clamp(va + c, la, ha) - va - c) + (_clamp(vb + c, lb, hb) - vb - c) + (
            _clamp(vc + c, lc, hc) - vc - c)
        if g > 0.0:
            a = c
        else:
            b = c
    return 0.5 * (a + b)


@jitable
def _rhs(i_s: complex, ps: complex, w: float, v: float, win: tuple, r_on: float, stk: int,
         load: float, mech: float, prm: tuple, sat: tuple, dcl: tuple) -> tuple:
    """Derivatives of (i_s, psi_R, w_m, theta_m, v) and of the accumulators."""
    a11, a21, a22, f1, p, cTJ, kF, invJ = prm
    beta, inv_ratio, S = sat
    if beta > 0.0:
        a22 = a22 * inv_ratio * (1.0 + beta * (ps.real * ps.real + ps.imag * ps.imag) ** (0.5 * S))
    bp = complex(a22, -p * w) * ps
    r0 = f1 * bp - a11 * i_s                # di_s/dt at u_s = 0
    x, y = i_s.real, i_s.imag
    ia = x
    ib = -0.5 * x + _SQ3_2 * y
    ic = -0.5 * x - _SQ3_2 * y
    alo_a, blo_a, ahi_a, bhi_a, alo_b, blo_b, ahi_b, bhi_b, alo_c, blo_c, ahi_c, bhi_c = win
    la, ha = alo_a * v + blo_a, ahi_a * v + bhi_a
    lb, hb = alo_b * v + blo_b, ahi_b * v + bhi_b
    lc, hc = alo_c * v + blo_c, ahi_c * v + bhi_c
    # pole voltages of the conducting phases
    ua = (la if ia > 0.0 else ha) - r_on * ia
    ub = (lb if ib > 0.0 else hb) - r_on * ib
    uc = (lc if ic > 0.0 else hc) - r_on * ic
    if stk != 0:
        n = (stk & 1) + ((stk >> 1) & 1) + ((stk >> 2) & 1)
        va = -r0.real / f1
        vb = -(-0.5 * r0.real + _SQ3_2 * r0.imag) / f1
        vc = -(-0.5 * r0.real - _SQ3_2 * r0.imag) / f1
        if n >= 2:
            c = _common_mode(va, vb, vc, la, ha, lb, hb, lc, hc)
            ua = _clamp(va + c, la, ha)
            ub = _clamp(vb + c, lb, hb)
            uc = _clamp(vc + c, lc, hc)
        elif stk == 1:
            ua = _clamp(0.5 * (3.0 * va + ub + uc), la, ha)
        elif stk == 2:
            ub = _clamp(0.5 * (3.0 * vb + ua + uc), lb, hb)
        else:
            uc = _clamp(0.5 * (3.0 * vc + ua + ub), lc, hc)
    u = complex((2.0 * ua - ub - uc) / 3.0, (ub - uc) * _INV_SQ3)
    di = r0 + f1 * u
    dpsi = a21 * i_s - bp
    te_j = ps.real * y - ps.imag * x        # T_e / (1.5 p)
    dw = (cTJ * te_j - kF * w - load * invJ) * mech
    # DC-link current: the phase currents that flow through the upper rail
    i_dc = (alo_a if ia > 0.0 else ahi_a) * ia + (alo_b if ib > 0.0 else ahi_b) * ib + (
        alo_c if ic > 0.0 else ahi_c) * ic
    C, R_src, u_src = dcl
    dv = ((u_src - v) / R_src - i_dc) / C if C > 0.0 else 0.0
    P_dc = v * i_dc
    P_mot = ua * ia + ub * ib + uc * ic     # = 1.5 Re(u_s conj(i_s))
    R_s = a11 / f1 - a21
    i_r = ps * (a22 / a21) - i_s            # rotor current of the inverse-Gamma model
    P_cus = 1.5 * R_s * (x * x + y * y)
    P_cur = 1.5 * a21 * (i_r.real * i_r.real + i_r.imag * i_r.imag)
    P_mech = 1.5 * p * te_j * w             # T_e w_m
    return di, dpsi, dw, w * mech, dv, P_dc, P_dc - P_mot, P_cus, P_cur, P_mech, u


@jitable
def _rk4(h: float, i0: complex, ps0: complex, w0: float, th0: float, v0: float, acc: tuple,
         win: tuple, r_on: float, stk: int, load: float, mech: float, prm: tuple, sat: tuple,
         dcl: tuple) -> tuple:
    """One RK4 step of length h; returns (i_s, psi_R, w_m, theta_m, v, acc)."""
    hh = 0.5 * h
    d1 = _rhs(i0, ps0, w0, v0, win, r_on, stk, load, mech, prm, sat, dcl)
    d2 = _rhs(i0 + hh * d1[0], ps0 + hh * d1[1], w0 + hh * d1[2], v0 + hh * d1[4], win, r_on, stk,
              load, mech, prm, sat, dcl)
    d3 = _rhs(i0 + hh * d2[0], ps0 + hh * d2[1], w0 + hh * d2[2], v0 + hh * d2[4], win, r_on, stk,
              load, mech, prm, sat, dcl)
    d4 = _rhs(i0 + h * d3[0], ps0 + h * d3[1], w0 + h * d3[2], v0 + h * d3[4], win, r_on, stk,
              load, mech, prm, sat, dcl)
    h6 = h / 6.0
    E_dc, E_inv, E_cus, E_cur, E_mech, U = acc
    return (i0 + h6 * (d1[0] + 2.0 * (d2[0] + d3[0]) + d4[0]),
            ps0 + h6 * (d1[1] + 2.0 * (d2[1] + d3[1]) + d4[1]),
            w0 + h6 * (d1[2] + 2.0 * (d2[2] + d3[2]) + d4[2]),
            th0 + h6 * (d1[3] + 2.0 * (d2[3] + d3[3]) + d4[3]),
            v0 + h6 * (d1[4] + 2.0 * (d2[4] + d3[4]) + d4[4]),
            (E_dc + h6 * (d1[5] + 2.0 * (d2[5] + d3[5]) + d4[5]),
             E_inv + h6 * (d1[6] + 2.0 * (d2[6] + d3[6]) + d4[6]),
             E_cus + h6 * (d1[7] + 2.0 * (d2[7] + d3[7]) + d4[7]),
             E_cur + h6 * (d1[8] + 2.0 * (d2[8] + d3[8]) + d4[8]),
             E_mech + h6 * (d1[9] + 2.0 * (d2[9] + d3[9]) + d4[9]),
             U + h6 * (d1[10] + 2.0 * (d2[10] + d3[10]) + d4[10])))


@jitable
def _phase(i_s: complex, x: int) -> float:
    """Phase current x (0, 1, 2) of the space vector (amplitude-invariant Clarke)."""
    if x == 0:
        return i_s.real
    if x == 1:
        return -0.5 * i_s.real + _SQ3_2 * i_s.imag
    return -0.5 * i_s.real - _SQ3_2 * i_s.imag


@jitable
def _zero_phase(i_s: complex, x: int) -> complex:
    """i_s with phase x's current made exactly zero (i_s - i_x a_x)."""
    ix = _phase(i_s, x)
    if x == 0:
        return complex(i_s.real - ix, i_s.imag)
    if x == 1:
        return complex(i_s.real + 0.5 * ix, i_s.imag - _SQ3_2 * ix)
    return complex(i_s.real + 0.5 * ix, i_s.imag + _SQ3_2 * ix)


@jitable
def _open(win: tuple, x: int, v: float) -> bool:
    """Is leg x's window open (lo < hi), so that its current can clamp at zero?"""
    k = 4 * x
    return (win[k + 2] - win[k]) * v + (win[k + 3] - win[k + 1]) > 1e-12


@jitable
def _recheck_clamped(i_s: complex, ps: complex, w: float, v: float, win: tuple, r_on: float,
                     stk: int, load: float, mech: float, prm: tuple, sat: tuple, dcl: tuple) -> tuple:
    """After a step: a clamped phase whose voltage reached its window's edge (the machine pulls
    its current out of zero) conducts again; one that stays clamped is projected back to
    exactly zero current. Returns (i_s, stk)."""
    if stk == 0:
        return i_s, stk
    di = _rhs(i_s, ps, w, v, win, r_on, stk, load, mech, prm, sat, dcl)[0]
    f1 = prm[3]                             # MotorCoefficients.f1
    thr = 1e-9 * f1 * (abs(v) + 1.0)        # f1 times a volt scale: rounding is far below
    out = stk
    for x in range(3):
        if (stk >> x) & 1 and abs(_phase(di, x)) > thr:
            out &= ~(1 << x)
    n = (out & 1) + ((out >> 1) & 1) + ((out >> 2) & 1)
    if n >= 2:
        return 0j, 7
    for x in range(3):
        if (out >> x) & 1:
            i_s = _zero_phase(i_s, x)
    return i_s, out


@jitable
def _mech_mode(i_s: complex, ps: complex, w: float, T_L: float, T_c: float, cT: float) -> tuple:
    """(load torque incl. the signed Coulomb term, mechanics on 1/0, sign) for a step from w."""
    if T_c <= 0.0:
        return T_L, 1.0, 0.0
    if w > 0.0:
        return T_L + T_c, 1.0, 1.0
    if w < 0.0:
        return T_L - T_c, 1.0, -1.0
    net = cT * (ps.real * i_s.imag - ps.imag * i_s.real) - T_L
    if net > T_c:
        return T_L + T_c, 1.0, 1.0
    if net < -T_c:
        return T_L - T_c, 1.0, -1.0
    return T_L, 0.0, 0.0                    # stuck: mechanics frozen at w = 0


@jitable
def _current_crossing(i0: complex, i1: complex, stk: int, win: tuple, v: float) -> tuple:
    """The earliest phase-current zero crossing over a step from i0 to i1, in a phase that
    conducts (not clamped) in an open window: (its fraction of the step, the phase), or
    (2.0, -1) if there is none."""
    frac = 2.0
    which = -1
    for x in range(3):
        if (stk >> x) & 1:
            continue
        i0x = _phase(i0, x)
        i1x = _phase(i1, x)
        if i0x != 0.0 and (i0x > 0.0) != (i1x > 0.0) and _open(win, x, v):
            f = i0x / (i0x - i1x)
            if f < frac:
                frac, which = f, x
    return frac, which


@jitable
def _locate(f: float, which: int, rest: float, i_s: complex, ps: complex, w: float, th: float, v: float,
            acc: tuple, win: tuple, r_on: float, stk: int, load: float, mech: float, prm: tuple, sat: tuple,
            dcl: tuple) -> float:
    """The fraction of the step of length ``rest`` at which the event ``which`` (a phase
    current, or 3: the speed) crosses zero, from the first guess ``f``: three secant steps on
    the fraction, bracketed (bisection where the secant leaves the bracket)."""
    lo, hi = 0.0, 1.0
    for _k in range(3):
        i2, _p2, w2, _t2, _v2, _a2 = _rk4(f * rest, i_s, ps, w, th, v, acc, win, r_on, stk, load, mech,
                                          prm, sat, dcl)
        g0 = w if which == 3 else _phase(i_s, which)
        g = w2 if which == 3 else _phase(i2, which)
        if (g > 0.0) == (g0 > 0.0):
            lo = f
        else:
            hi = f
        fn = f * g0 / (g0 - g) if g0 != g else f
        if not lo < fn < hi:
            fn = 0.5 * (lo + hi)
        f = fn
    return f


@jitable
def interval(h: float, i_s: complex, ps: complex, w: float, th: float, v: float, acc: tuple,
             stk: int, win: tuple, r_on: float, T_L: float, T_c: float, prm: tuple, cT: float,
             sat: tuple, dcl: tuple) -> tuple:
    """Integrate over h with the windows ``win`` held: RK4, ended early at a phase-current zero
    crossing (the phase clamps) or a speed zero crossing (the shaft stops, stick test), then on
    from there; after ``_MAX_EVENTS`` events the rest of h is one step. The whole of h is always
    integrated. Returns (i_s, psi_R, w_m, theta_m, v, acc, stk)."""
    t = 0.0
    for n_ev in range(_MAX_EVENTS + 1):
        rest = h - t
        if rest <= 1e-15 * h:
            break
        load, mech, s = _mech_mode(i_s, ps, w, T_L, T_c, cT)
        i1, p1, w1, t1, v1, a1 = _rk4(rest, i_s, ps, w, th, v, acc, win, r_on, stk, load, mech, prm,
                                      sat, dcl)
        # earliest event in (0, 1] as a fraction of the step
        frac, which = _current_crossing(i_s, i1, stk, win, v)
        if mech > 0.0 and s != 0.0 and w1 * s <= 0.0:
            if w == 0.0:        # broke away from rest but fell back below T_c: stuck
                w1, t1 = 0.0, th
            else:
                f = w / (w - w1)
                if f < frac:
                    frac, which = f, 3
        if which < 0 or n_ev == _MAX_EVENTS:      # no event (or too many: the rest in one step)
            i_s, ps, w, th, v, acc = i1, p1, w1, t1, v1, a1
            i_s, stk = _recheck_clamped(i_s, ps, w, v, win, r_on, stk, load, mech, prm, sat, dcl)
            break
        # locate the crossing, integrate to it
        f = _locate(frac, which, rest, i_s, ps, w, th, v, acc, win, r_on, stk, load, mech, prm, sat, dcl)
        i2, p2, w2, t2, v2, a2 = _rk4(f * rest, i_s, ps, w, th, v, acc, win, r_on, stk, load, mech,
                                      prm, sat, dcl)
        i_s, ps, w, th, v, acc = i2, p2, w2, t2, v2, a2
        t += f * rest
        if which == 3:
            w = 0.0                         # the shaft stops exactly; the stick test follows
        else:
            i_s = _zero_phase(i_s, which)
            stk |= 1 << which
            if (stk & 1) + ((stk >> 1) & 1) + ((stk >> 2) & 1) >= 2:     # two at zero: all three are
                i_s = 0j
                stk = 7
    return i_s, ps, w, th, v, acc, stk


@jitable
def averaged_window(d: float, tdf: float, v_on: float, v_d: float) -> tuple:
    """(alo, blo, ahi, bhi) of a leg over one period with duty d (averaged, see the table)."""
    if d <= 0.0:
        return 0.0, -v_d, 0.0, v_on
    if d >= 1.0:
        return 1.0, -v_on, 1.0, v_d
    dl = d - tdf
    dh = d + tdf
    dl = 0.0 if dl < 0.0 else (1.0 if dl > 1.0 else dl)
    dh = 0.0 if dh < 0.0 else (1.0 if dh > 1.0 else dh)
    return dl, -dl * v_on - (1.0 - dl) * v_d, dh, dh * v_d + (1.0 - dh) * v_on


@jitable
def min_pulse(d: float, t_min_f: float) -> float:
    """A duty whose on or off time is shorter than the minimum pulse (t_min f) is dropped."""
    if d < t_min_f or d <= 0.0:
        return 0.0
    if 1.0 - d < t_min_f or d >= 1.0:
        return 1.0
    return d


@jitable
def _load(st, par) -> tuple:
    """The power stage's state and the parameter array as the kernel's scalars and tuples."""
    acc = (st[ST_E_DC], st[ST_E_INV], st[ST_E_CUS], st[ST_E_CUR], st[ST_E_MECH], complex(st[ST_U_RE], st[ST_U_IM]))
    prm = (par[PAR_A11], par[PAR_A21], par[PAR_A22], par[PAR_F1], par[PAR_P], par[PAR_CTJ], par[PAR_KF],
           par[PAR_INVJ])
    sat = (par[PAR_BETA], par[PAR_INV_RATIO], par[PAR_S])
    dcl = (par[PAR_C], par[PAR_R_SRC], par[PAR_U_SRC])
    return st[ST_V], acc, int(st[ST_STK]), prm, par[PAR_CT], sat, dcl


@jitable
def _store(st, v: float, acc: tuple, stk: int) -> complex:
    """Write the power stage's state back; return the mean u_s over what was integrated."""
    E_dc, E_inv, E_cus, E_cur, E_mech, U = acc
    U0 = complex(st[ST_U_RE], st[ST_U_IM])
    st[ST_V] = v
    st[ST_E_DC] = E_dc
    st[ST_E_INV] = E_inv
    st[ST_E_CUS] = E_cus
    st[ST_E_CUR] = E_cur
    st[ST_E_MECH] = E_mech
    st[ST_U_RE] = U.real
    st[ST_U_IM] = U.imag
    st[ST_STK] = stk
    return U - U0


def averaged_step(st, par, i_s: complex, ps: complex, w: float, th: float, d_a: float, d_b: float,
                  d_c: float, enable: int, T_L: float, T_c: float, t_end: float) -> tuple:
    """One sample (``t_end`` = T_s, in ``par[PAR_N]`` RK4 intervals) or the first ``t_end`` of
    it (one interval) with the averaged non-linear inverter; ``st`` is updated in place. Returns
    (i_s, psi_R, w_m, theta_m, the integral of u_s over the interval).

    The inverter's slots hold (t_d f_pwm, v_on, v_d, r_on, t_min f_pwm). Gates off (``enable`` =
    0): every leg in its dead-time window for the whole period (the diodes conduct or block)."""
    v, acc, stk, prm, cT, sat, dcl = _load(st, par)
    tdf, v_on, v_d, r_on, tmf = par[PAR_T_D], par[PAR_V_ON], par[PAR_V_D], par[PAR_R_ON], par[PAR_T_MIN]
    if enable:
        wa = averaged_window(min_pulse(d_a, tmf), tdf, v_on, v_d)
        wb = averaged_window(min_pulse(d_b, tmf), tdf, v_on, v_d)
        wc = averaged_window(min_pulse(d_c, tmf), tdf, v_on, v_d)
        win = (wa[0], wa[1], wa[2], wa[3], wb[0], wb[1], wb[2], wb[3], wc[0], wc[1], wc[2], wc[3])
    else:
        win = (0.0, -v_d, 1.0, v_d, 0.0, -v_d, 1.0, v_d, 0.0, -v_d, 1.0, v_d)
    n = int(par[PAR_N]) if t_end >= par[PAR_PERIOD] * (1.0 - 1e-9) else 1   # a whole sample: n_sub intervals
    h = t_end / n
    for _ in range(n):
        i_s, ps, w, th, v, acc, stk = interval(h, i_s, ps, w, th, v, acc, stk, win, r_on, T_L, T_c,
                                               prm, cT, sat, dcl)
    return i_s, ps, w, th, _store(st, v, acc, stk)


@jitable
def _leg_window(mode: int, v_on: float, v_d: float) -> tuple:
    if mode == UP:
        return 1.0, -v_on, 1.0, v_d
    if mode == LOW:
        return 0.0, -v_d, 0.0, v_on
    return 0.0, -v_d, 1.0, v_d


@jitable
def _leg_mode(t: float, d: float, t1: float, t2: float, t3: float, t4: float, enable: int) -> int:
    if not enable:
        return DEAD
    if d <= 0.0:
        return LOW
    if d >= 1.0:
        return UP
    if t < t1 or t >= t4:
        return LOW
    if t2 <= t < t3:
        return UP
    return DEAD


@jitable
def _edges(d: float, T_c: float, t_d: float) -> tuple:
    """(t1, t2, t3, t4) of a centre-aligned leg within its carrier period: lower gate off, upper
    on (after the dead time), upper off, lower on (after the dead time)."""
    t1 = 0.5 * T_c * (1.0 - d)
    t3 = 0.5 * T_c * (1.0 + d)
    t2 = t1 + t_d
    t2 = t3 if t2 > t3 else t2
    t4 = t3 + t_d
    t4 = T_c if t4 > T_c else t4
    return t1, t2, t3, t4


def switching_step(st, par, i_s: complex, ps: complex, w: float, th: float, d_a: float, d_b: float,
                   d_c: float, enable: int, T_L: float, T_c: float, t_end: float) -> tuple:
    """The switching inverter from the start of a sample (carrier valley) to ``t_end``: the
    centre-aligned carrier of period ``par[PAR_PERIOD]`` (``par[PAR_N]`` of them per sample), each leg's
    gate pattern from its duty with the dead time on every turn-on edge, the machine
    integrated over each interval between switching instants; ``st`` is updated in place.
    Returns (i_s, psi_R, w_m, theta_m, the integral of u_s over the interval).
    The inverter's slots hold (t_d, v_on, v_d, r_on, t_min)."""
    v, acc, stk, prm, cT, sat, dcl = _load(st, par)
    t_d, v_on, v_d, r_on, t_min = par[PAR_T_D], par[PAR_V_ON], par[PAR_V_D], par[PAR_R_ON], par[PAR_T_MIN]
    n_pwm = int(par[PAR_N])
    T_c_pwm = par[PAR_PERIOD]
    tmf = t_min / T_c_pwm
    d_a = min_pulse(d_a, tmf)
    d_b = min_pulse(d_b, tmf)
    d_c = min_pulse(d_c, tmf)
    a1, a2, a3, a4 = _edges(d_a, T_c_pwm, t_d)
    b1, b2, b3, b4 = _edges(d_b, T_c_pwm, t_d)
    c1, c2, c3, c4 = _edges(d_c, T_c_pwm, t_d)
    t0 = 0.0
    for _ in range(n_pwm):
        if t0 >= t_end:
            break
        t = 0.0
        while t < T_c_pwm and t0 + t < t_end:
            # next switching instant after t (12 candidates)
            nxt = T_c_pwm
            for e in (a1, a2, a3, a4, b1, b2, b3, b4, c1, c2, c3, c4):
                if t < e < nxt:
                    nxt = e
            if t0 + nxt > t_end:
                nxt = t_end - t0
            ma = _leg_mode(t, d_a, a1, a2, a3, a4, enable)
            mb = _leg_mode(t, d_b, b1, b2, b3, b4, enable)
            mc = _leg_mode(t, d_c, c1, c2, c3, c4, enable)
            wa = _leg_window(ma, v_on, v_d)
            wb = _leg_window(mb, v_on, v_d)
            wc = _leg_window(mc, v_on, v_d)
            win = (wa[0], wa[1], wa[2], wa[3], wb[0], wb[1], wb[2], wb[3], wc[0], wc[1], wc[2], wc[3])
            h = nxt - t
            if h > 0.0:
                i_s, ps, w, th, v, acc, stk = interval(h, i_s, ps, w, th, v, acc, stk, win, r_on, T_L,
                                                       T_c, prm, cT, sat, dcl)
            t = nxt
        t0 += T_c_pwm
    return i_s, ps, w, th, _store(st, v, acc, stk)
