"""The per-sample arithmetic of the ECKF, the HGO, the adaptive observer and the EKF5 as kernels:
plain functions that run as they are or compiled (:mod:`fastpath`, the ``fast`` extra).

Each kernel's parameters are a record (:class:`EckfParams`, :class:`HgoParams`,
:class:`AdaptiveParams`) built by its ``from_model``; the estimator passes ``tuple(record)``,
a plain tuple, which the kernel unpacks with the record's field names in their order
(``tests/test_kernels.py`` checks it): numba's dispatcher types a NamedTuple argument about
3 us slower per call than a plain tuple (numba 0.68), and boxes a NamedTuple return value
about 4 us slower, so the results are plain tuples too, unpacked by name by the estimators.

``tests/test_kernels.py`` checks the kernels against the estimators' reference forms and the
compiled versions against the Python ones.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

from fastpath import kernel_for
from firmware_model.machine_model import MotorModel
from induction_motor.coefficients import t_model_coefficients

__all__ = ["AdaptiveParams", "EckfParams", "HgoParams", "adaptive_step", "eckf_step", "ekf5_step", "hgo_step",
           "kernel_for"]


class EckfParams(NamedTuple):
    """The ECKF's parameters: R, the Euler model (21)-(23), Q, and the speed projection."""

    R: float            # measurement noise covariance
    a11t: float         # a~11 = 1 - a11 T_s
    f1t: float          # f~1 = f1 T_s
    a22: float
    a21t: float         # a~21 = a21 T_s
    T_s: float
    Q1: float           # process noise covariance: current, flux, speed
    Q2: float
    Q3: float
    p: float            # pole pairs (w_m = x3/p)
    project: float      # 1.0: x3 projected on the real axis after each measurement update

    @classmethod
    def from_model(cls, model: MotorModel, T_s: float, Q: Sequence[float], R: float,
                   speed_projection: bool) -> EckfParams:
        return cls(R, *model.euler(T_s), *Q, float(model.p), 1.0 if speed_projection else 0.0)


class HgoParams(NamedTuple):
    """The HGO's parameters: model (1) of Wang et al. 2016 with friction, the gains (15), the
    regularisation and the Euler sub-step."""

    alpha: float        # R_r/L_r
    beta: float         # L_m/(sigma L_r)
    gamma: float        # R_s/sigma + alpha beta L_m
    p: float
    mu: float           # 3 p L_m/(2 J L_r)
    kF: float           # F/J
    L_m: float
    inv_sigma: float    # 1/sigma
    rho: float          # Tikhonov regularisation
    g1_1: float         # G1 = (3 theta, 3 theta^2, theta^3)
    g1_2: float
    g1_3: float
    g2_1: float         # G2 = (2 theta, theta^2)
    g2_2: float
    h: float            # the Euler sub-step T_s/n_sub

    @classmethod
    def from_model(cls, model: MotorModel, T_s: float, theta: float, rho: float, n_sub: int) -> HgoParams:
        """From the inverse-Gamma model with L_r = L_s (:func:`~induction_motor.coefficients.t_model_coefficients`)."""
        t = t_model_coefficients(model.R_s, model.L_sigma, model.L_M, model.R_R, model.p, model.J)
        return cls(t.alpha, t.beta, t.gamma, float(model.p), t.mu, model.F / model.J, t.L_m, 1.0 / t.sigma, rho,
                   *hgo_gains(theta), T_s / n_sub)


def hgo_gains(theta: float) -> tuple[float, float, float, float, float]:
    """The HGO's gains (15): G1 = (3 theta, 3 theta^2, theta^3), G2 = (2 theta, theta^2)."""
    return (3 * theta, 3 * theta * theta, theta ** 3, 2 * theta, theta * theta)


class AdaptiveParams(NamedTuple):
    """The adaptive observer's parameters: the model (eqs. 1-4), the pole ratio k, the PI
    adaptation gains."""

    a11: float
    a21: float
    a22: float
    f1: float
    k_minus_1: float    # k - 1
    c0: float           # (k^2 - 1)(a11 - f1 a21)
    K_p: float
    K_i: float
    T_s: float

    @classmethod
    def from_model(cls, model: MotorModel, T_s: float, k: float, K_p: float, K_i: float) -> AdaptiveParams:
        c0 = (k * k - 1.0) * (model.a11 - model.f1 * model.a21)
        return cls(model.a11, model.a21, model.a22, model.f1, k - 1.0, c0, K_p, K_i, T_s)


