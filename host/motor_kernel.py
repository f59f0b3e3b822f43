"""The motor's integration step as a kernel: a plain function that runs as it is or compiled
(:mod:`fastpath`, the ``fast`` extra), the arithmetic of :class:`host.motor.InductionMotor`.

Classical RK4 of (M1), (M2), (M4) of host/motor.py over ``n_sub`` substeps with u_s held, and the Karnopp
stick-slip handling of the Coulomb torque T_c (the speed crossing zero within a substep is
found by linear interpolation, the shaft stops exactly, then the stick test). ``prm`` is a
:class:`MotorCoefficients`, passed as a plain tuple (see its docstring).
"""

from __future__ import annotations

from typing import NamedTuple

from fastpath import jitable
from host.motor_params import MotorParams
from induction_motor.coefficients import torque_constant


class MotorCoefficients(NamedTuple):
    """The motor's coefficients as the kernels take them: (M1), (M2) and (M4) of host/motor.py.

    The kernels get ``tuple(coefficients)``, a plain tuple, and unpack it with these names in
    this order (``tests/test_kernels.py`` checks it): numba's dispatcher types a NamedTuple
    argument about 2.5 us slower per call than a plain tuple (measured on numba 0.68), once
    per sample."""

    a11: float      # (R_s + R_R)/L_sigma, (M1)
    a21: float      # R_R
    a22: float      # R_R/L_M
    f1: float       # 1/L_sigma
    p: float        # pole pairs
    cTJ: float      # 1.5 p/J: T_e/J = cTJ Im(conj(psi_R) i_s)
    kF: float       # F/J
    invJ: float     # 1/J

    @classmethod
    def from_params(cls, params: MotorParams) -> MotorCoefficients:
        return cls(params.a11, params.a21, params.a22, params.f1, float(params.p),
                   torque_constant(params.p) / params.J, params.F / params.J, 1.0 / params.J)


@jitable
def rk4(h: float, u: complex, load: float, mech: float, i0: complex, ps0: complex, w0: float,
        th0: float, prm: tuple) -> tuple:
    """One RK4 step of length h with a constant load torque ``load`` (T_L plus the signed
    Coulomb term); ``mech`` = 0 freezes w_m and theta_m. Returns (i_s, psi_R, w_m, theta_m)."""
    a11, a21, a22, f1, p, cTJ, kF, invJ = prm
    cTJ = cTJ * mech
    kF = kF * mech
    cL = load * invJ * mech
    fu = f1 * u
    hh = 0.5 * h
    # k1
    bp = complex(a22, -p * w0) * ps0
    di1 = fu - a11 * i0 + f1 * bp
    dp1 = a21 * i0 - bp
    dw1 = cTJ * (ps0.real * i0.imag - ps0.imag * i0.real) - kF * w0 - cL
    # k2
    i = i0 + hh * di1
    ps = ps0 + hh * dp1
    w2 = w0 + hh * dw1
    bp = complex(a22, -p * w2) * ps
    di2 = fu - a11 * i + f1 * bp
    dp2 = a21 * i - bp
    dw2 = cTJ * (ps.real * i.imag - ps.imag * i.real) - kF * w2 - cL
    # k3
    i = i0 + hh * di2
    ps = ps0 + hh * dp2
    w3 = w0 + hh * dw2
    bp = complex(a22, -p * w3) * ps
    di3 = fu - a11 * i + f1 * bp
    dp3 = a21 * i - bp
    dw3 = cTJ * (ps.real * i.imag - ps.imag * i.real) - kF * w3 - cL
    # k4
    i = i0 + h * di3
    ps = ps0 + h * dp3
    w4 = w0 + h * dw3
    bp = complex(a22, -p * w4) * ps
    di4 = fu - a11 * i + f1 * bp
    dp4 = a21 * i - bp
    dw4 = cTJ * (ps.real * i.imag - ps.imag * i.real) - kF * w4 - cL
    h6 = h / 6.0
    return (i0 + h6 * (di1 + 2.0 * (di2 + di3) + di4),
            ps0 + h6 * (dp1 + 2.0 * (dp2 + dp3) + dp4),
            w0 + h6 * (dw1 + 2.0 * (dw2 + dw3) + dw4),
            th0 + h6 * (w0 + 2.0 * (w2 + w3) + w4) * mech)


@jitable
def from_rest(h: float, u: complex, T_L: float, T_c: float, i: complex, ps: complex, th: float,
              prm: tuple, cT: float) -> tuple:
    """A substep starting at w_m = 0: stick, or break away towards T_e - T_L."""
    net = cT * (ps.real * i.imag - ps.imag * i.real) - T_L
    if net > T_c:
        s = 1.0
    elif net < -T_c:
        s = -1.0
    else:
        return rk4(h, u, 0.0, 0.0, i, ps, 0.0, th, prm)      # stuck: mechanics frozen, w = 0
    i2, ps2, w2, th2 = rk4(h, u, T_L + s * T_c, 1.0, i, ps, 0.0, th, prm)
    if w2 * s <= 0.0:                                         # fell back below T_c: stuck
        return i2, ps2, 0.0, th
    return i2, ps2, w2, th2


def motor_step(i_s: complex, psi_R: complex, w_m: float, theta_m: float, u: complex, T_L: float,
               T_c: float, prm: tuple, cT: float, n_sub: int, h: float) -> tuple:
    """``n_sub`` substeps of length h with u_s held: (i_s, psi_R, w_m, theta_m) after T_s."""
    for _ in range(n_sub):
        if T_c <= 0.0:
            i_s, psi_R, w_m, theta_m = rk4(h, u, T_L, 1.0, i_s, psi_R, w_m, theta_m, prm)
            continue
        w0 = w_m
        if w0 == 0.0:
            i_s, psi_R, w_m, theta_m = from_rest(h, u, T_L, T_c, i_s, psi_R, theta_m, prm, cT)
            continue
        s = 1.0 if w0 > 0.0 else -1.0
        i0, ps0, th0 = i_s, psi_R, theta_m
        i_s, psi_R, w_m, theta_m = rk4(h, u, T_L + s * T_c, 1.0, i0, ps0, w0, th0, prm)
        if w_m * s > 0.0:
            continue
        # The speed reaches 0 within the substep: redo up to the (linearly interpolated)
        # stop time, stop exactly, then apply the stick test for the rest of it.
        t_stop = h * w0 / (w0 - w_m)
        i_s, psi_R, w_m, theta_m = rk4(t_stop, u, T_L + s * T_c, 1.0, i0, ps0, w0, th0, prm)
        w_m = 0.0
        rest = h - t_stop
        if rest > 0.0:
            i_s, psi_R, w_m, theta_m = from_rest(rest, u, T_L, T_c, i_s, psi_R, theta_m, prm, cT)
    return i_s, psi_R, w_m, theta_m
