"""One sample of the field-oriented controller as a kernel: a plain function that runs as it
is or compiled (:mod:`fastpath`, the ``fast`` extra). The arithmetic of
:class:`firmware_model.foc.FieldOrientedController` (see it for the control law): frame,
flux PI, speed PI with the torque limit the current limit leaves, current PIs with the
decoupling feed-forward and the voltage limit (d-axis priority), the delay compensation.

Each PI is ``u = k_p e + I + ff``, clamped, with back-calculation
``I += T_s (k_i e + k_t (u_sat - u))`` (:class:`firmware_model.pi.PIController`).
"""

from __future__ import annotations

import math

from fastpath import jitable

_INV_SQRT3 = 0.5773502691896258


@jitable
def pi_step(e: float, ff: float, I: float, k_p: float, k_i: float, k_t: float, u_min: float,
            u_max: float, T_s: float) -> tuple:
    """:meth:`PIController.step`: (the limited output, the new integrator)."""
    u = k_p * e + I + ff
    u_sat = u_max if u > u_max else (u_min if u < u_min else u)
    return u_sat, I + T_s * (k_i * e + k_t * (u_sat - u))


def foc_step(i_alpha: float, i_beta: float, psi_alpha: float, psi_beta: float, w_m: float,
             w_m_ref: float, psi_ref: float, u_dc: float, speed_loop: bool, oriented: bool,
             c_or: float, s_or: float, I_d: float, I_q: float, I_psi: float, I_w: float,
             kp_w: float, ki_w: float, kt_w: float, prm: tuple) -> tuple:
    """Returns (u_alpha, u_beta, theta, i_d, i_q, i_d_ref, i_q_ref, T_e_ref, omega_s, T_lim_w,
    u_max, u_q_max, I_d, I_q, I_psi, I_w).

    ``prm`` = (i_max, T_max, k_T, R_R, L_sigma, a22, p, T_s, delay compensation 1/0,
    k_p, k_i, k_t of the d, q and flux PIs, the flux PI's limits)."""
    (i_max, T_max, k_T, k_slip, L_sigma, a22, p, T_s, delay,
     kp_d, ki_d, kt_d, kp_q, ki_q, kt_q, kp_psi, ki_psi, kt_psi, psi_min, psi_max) = prm
    psi = math.hypot(psi_alpha, psi_beta)
    if oriented:
        c, s = c_or, s_or
    elif psi > 1e-3:
        c, s = psi_alpha / psi, psi_beta / psi
    else:
        c, s = 1.0, 0.0
    theta = math.atan2(s, c)
    i_d = c * i_alpha + s * i_beta
    i_q = -s * i_alpha + c * i_beta
    # flux loop -> i_d reference
    i_d_ref, I_psi = pi_step(psi_ref - psi, 0.0, I_psi, kp_psi, ki_psi, kt_psi, psi_min, psi_max, T_s)
    if i_d_ref < 0.0:
        i_d_ref = 0.0
    # speed loop -> torque -> i_q reference, limited by what the current limit leaves
    psi_for_torque = psi if psi > 0.1 * psi_ref else max(0.1 * psi_ref, 1e-3)
    i_q_lim = math.sqrt(max(i_max * i_max - i_d_ref * i_d_ref, 0.0))
    T_lim = k_T * psi_for_torque * i_q_lim
    T_lim_w = T_lim if T_lim < T_max else T_max
    if speed_loop:
        T_e_ref, I_w = pi_step(w_m_ref - w_m, 0.0, I_w, kp_w, ki_w, kt_w, -T_lim_w, T_lim_w, T_s)
    else:
        I_w = 0.0
        T_e_ref = 0.0
    i_q_ref = T_e_ref / (k_T * psi_for_torque)
    # current loops with decoupling feed-forward and the voltage limit (d-axis priority)
    w = p * w_m
    omega_s = w + k_slip * i_q / psi_for_torque
    u_max = u_dc * _INV_SQRT3
    u_d, I_d = pi_step(i_d_ref - i_d, -omega_s * L_sigma * i_q - a22 * psi, I_d, kp_d, ki_d, kt_d,
                       -u_max, u_max, T_s)
    u_q_max = math.sqrt(max(u_max * u_max - u_d * u_d, 0.0))
    u_q, I_q = pi_step(i_q_ref - i_q, omega_s * L_sigma * i_d + w * psi, I_q, kp_q, ki_q, kt_q,
                       -u_q_max, u_q_max, T_s)
    if delay != 0.0:
        dth = 1.5 * omega_s * T_s
        cd, sd = math.cos(dth), math.sin(dth)
        c, s = c * cd - s * sd, s * cd + c * sd
    return (c * u_d - s * u_q, s * u_d + c * u_q, theta, i_d, i_q, i_d_ref, i_q_ref, T_e_ref,
            omega_s, T_lim_w, u_max, u_q_max, I_d, I_q, I_psi, I_w)