# -- ECKF (Alonge et al. 2014): eqs. (26)-(28) then (24)-(25), Hermitian form -----------------
def eckf_step(x1: complex, x2: complex, x3: complex, p00: float, p11: float, p22: float,
              p01: complex, p02: complex, p12: complex, y: complex, u: complex,
              prm: tuple, max_imag: float) -> tuple:
    """One sample of :class:`~firmware_model.estimators.eckf.ECKF` in its Hermitian form.

    ``prm`` is an :class:`EckfParams` as a plain tuple. Returns the predicted state and upper
    triangle of P for the next sample, then (i_hat, psi_hat, w_m_hat) of this one, the
    innovation |y - x1| and the Im P watch (a plain tuple, unpacked by the caller by name)."""
    R, a11t, f1t, a22, a21t, T_s, Q1, Q2, Q3, p, project = prm
    # measurement update: L = P H^T / (p00 + R), P -= L P[0, :]
    e = y - x1
    innovation = abs(e)
    inv_s = 1.0 / (p00 + R)
    L0 = p00 * inv_s
    c01 = p01.conjugate()
    c02 = p02.conjugate()
    L1 = c01 * inv_s
    L2 = c02 * inv_s
    x1 = x1 + L0 * e
    x2 = x2 + L1 * e
    x3 = x3 + L2 * e
    p11 = p11 - (L1 * p01).real
    p12 = p12 - L1 * p02
    p22 = p22 - (L2 * p02).real
    p01 = p01 - L0 * p01
    p02 = p02 - L0 * p02
    p00 = p00 - L0 * p00
    if project != 0.0:
        x3 = complex(x3.real, 0.0)
    w_m_hat = x3.real / p
    # time update: F = [[a11t, b, c], [a21t, ee, f], [0, 0, 1]], P = F P F^H + Q
    eta = a22 - 1j * x3
    b = f1t * eta
    c = -1j * f1t * x2
    ee = 1.0 - T_s * eta
    f = 1j * T_s * x2
    c01 = p01.conjugate()
    c02 = p02.conjugate()
    c12 = p12.conjugate()
    fp00 = a11t * p00 + b * c01 + c * c02
    fp01 = a11t * p01 + b * p11 + c * c12
    fp02 = a11t * p02 + b * p12 + c * p22
    fp10 = a21t * p00 + ee * c01 + f * c02
    fp11 = a21t * p01 + ee * p11 + f * c12
    fp12 = a21t * p02 + ee * p12 + f * p22
    cb = b.conjugate()
    cc = c.conjugate()
    cee = ee.conjugate()
    cf = f.conjugate()
    n00 = (fp00 * a11t + fp01 * cb + fp02 * cc).real + Q1
    n01 = fp00 * a21t + fp01 * cee + fp02 * cf
    n11 = (fp10 * a21t + fp11 * cee + fp12 * cf).real + Q2
    n22 = p22 + Q3
    nx1 = a11t * x1 + b * x2 + f1t * u
    nx2 = a21t * x1 + ee * x2
    big = max(abs(n00), abs(n11), abs(n22), abs(n01.real), abs(fp02.real), abs(fp12.real))
    im = max(abs(n01.imag), abs(fp02.imag), abs(fp12.imag))
    if big > 0.0 and im > max_imag * big:
        max_imag = im / big
    return (nx1, nx2, x3, n00, n11, n22, n01, fp02, fp12, x1, x2, w_m_hat, innovation, max_imag)


