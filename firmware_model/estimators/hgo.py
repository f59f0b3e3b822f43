"""The high-gain observer of Wang, Zhou, Bortoff, Satake, Furutani (2016), in the original
coordinates with the inverse Jacobian of the change of coordinates, eq. (12).

State zeta = (i_ds, i_qs, Phi_dr, Phi_qr, omega) in the stationary frame (omega_1 = 0):
T-model rotor flux Phi_r and *mechanical* speed omega, model (1) with the paper's two typos
fixed (DESIGN.md sec. 3): the torque term is Phi_dr i_qs - Phi_qr i_ds and
mu = 3 p L_m / (2 J L_r) has the pole pairs; the speed equation also has the viscous friction
-F/J omega that the firmware knows (the paper's model has none), and the load torque is not
known to the observer (T_l = 0, as on the paper's unloaded bench).

Outputs h1 = i_ds, h2 = i_qs, observability indices (3, 2), new coordinates (14)
x = phi(zeta) = (h1, L_f h1, L_f^2 h1, h2, L_f h2), gains (15) G1 = (3 th, 3 th^2, th^3),
G2 = (2 th, th^2). Observer (12):

    dzeta/dt = f(zeta) + g u + (dx/dzeta)^-1 [G1 (y1 - zeta1); G2 (y2 - zeta2)]

The Lie derivatives and the Jacobian dx/dzeta are derived by hand (``lie`` and ``jacobian``;
``tests/test_hgo.py`` checks them against finite differences of f). The Jacobian is singular
where the speed is not visible in (x1..x5) (e.g. zero flux and zero torque current) and
badly conditioned near it, so the inverse is **regularised** (the paper only says it
"approximates" it): rows scaled to unit infinity norm, W J, then Tikhonov,

    dzeta = (A^T A + lam^2 I)^-1 A^T W K,   A = W J,   lam = rho ||A||_F

with ``regularization`` rho (default 1e-3; rho = 0 is the plain inverse, with the
least-squares pseudo-inverse at exactly singular points, counted in ``singular``). The
correction is bounded by ||W K|| / (2 lam) at a singular point. Measured on the paper's 30 -> 40 rad/s
profile (docs/hgo.md): rho = 0 gives speed errors up to 85 rad/s, 1e-6 up to 2.2 rad/s,
1e-4 0.26 rad/s, 1e-3 0.07 rad/s, 1e-2 0.10 rad/s with a larger bias: 1e-3 is the default.

Discretization: forward Euler at the board's rate with ``n_sub`` sub-steps holding the
measurement and the voltage (default 1; the error dynamics are ~theta = 20 1/s, far below
4 kHz, the model's fastest pole is gamma = 374 1/s: gamma T_s = 0.09).
"""

from __future__ import annotations

import math

import numpy as np

from firmware_model.machine_model import MotorModel


