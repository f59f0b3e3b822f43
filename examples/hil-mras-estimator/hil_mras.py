"""A rotor-flux MRAS speed estimator (Schauder 1992) as a plug-in of the sensorless HIL rig.

C. Schauder, "Adaptive speed identification for vector control of induction motors without
rotational transducers", IEEE Trans. Ind. Appl. 28(5), 1992. In the rig's inverse-Gamma
notation (docs/notation.md: R_s, L_sigma, L_M, R_R, p; psi_R the scaled rotor flux):

- reference model (the stator, no speed in it):  dpsi_R/dt = u_s - R_s i_s - L_sigma di_s/dt
- adjustable model (the rotor, with the estimate): dpsi_R/dt = R_R i_s - (R_R/L_M - j p w_m_hat) psi_R
- adaptation: eps = Im(psi_v* conj(psi_i)) / (|psi_v| |psi_i|) (the angle between them),
  p w_m_hat = K_p eps + K_i sum(eps) T_s.

The reference model is a pure integrator, which drifts on any offset; as Schauder does, both
models' fluxes pass through the same first-order high-pass s / (s + w_c) before they are
compared (the reference as a leaky integrator), so the comparison is unbiased above w_c.
The reference model is integrated with the trapezoid rule for its resistive drop; the
adjustable model exactly for i_s constant over the sample (forward Euler would let the
rotating flux grow by |1 + j p w T_s| a step: about 16 % too much flux at 100 rad/s, 10 kHz,
on this motor). The voltage over [t_k-1, t_k] is the one the rig gave at
k-1 (its u_alpha, u_beta are the command applied over [t_k, t_k+1]).

This module imports nothing from the rig: a factory ``MRAS(model, T_s, **options)`` and an
object with ``step``, ``w_m_hat``, ``psi_alpha``, ``psi_beta`` is the whole protocol
(docs/plugins.md). ``reset``, ``set_model`` and ``uses_speed_sensor`` are optional.
"""

from __future__ import annotations

import cmath
import math


class MRAS:
    """Schauder's MRAS; options: ``K_p`` (rad/s per rad), ``K_i`` (rad/s^2 per rad), ``w_c`` (rad/s), and
    ``psi_floor`` (Wb): the error is normalised by max(|psi_v| |psi_i|, psi_floor^2), so that near
    standstill, where both high-passed fluxes vanish and the MRAS cannot see the speed, noise is
    not amplified into the estimate."""

    uses_speed_sensor = False

    def __init__(self, model, T_s: float, K_p: float = 300.0, K_i: float = 3.0e4, w_c: float = 5.0,
                 psi_floor: float = 0.2) -> None:
        if not (K_p >= 0 and K_i >= 0 and w_c > 0 and T_s > 0):
            raise ValueError(f"mras: K_p, K_i must be >= 0 and w_c, T_s > 0 (got K_p={K_p}, K_i={K_i}, w_c={w_c})")
        self.T_s, self.K_p, self.K_i, self.w_c = T_s, K_p, K_i, w_c
        self.floor2 = psi_floor * psi_floor
        self.set_model(model)
        self.reset()

    def set_model(self, model) -> None:
        self.model = model
        self.R_s, self.L_sigma, self.R_R, self.p = model.R_s, model.L_sigma, model.R_R, model.p
        self.a22 = model.R_R / model.L_M

    def reset(self) -> None:
        self.i_prev = 0j          # i_s(k-1)
        self.u_prev = 0j          # u_s over [t_k-1, t_k]
        self.psi_v = 0j           # reference model, high-passed
        self.psi_i = 0j           # adjustable model (the rotor flux estimate)
        self.psi_i_hp = 0j        # adjustable model, high-passed
        self.integral = 0.0       # K_i sum(eps) T_s
        self.w_el = 0.0
        self.w_m_hat = self.psi_alpha = self.psi_beta = 0.0

    def step(self, i_alpha: float, i_beta: float, u_alpha: float, u_beta: float,
             w_m_meas: float, theta_m_meas: float) -> None:
        T, i = self.T_s, complex(i_alpha, i_beta)
        leak = 1.0 - self.w_c * T
        di = i - self.i_prev
        # reference model over [t_k-1, t_k] (trapezoid for the resistive drop)
        self.psi_v = leak * self.psi_v + T * (self.u_prev - self.R_s * 0.5 * (i + self.i_prev)) - self.L_sigma * di
        # adjustable model with the speed of k-1, then the same high-pass
        psi_old = self.psi_i
        lam = complex(self.a22, -self.w_el)         # dpsi/dt = R_R i - lam psi
        decay = cmath.exp(-lam * T)
        self.psi_i = decay * psi_old + (1.0 - decay) / lam * self.R_R * self.i_prev
        self.psi_i_hp = leak * self.psi_i_hp + (self.psi_i - psi_old)
        v, a = self.psi_v, self.psi_i_hp
        eps = (v * a.conjugate()).imag / max(abs(v) * abs(a), self.floor2)
        self.integral += self.K_i * eps * T
        self.w_el = self.K_p * eps + self.integral
        self.w_m_hat = self.w_el / self.p
        self.psi_alpha, self.psi_beta = self.psi_i.real, self.psi_i.imag
        self.i_prev, self.u_prev = i, complex(u_alpha, u_beta)
        if not math.isfinite(self.w_m_hat):
            self.w_m_hat = math.nan      # the rig trips its drive on a non-finite estimate