# -- HGO (Wang et al. 2016): eq. (12), forward Euler, regularised inverse -----------------------
def hgo_step(z0: float, z1: float, z2: float, z3: float, z4: float, i_a: float, i_b: float,
             u_a: float, u_b: float, prm: tuple, n_sub: int) -> tuple:
    """``n_sub`` Euler sub-steps of :class:`~firmware_model.estimators.hgo.HighGainObserver`
    with rho > 0: the state after them.

    ``prm`` is an :class:`HgoParams` as a plain tuple. The Jacobian
    rows are :meth:`HighGainObserver.jacobian`'s (rows 1 and 4 are unit vectors), the
    correction :meth:`HighGainObserver.correction`'s (row scaling, Tikhonov normal
    equations), solved by an unrolled Cholesky factorisation of the 5x5 SPD matrix."""
    alpha, beta, gamma, p, mu, kF, L_m, inv_sigma, rho, g1_1, g1_2, g1_3, g2_1, g2_2, h = prm
    aLm = alpha * L_m
    ba = beta * alpha
    bp = beta * p
    for _ in range(n_sub):
        e1 = i_a - z0
        e2 = i_b - z1
        pw = p * z4
        # f(zeta), model (1)
        f0 = -gamma * z0 + beta * (alpha * z2 + pw * z3)
        f1 = -gamma * z1 + beta * (alpha * z3 - pw * z2)
        f2 = -alpha * z2 - pw * z3 + aLm * z0
        f3 = -alpha * z3 + pw * z2 + aLm * z1
        f4 = mu * (z2 * z1 - z3 * z0) - kF * z4
        # rows 2, 3, 5 of dx/dzeta: df1 = r1, the L_f^2 h1 row = r2, df2 = r4
        a0, a2, a3, a4 = -gamma, ba, beta * pw, bp * z3
        c1, c2, c3, c4 = -gamma, -beta * pw, ba, -bp * z2
        d0, d2, d3, d4 = aLm, -alpha, -pw, -p * z3         # df3 (d1 = 0)
        g1, g2, g3, g4 = aLm, pw, -alpha, p * z2           # df4 (g0 = 0)
        h0, h1, h2, h3, h4 = -mu * z3, mu * z2, mu * z1, -mu * z0, -kF   # df5
        bpw = bp * z4
        bpq = bp * z3
        b0 = -gamma * a0 + ba * d0 + bpq * h0
        b1 = bpw * g1 + bpq * h1
        b2 = -gamma * a2 + ba * d2 + bpw * g2 + bpq * h2
        b3 = -gamma * a3 + ba * d3 + bpw * g3 + bpq * h3 + bp * f4
        b4 = -gamma * a4 + ba * d4 + bpw * g4 + bpq * h4 + bp * f3
        fin = math.isfinite
        if not (fin(a0) and fin(a2) and fin(a3) and fin(a4) and fin(b0) and fin(b1) and fin(b2)
                and fin(b3) and fin(b4) and fin(c1) and fin(c2) and fin(c3) and fin(c4)):
            x0 = x1 = x2 = x3 = x4 = 0.0               # a diverged state: no correction
        else:
            m1 = max(abs(a0), abs(a2), abs(a3), abs(a4))
            m2 = max(abs(b0), abs(b1), abs(b2), abs(b3), abs(b4))
            m4 = max(abs(c1), abs(c2), abs(c3), abs(c4))
            w1 = 1.0 / max(m1, 1e-300)
            w2 = 1.0 / max(m2, 1e-300)
            w4 = 1.0 / max(m4, 1e-300)
            a0, a2, a3, a4 = a0 * w1, a2 * w1, a3 * w1, a4 * w1
            b0, b1, b2, b3, b4 = b0 * w2, b1 * w2, b2 * w2, b3 * w2, b4 * w2
            c1, c2, c3, c4 = c1 * w4, c2 * w4, c3 * w4, c4 * w4
            k0, k1, k2, k3, k4 = g1_1 * e1, g1_2 * e1 * w1, g1_3 * e1 * w2, g2_1 * e2, g2_2 * e2 * w4
            lam2 = rho * rho * (2.0 + a0 * a0 + a2 * a2 + a3 * a3 + a4 * a4
                                + b0 * b0 + b1 * b1 + b2 * b2 + b3 * b3 + b4 * b4
                                + c1 * c1 + c2 * c2 + c3 * c3 + c4 * c4)
            m00 = 1.0 + a0 * a0 + b0 * b0 + lam2
            m01 = b0 * b1
            m02 = a0 * a2 + b0 * b2
            m03 = a0 * a3 + b0 * b3
            m04 = a0 * a4 + b0 * b4
            m11 = 1.0 + b1 * b1 + c1 * c1 + lam2
            m12 = b1 * b2 + c1 * c2
            m13 = b1 * b3 + c1 * c3
            m14 = b1 * b4 + c1 * c4
            m22 = a2 * a2 + b2 * b2 + c2 * c2 + lam2
            m23 = a2 * a3 + b2 * b3 + c2 * c3
            m24 = a2 * a4 + b2 * b4 + c2 * c4
            m33 = a3 * a3 + b3 * b3 + c3 * c3 + lam2
            m34 = a3 * a4 + b3 * b4 + c3 * c4
            m44 = a4 * a4 + b4 * b4 + c4 * c4 + lam2
            v0 = k0 + a0 * k1 + b0 * k2
            v1 = k3 + b1 * k2 + c1 * k4
            v2 = a2 * k1 + b2 * k2 + c2 * k4
            v3 = a3 * k1 + b3 * k2 + c3 * k4
            v4 = a4 * k1 + b4 * k2 + c4 * k4
            l00 = math.sqrt(m00)
            l10 = m01 / l00
            l20 = m02 / l00
            l30 = m03 / l00
            l40 = m04 / l00
            l11 = math.sqrt(m11 - l10 * l10)
            l21 = (m12 - l20 * l10) / l11
            l31 = (m13 - l30 * l10) / l11
            l41 = (m14 - l40 * l10) / l11
            l22 = math.sqrt(m22 - l20 * l20 - l21 * l21)
            l32 = (m23 - l30 * l20 - l31 * l21) / l22
            l42 = (m24 - l40 * l20 - l41 * l21) / l22
            l33 = math.sqrt(m33 - l30 * l30 - l31 * l31 - l32 * l32)
            l43 = (m34 - l40 * l30 - l41 * l31 - l42 * l32) / l33
            l44 = math.sqrt(m44 - l40 * l40 - l41 * l41 - l42 * l42 - l43 * l43)
            y0 = v0 / l00
            y1 = (v1 - l10 * y0) / l11
            y2 = (v2 - l20 * y0 - l21 * y1) / l22
            y3 = (v3 - l30 * y0 - l31 * y1 - l32 * y2) / l33
            y4 = (v4 - l40 * y0 - l41 * y1 - l42 * y2 - l43 * y3) / l44
            x4 = y4 / l44
            x3 = (y3 - l43 * x4) / l33
            x2 = (y2 - l32 * x3 - l42 * x4) / l22
            x1 = (y1 - l21 * x2 - l31 * x3 - l41 * x4) / l11
            x0 = (y0 - l10 * x1 - l20 * x2 - l30 * x3 - l40 * x4) / l00
        z0 = z0 + h * (f0 + inv_sigma * u_a + x0)
        z1 = z1 + h * (f1 + inv_sigma * u_b + x1)
        z2 = z2 + h * (f2 + x2)
        z3 = z3 + h * (f3 + x3)
        z4 = z4 + h * (f4 + x4)
    return (z0, z1, z2, z3, z4)


