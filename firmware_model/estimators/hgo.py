"""The high-gain observer of Wang, Zhou, Bortoff, Satake, Furutani (2016), in the original
coordinates with the inverse Jacobian of the change of coordinates, eq. (12).

State zeta = (i_ds, i_qs, Phi_dr, Phi_qr, omega) in the stationary frame (omega_1 = 0):
T-model rotor flux Phi_r and *mechanical* speed omega, model (1) with the paper's two typos
fixed (docs/notation.md, the model): the torque term is Phi_dr i_qs - Phi_qr i_ds and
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

The per-sample arithmetic for rho > 0 is :func:`~firmware_model.estimators.kernels.hgo_step`
(scalar Python, or compiled with the ``fast`` extra: option ``kernel``), checked against
:meth:`HighGainObserver.step_reference` (the numpy form) in ``tests/test_kernels.py``.

Discretization: forward Euler at the board's rate with ``n_sub`` sub-steps holding the
measurement and the voltage (default 1; the error dynamics are ~theta = 20 1/s, far below
4 kHz, the model's fastest pole is gamma = 374 1/s: gamma T_s = 0.09).
"""

from __future__ import annotations

import math

import numpy as np

from firmware_model.estimators.kernels import HgoParams, hgo_gains, hgo_step, kernel_for
from firmware_model.machine_model import MotorModel
from induction_motor.coefficients import t_model_coefficients


class HighGainObserver:
    name = "hgo"
    uses_speed_sensor = False

    def __init__(self, model: MotorModel, T_s: float, *, theta: float = 20.0,
                 regularization: float = 1e-3, n_sub: int = 1, kernel: str = "auto",
                 name: str | None = None) -> None:
        if not theta > 0 or regularization < 0 or int(n_sub) < 1:
            raise ValueError("hgo: theta must be > 0, regularization >= 0, n_sub >= 1")
        self._kernel, self.kernel = kernel_for(hgo_step, kernel)
        self.T_s = T_s
        self.theta = float(theta)
        self.rho = float(regularization)
        self.n_sub = int(n_sub)
        if name:
            self.name = name
        self.G = hgo_gains(self.theta)
        self.set_model(model)
        self.reset()
        if self.kernel == "numba" and self.rho > 0.0:   # compile (or load the cache) now, not in the loop
            self._kernel(1.0, 0.0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, self._prm, self.n_sub)

    def set_model(self, model: MotorModel) -> None:
        """Paper's parameters (Table I) from the inverse-Gamma model with L_r = L_s
        (:func:`~induction_motor.coefficients.t_model_coefficients`)."""
        self.model = model
        t = t_model_coefficients(model.R_s, model.L_sigma, model.L_M, model.R_R, model.p, model.J)
        self.L_r, self.L_m, self.sigma, self.alpha, self.beta, self.gamma, self.mu = t
        self.p = model.p
        self.kF = model.F / model.J
        self.k_psi = self.L_m / self.L_r                 # psi_R = (L_m/L_r) Phi_r
        self.params = HgoParams.from_model(model, self.T_s, self.theta, self.rho, self.n_sub)
        self._prm = tuple(self.params)      # the kernel's argument: a plain tuple (kernels' docstring)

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

    def correction(self, z: list[float], K: tuple[float, ...]) -> np.ndarray:
        """(dx/dzeta)^-1 K, regularised as in the module docstring (numpy: the reference form
        of :func:`~firmware_model.estimators.kernels.hgo_step`, and the one for rho = 0)."""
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

    # -- the plug-in step ------------------------------------------------------------------------
    def step(self, i_alpha: float, i_beta: float, u_alpha: float, u_beta: float,
             w_m_meas: float, theta_m_meas: float) -> None:
        z = self.z
        self.innovation = math.hypot(i_alpha - z[0], i_beta - z[1])
        self.w_m_hat = z[4]
        k = self.k_psi
        self.psi_alpha, self.psi_beta = k * z[2], k * z[3]
        if self.rho > 0.0:
            z = list(self._kernel(z[0], z[1], z[2], z[3], z[4], i_alpha, i_beta, u_alpha, u_beta,
                                  self._prm, self.n_sub))
        else:
            self.step_reference(z, i_alpha, i_beta, u_alpha, u_beta)
        self.z = z
        if not all(map(math.isfinite, z)):
            self.reset()        # diverged (a singular, unregularised inverse): restart from zero

    def step_reference(self, z: list[float], i_alpha: float, i_beta: float, u_alpha: float,
                       u_beta: float) -> None:
        """The ``n_sub`` Euler sub-steps of (12) in place on ``z``, with the numpy
        :meth:`correction` (what rho = 0 runs; the reference of the kernel)."""
        h = self.T_s / self.n_sub
        inv_sigma = 1.0 / self.sigma
        G = self.G
        for _ in range(self.n_sub):
            e1, e2 = i_alpha - z[0], i_beta - z[1]
            dz = self.correction(z, (G[0] * e1, G[1] * e1, G[2] * e1, G[3] * e2, G[4] * e2)).tolist()
            f = self.drift(z)
            z[0] += h * (f[0] + inv_sigma * u_alpha + dz[0])
            z[1] += h * (f[1] + inv_sigma * u_beta + dz[1])
            z[2] += h * (f[2] + dz[2])
            z[3] += h * (f[3] + dz[3])
            z[4] += h * (f[4] + dz[4])