class HighGainObserver:
    name = "hgo"
    uses_speed_sensor = False

    def __init__(self, model: MotorModel, T_s: float, *, theta: float = 20.0,
                 regularization: float = 1e-3, n_sub: int = 1, name: str | None = None) -> None:
        if not theta > 0 or regularization < 0 or int(n_sub) < 1:
            raise ValueError("hgo: theta must be > 0, regularization >= 0, n_sub >= 1")
        self.T_s = T_s
        self.theta = float(theta)
        self.rho = float(regularization)
        self.n_sub = int(n_sub)
        if name:
            self.name = name
        th = self.theta
        self.G = (3 * th, 3 * th * th, th ** 3, 2 * th, th * th)
        self.set_model(model)
        self.reset()

    def set_model(self, model: MotorModel) -> None:
        """Paper's parameters (Table I) from the inverse-Gamma model with L_r = L_s."""
        self.model = model
        L_s = model.L_sigma + model.L_M
        self.L_r = L_s
        self.L_m = math.sqrt(model.L_M * L_s)
        self.sigma = model.L_sigma                       # (L_s L_r - L_m^2)/L_r
        self.alpha = model.R_R / model.L_M               # R_r/L_r
        self.beta = self.L_m / (self.sigma * self.L_r)
        self.gamma = model.R_s / self.sigma + self.alpha * self.beta * self.L_m
        self.p = model.p
        self.mu = 3.0 * model.p * self.L_m / (2.0 * model.J * self.L_r)
        self.kF = model.F / model.J
        self.k_psi = self.L_m / self.L_r                 # psi_R = (L_m/L_r) Phi_r

    def reset(self) -> None:
        self.z = [0.0, 0.0, 0.0, 0.0, 0.0]
        self.innovation = 0.0   # output error |i_s - (z1, z2)| (A)
        self.w_m_hat = 0.0
        self.psi_alpha = 0.0
        self.psi_beta = 0.0
        self.singular = 0       # samples where the plain inverse did not exist

    # -- model, Lie derivatives, Jacobian ------------------------------------------------------
    def drift(self, z: list[float]) -> tuple[float, float, float, float, float]:
        """f(zeta) of model (1) (omega_1 = 0, T_l = 0, with friction)."""
        i_d, i_q, P_d, P_q, w = z
        a, b, g, p, aLm = self.alpha, self.beta, self.gamma, self.p, self.alpha * self.L_m
        pw = p * w
        return (-g * i_d + b * (a * P_d + pw * P_q),
                -g * i_q + b * (a * P_q - pw * P_d),
                -a * P_d - pw * P_q + aLm * i_d,
                -a * P_q + pw * P_d + aLm * i_q,
                self.mu * (P_d * i_q - P_q * i_d) - self.kF * w)

    def lie(self, z: list[float]) -> tuple[float, float, float, float, float]:
        """x = phi(zeta) = (h1, L_f h1, L_f^2 h1, h2, L_f h2), eq. (14)."""
        f1, f2, f3, f4, f5 = self.drift(z)
        _, _, _, P_q, w = z
        b, a, g, p = self.beta, self.alpha, self.gamma, self.p
        # L_f h1 = f1;  L_f^2 h1 = d(f1)/dzeta . f
        L2 = -g * f1 + b * a * f3 + b * p * (w * f4 + P_q * f5)
        return (z[0], f1, L2, z[1], f2)

    def jacobian(self, z: list[float]) -> list[list[float]]:
        """dx/dzeta (5x5), derived by hand from (1) and (14)."""
        i_d, i_q, P_d, P_q, w = z
        a, b, g, p, mu, kF = self.alpha, self.beta, self.gamma, self.p, self.mu, self.kF
        aLm = a * self.L_m
        pw = p * w
        f4 = -a * P_q + pw * P_d + aLm * i_q
        f5 = mu * (P_d * i_q - P_q * i_d) - kF * w
        df1 = (-g, 0.0, b * a, b * pw, b * p * P_q)
        df2 = (0.0, -g, -b * pw, b * a, -b * p * P_d)
        df3 = (aLm, 0.0, -a, -pw, -p * P_q)
        df4 = (0.0, aLm, pw, -a, p * P_d)
        df5 = (-mu * P_q, mu * P_d, mu * i_q, -mu * i_d, -kF)
        bp = b * p
        row3 = [-g * df1[j] + b * a * df3[j] + bp * w * df4[j] + bp * P_q * df5[j] for j in range(5)]
        row3[4] += bp * f4           # d(w)/dzeta . f4
        row3[3] += bp * f5           # d(P_q)/dzeta . f5
        return [[1.0, 0.0, 0.0, 0.0, 0.0], list(df1), row3, [0.0, 1.0, 0.0, 0.0, 0.0], list(df2)]

    def correction_scalar(self, z: list[float], K: tuple[float, ...]) -> list[float]:
        """:meth:`correction` for rho > 0 in scalar Python (what :meth:`step` runs): the same
        row scaling and Tikhonov normal equations, formed from the structure of dx/dzeta
        (rows 1 and 4 are unit vectors, rows 2 and 5 each have one structural zero) and solved
        by an unrolled Cholesky factorisation of the 5x5 SPD matrix A^T A + lam^2 I. Equal to
        the numpy form to rounding (``tests/test_hgo.py``); about a quarter of its cost."""
        J = self.jacobian(z)
        r1, r2, r4 = J[1], J[2], J[4]
        if not all(map(math.isfinite, r1 + r2 + r4)):
            return [0.0, 0.0, 0.0, 0.0, 0.0]        # a diverged state: no correction
        m1 = max(abs(r1[0]), abs(r1[2]), abs(r1[3]), abs(r1[4]))
        m2 = max(abs(r2[0]), abs(r2[1]), abs(r2[2]), abs(r2[3]), abs(r2[4]))
        m4 = max(abs(r4[1]), abs(r4[2]), abs(r4[3]), abs(r4[4]))
        w1 = 1.0 / max(m1, 1e-300)
        w2 = 1.0 / max(m2, 1e-300)
        w4 = 1.0 / max(m4, 1e-300)
        a0, a2, a3, a4 = r1[0] * w1, r1[2] * w1, r1[3] * w1, r1[4] * w1          # row 2 (a1 = 0)
        b0, b1, b2, b3, b4 = r2[0] * w2, r2[1] * w2, r2[2] * w2, r2[3] * w2, r2[4] * w2
        c1, c2, c3, c4 = r4[1] * w4, r4[2] * w4, r4[3] * w4, r4[4] * w4          # row 5 (c0 = 0)
        k0, k1, k2, k3, k4 = K[0], K[1] * w1, K[2] * w2, K[3], K[4] * w4
        rho = self.rho
        lam2 = rho * rho * (2.0 + a0 * a0 + a2 * a2 + a3 * a3 + a4 * a4
                            + b0 * b0 + b1 * b1 + b2 * b2 + b3 * b3 + b4 * b4
                            + c1 * c1 + c2 * c2 + c3 * c3 + c4 * c4)
        # M = A^T A + lam^2 I (upper triangle), v = A^T (W K)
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
        # Cholesky M = L L^T, then L y = v, L^T x = y
        sqrt = math.sqrt
        l00 = sqrt(m00)
        l10, l20, l30, l40 = m01 / l00, m02 / l00, m03 / l00, m04 / l00
        l11 = sqrt(m11 - l10 * l10)
        l21 = (m12 - l20 * l10) / l11
        l31 = (m13 - l30 * l10) / l11
        l41 = (m14 - l40 * l10) / l11
        l22 = sqrt(m22 - l20 * l20 - l21 * l21)
        l32 = (m23 - l30 * l20 - l31 * l21) / l22
        l42 = (m24 - l40 * l20 - l41 * l21) / l22
        l33 = sqrt(m33 - l30 * l30 - l31 * l31 - l32 * l32)
        l43 = (m34 - l40 * l30 - l41 * l31 - l42 * l32) / l33
        l44 = sqrt(m44 - l40 * l40 - l41 * l41 - l42 * l42 - l43 * l43)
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
        return [x0, x1, x2, x3, x4]

    def correction(self, z: list[float], K: tuple[float, ...]) -> np.ndarray:
        """(dx/dzeta)^-1 K, regularised as in the module docstring (numpy: the reference form,
        and the one for rho = 0)."""
        J = np.array(self.jacobian(z))
        if not np.isfinite(J).all():      # a diverged state (the plain inverse): no correction
            return np.zeros(5)
        w = 1.0 / np.maximum(np.abs(J).max(axis=1), 1e-300)
        A = J * w[:, None]
        b = np.asarray(K) * w
        if self.rho == 0.0:          # the plain inverse; the pseudo-inverse where J is singular
            try:
                return np.linalg.solve(A, b)
            except np.linalg.LinAlgError:
                self.singular += 1
                return np.linalg.lstsq(A, b, rcond=None)[0]
        lam2 = (self.rho * self.rho) * float(np.sum(A * A))
        At = A.T
        return np.linalg.solve(At @ A + lam2 * np.eye(5), At @ b)

    def _correction_list(self, z: list[float], K: tuple[float, ...]) -> list[float]:
        return self.correction(z, K).tolist()

    # -- the plug-in step ------------------------------------------------------------------------
    def step(self, i_alpha: float, i_beta: float, u_alpha: float, u_beta: float,
             w_m_meas: float, theta_m_meas: float) -> None:
        z = self.z
        self.innovation = math.hypot(i_alpha - z[0], i_beta - z[1])
        self.w_m_hat = z[4]
        k = self.k_psi
        self.psi_alpha, self.psi_beta = k * z[2], k * z[3]
        h = self.T_s / self.n_sub
        inv_sigma = 1.0 / self.sigma
        G = self.G
        correction = self.correction_scalar if self.rho > 0.0 else self._correction_list
        for _ in range(self.n_sub):
            e1, e2 = i_alpha - z[0], i_beta - z[1]
            dz = correction(z, (G[0] * e1, G[1] * e1, G[2] * e1, G[3] * e2, G[4] * e2))
            f = self.drift(z)
            z[0] += h * (f[0] + inv_sigma * u_alpha + dz[0])
            z[1] += h * (f[1] + inv_sigma * u_beta + dz[1])
            z[2] += h * (f[2] + dz[2])
            z[3] += h * (f[3] + dz[3])
            z[4] += h * (f[4] + dz[4])
        if not all(map(math.isfinite, z)):
            self.reset()        # diverged (a singular, unregularised inverse): restart from zero