# -- the adaptive observer (Kubota, Matsuse, Nakano 1993): forward Euler ---------------------
def adaptive_step(ih: complex, psi: complex, w: float, I: float, y: complex, u: complex,
                  prm: tuple) -> tuple:
    """One sample of :class:`~firmware_model.estimators.adaptive.AdaptiveObserver`.

    ``prm`` is an :class:`AdaptiveParams` as a plain tuple; returns (i^, psi^, w^, the
    adaptation integral) for the next sample and the innovation |y - i^|."""
    a11, a21, a22, f1, k_minus_1, c0, K_p, K_i, T_s = prm
    innovation = abs(y - ih)
    lam = complex(a22, -w)
    g1 = -k_minus_1 * (a11 + lam)
    g2 = (k_minus_1 * (a11 + lam) - c0) / f1
    e_obs = ih - y
    di = -a11 * ih + f1 * (lam * psi + u) + g1 * e_obs
    dpsi = a21 * ih - lam * psi + g2 * e_obs
    e = -e_obs
    eps = e.real * psi.imag - e.imag * psi.real
    I = I + T_s * K_i * eps
    w = K_p * eps + I
    return ih + T_s * di, psi + T_s * dpsi, w, I, innovation


# -- EKF5 (Alonge et al. 2014's comparison): the 5th-order real EKF, eqs. (1)-(4) + d(omega)/dt = 0
def ekf5_step(x, P, y0: float, y1: float, u0: float, u1: float, prm: tuple) -> tuple:
    """One sample of :class:`~firmware_model.estimators.ekf5.EKF5`: its measurement update, then its
    time update, on x (5 entries) and P (25, row-major), both updated in place (lists in Python,
    float64 arrays compiled), with the operations of the reference ``measurement_update`` and
    ``time_update`` in their order. ``prm`` = (R, a~11, f~1, a22, a~21, T_s, Q0..Q4, p); returns
    (w_m_hat, psi_alpha_hat, psi_beta_hat, innovation) of this sample."""
    R, a11t, f1t, a22, a21t, T, q0, q1, q2, q3, q4, p = prm
    # measurement update, H = [I2 0]: S = P[:2,:2] + R I, K = P[:, :2] S^-1 (the 2x2 inverse)
    e0 = y0 - x[0]
    e1 = y1 - x[1]
    innovation = math.hypot(e0, e1)
    s00 = P[0] + R
    s01 = P[1]
    s10 = P[5]
    s11 = P[6] + R
    inv_det = 1.0 / (s00 * s11 - s01 * s10)
    i00, i01, i10, i11 = s11 * inv_det, -s01 * inv_det, -s10 * inv_det, s00 * inv_det
    r0 = (P[0], P[1], P[2], P[3], P[4])         # rows 0 and 1 of P before the update
    r1 = (P[5], P[6], P[7], P[8], P[9])
    for i in range(5):
        k0 = P[5 * i] * i00 + P[5 * i + 1] * i10
        k1 = P[5 * i] * i01 + P[5 * i + 1] * i11
        x[i] = x[i] + k0 * e0 + k1 * e1
        for j in range(5):
            P[5 * i + j] = P[5 * i + j] - (k0 * r0[j] + k1 * r1[j])
    w_m_hat = x[4] / p
    psi_a, psi_b = x[2], x[3]
    # time update: x = g(x, u), P = F P F^T + Q, F the 5x5 Jacobian
    ia, ib, pa, pb, w = x[0], x[1], x[2], x[3], x[4]
    f1a22 = f1t * a22
    b = 1.0 - a22 * T
    F = (a11t, 0.0, f1a22, f1t * w, f1t * pb,
         0.0, a11t, -f1t * w, f1a22, -f1t * pa,
         a21t, 0.0, b, -T * w, -T * pb,
         0.0, a21t, T * w, b, T * pa,
         0.0, 0.0, 0.0, 0.0, 1.0)
    x[0] = a11t * ia + f1a22 * pa + f1t * w * pb + f1t * u0
    x[1] = a11t * ib + f1a22 * pb - f1t * w * pa + f1t * u1
    x[2] = a21t * ia + b * pa - T * w * pb
    x[3] = a21t * ib + b * pb + T * w * pa
    FP = [0.0] * 25
    for i in range(5):
        for j in range(5):
            acc = 0.0
            for k in range(5):
                acc += F[5 * i + k] * P[5 * k + j]
            FP[5 * i + j] = acc
    Q = (q0, q1, q2, q3, q4)
    for i in range(5):
        for j in range(5):
            P[5 * i + j] = (FP[5 * i] * F[5 * j] + FP[5 * i + 1] * F[5 * j + 1] + FP[5 * i + 2] * F[5 * j + 2]
                            + FP[5 * i + 3] * F[5 * j + 3] + FP[5 * i + 4] * F[5 * j + 4])
        P[6 * i] = P[6 * i] + Q[i]
    return w_m_hat, psi_a, psi_b, innovation
