"""The per-sample arithmetic of the ECKF, the HGO and the adaptive observer as kernels:
plain functions that run as they are or compiled (:mod:`fastpath`, the ``fast`` extra).

``tests/test_kernels.py`` checks them against the estimators' reference forms and the
compiled versions against the Python ones.
"""

from __future__ import annotations

import math

from fastpath import kernel_for

__all__ = ["adaptive_step", "eckf_step", "hgo_step", "kernel_for"]


# -- ECKF (Alonge et al. 2014): eqs. (26)-(28) then (24)-(25), Hermitian form -----------------
def eckf_step(x1: complex, x2: complex, x3: complex, p00: float, p11: float, p22: float,
              p01: complex, p02: complex, p12: complex, y: complex, u: complex,
              prm: tuple, max_imag: float) -> tuple:
    """One sample of :class:`~firmware_model.estimators.eckf.ECKF` in its Hermitian form.

    ``prm`` = (R, a~11, f~1, a22, a~21, T_s, Q1, Q2, Q3, p, project), project 1.0 or 0.0.
    Returns the predicted state and upper triangle of P for the next sample, then
    (i_hat, psi_hat, w_m_hat) of this one, the innovation |y - x1| and the Im P watch."""
    R, a, f1t, a22, d, T, Q0, Q1, Q2, n_p, project = prm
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
    w_m_hat = x3.real / n_p
    # time update: F = [[a, b, c], [d, ee, f], [0, 0, 1]], P = F P F^H + Q
    eta = a22 - 1j * x3
    b = f1t * eta
    c = -1j * f1t * x2
    ee = 1.0 - T * eta
    f = 1j * T * x2
    c01 = p01.conjugate()
    c02 = p02.conjugate()
    c12 = p12.conjugate()
    fp00 = a * p00 + b * c01 + c * c02
    fp01 = a * p01 + b * p11 + c * c12
    fp02 = a * p02 + b * p12 + c * p22
    fp10 = d * p00 + ee * c01 + f * c02
    fp11 = d * p01 + ee * p11 + f * c12
    fp12 = d * p02 + ee * p12 + f * p22
    cb = b.conjugate()
    cc = c.conjugate()
    cee = ee.conjugate()
    cf = f.conjugate()
    n00 = (fp00 * a + fp01 * cb + fp02 * cc).real + Q0
    n01 = fp00 * d + fp01 * cee + fp02 * cf
    n11 = (fp10 * d + fp11 * cee + fp12 * cf).real + Q1
    n22 = p22 + Q2
    nx1 = a * x1 + b * x2 + f1t * u
    nx2 = d * x1 + ee * x2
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

    ``prm`` = (alpha, beta, gamma, p, mu, F/J, L_m, 1/sigma, rho, G1..G5, h). The Jacobian
    rows are :meth:`HighGainObserver.jacobian`'s (rows 1 and 4 are unit vectors), the
    correction :meth:`HighGainObserver.correction`'s (row scaling, Tikhonov normal
    equations), solved by an unrolled Cholesky factorisation of the 5x5 SPD matrix."""
    al, be, ga, p, mu, kF, L_m, inv_sigma, rho, G0, G1, G2, G3, G4, h = prm
    aLm = al * L_m
    ba = be * al
    bp = be * p
    for _ in range(n_sub):
        e1 = i_a - z0
        e2 = i_b - z1
        pw = p * z4
        # f(zeta), model (1)
        f0 = -ga * z0 + be * (al * z2 + pw * z3)
        f1 = -ga * z1 + be * (al * z3 - pw * z2)
        f2 = -al * z2 - pw * z3 + aLm * z0
        f3 = -al * z3 + pw * z2 + aLm * z1
        f4 = mu * (z2 * z1 - z3 * z0) - kF * z4
        # rows 2, 3, 5 of dx/dzeta: df1 = r1, the L_f^2 h1 row = r2, df2 = r4
        a0, a2, a3, a4 = -ga, ba, be * pw, bp * z3
        c1, c2, c3, c4 = -ga, -be * pw, ba, -bp * z2
        d0, d2, d3, d4 = aLm, -al, -pw, -p * z3            # df3 (d1 = 0)
        g1, g2, g3, g4 = aLm, pw, -al, p * z2              # df4 (g0 = 0)
        h0, h1, h2, h3, h4 = -mu * z3, mu * z2, mu * z1, -mu * z0, -kF   # df5
        bpw = bp * z4
        bpq = bp * z3
        b0 = -ga * a0 + ba * d0 + bpq * h0
        b1 = bpw * g1 + bpq * h1
        b2 = -ga * a2 + ba * d2 + bpw * g2 + bpq * h2
        b3 = -ga * a3 + ba * d3 + bpw * g3 + bpq * h3 + bp * f4
        b4 = -ga * a4 + ba * d4 + bpw * g4 + bpq * h4 + bp * f3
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
            k0, k1, k2, k3, k4 = G0 * e1, G1 * e1 * w1, G2 * e1 * w2, G3 * e2, G4 * e2 * w4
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

    ``prm`` = (a11, a21, a22, f1, k - 1, c0, K_p, K_i, T_s); returns (i^, psi^, w^, the
    adaptation integral) for the next sample and the innovation |y - i^|."""
    a11, a21, a22, f1, km1, c0, K_p, K_i, T = prm
    innovation = abs(y - ih)
    lam = complex(a22, -w)
    g1 = -km1 * (a11 + lam)
    g2 = (km1 * (a11 + lam) - c0) / f1
    e_obs = ih - y
    di = -a11 * ih + f1 * (lam * psi + u) + g1 * e_obs
    dpsi = a21 * ih - lam * psi + g2 * e_obs
    e = -e_obs
    eps = e.real * psi.imag - e.imag * psi.real
    I = I + T * K_i * eps
    w = K_p * eps + I
    return ih + T * di, psi + T * dpsi, w, I, innovation
