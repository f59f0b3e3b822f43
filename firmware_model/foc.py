"""Direct field-oriented control: four PI loops (speed, flux, i_d, i_q) with decoupling.

The rotor-flux frame (d along the estimated scaled rotor flux psi_R) follows from the
inverse-Gamma model (docs/notation.md, the model) rotated by the flux angle theta (omega_s = dtheta/dt):

    L_sigma di/dt = -(R_s + R_R) i - j omega_s L_sigma i + (a22 - j omega) psi + u

so the current PIs get the decoupling feed-forward
    u_d,ff = -omega_s L_sigma i_q - a22 |psi|,   u_q,ff = omega_s L_sigma i_d + omega |psi|
with omega_s = omega + R_R i_q / |psi| (slip relation). Tuning by internal-model control
from the firmware's motor model: current loops k_p = alpha_c L_sigma, k_i = alpha_c (R_s+R_R);
flux loop on psi = R_R/(s + a22) i_d: k_p = alpha_psi/R_R, k_i = alpha_psi a22/R_R (a
first-order closed loop of bandwidth alpha_psi, no overshoot while unsaturated); speed loop
on J s + F: k_p = 2 zeta w_n J, k_i = w_n^2 J
(torque output, i_q = T_e/(1.5 p |psi|)). All loops have anti-windup (back-calculation);
the voltage is limited to the linear range |u| <= u_dc/sqrt(3) with d-axis priority, and
the current to i_max with d-axis priority. The output angle is advanced by 1.5 omega_s T_s
for the one-period computation delay plus the zero-order hold of the PWM; by (d + 0.5)
omega_s T_s when the duties take effect ``output_delay`` = d periods after their sample (a CAN
bus whose hot path does not fit the period, :mod:`dbc.budget`).
"""

from __future__ import annotations

from dataclasses import dataclass

from fastpath import kernel_for
from firmware_model.foc_kernel import FocParams, foc_step
from firmware_model.machine_model import MotorModel
from firmware_model.pi import PIController


@dataclass(frozen=True)
class FocConfig:
    """Controller tuning and limits (bandwidths in rad/s)."""

    alpha_c: float = 0.0          # current-loop bandwidth; 0 -> 0.2 * f_s (rad/s)
    alpha_psi: float = 30.0       # flux-loop bandwidth
    w_n_speed: float = 30.0       # speed-loop natural frequency
    zeta_speed: float = 1.0
    i_max: float = 6.0            # stator current limit, peak A
    T_max: float = 6.0            # torque limit, N m
    delay_compensation: bool = True
    output_delay: int = 1         # periods from the sample to the PWM update of its duties (1: the papers')


class FieldOrientedController:
    """The four PI loops. ``step`` returns the stator-voltage reference (alpha, beta)."""

    def __init__(self, model: MotorModel, T_s: float, cfg: FocConfig, kernel: str = "auto") -> None:
        self.T_s = T_s
        self.cfg = cfg
        self._kernel, self.kernel = kernel_for(foc_step, kernel)
        self.set_model(model)
        self.reset()
        if self.kernel == "numba":      # compile (or load from the cache) now, not in the loop
            self._kernel(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, True, False, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                         1.0, 1.0, 1.0, self._prm)

    def set_model(self, model: MotorModel) -> None:
        cfg, T_s = self.cfg, self.T_s
        self.model = model
        self.params = prm = FocParams.from_model(model, cfg, T_s)
        self.pi_d = PIController(prm.kp_d, prm.ki_d, T_s, -1e9, 1e9)
        self.pi_q = PIController(prm.kp_q, prm.ki_q, T_s, -1e9, 1e9)
        self.pi_psi = PIController(prm.kp_psi, prm.ki_psi, T_s, prm.i_d_ref_min, prm.i_d_ref_max)
        self.pi_w = PIController(2.0 * cfg.zeta_speed * cfg.w_n_speed * model.J,
                                 cfg.w_n_speed ** 2 * model.J, T_s, -cfg.T_max, cfg.T_max)
        self.k_slip = prm.R_R
        self.L_sigma = prm.L_sigma
        self.a22 = prm.a22
        self.k_T = prm.k_T
        self.p = model.p
        self._prm = tuple(prm)      # the kernel's argument: a plain tuple (FocParams' docstring)

    def reset(self) -> None:
        for pi in (self.pi_d, self.pi_q, self.pi_psi, self.pi_w):
            pi.reset()
        self.i_d = self.i_q = self.i_d_ref = self.i_q_ref = 0.0
        self.T_e_ref = 0.0
        self.theta = 0.0
        self.omega_s = 0.0

    def step(self, i_alpha: float, i_beta: float, psi_alpha: float, psi_beta: float,
             w_m: float, w_m_ref: float, psi_ref: float, u_dc: float,
             speed_loop: bool, orientation: tuple[float, float] | None = None) -> tuple[float, float]:
        """One sample (:func:`~firmware_model.foc_kernel.foc_step`). The frame is the flux
        vector's (direct FOC) unless ``orientation`` = (cos, sin) of an imposed field angle is
        given (indirect FOC, ``firmware_model.ifoc``)."""
        pd, pq, pp, pw = self.pi_d, self.pi_q, self.pi_psi, self.pi_w
        c, s = orientation if orientation is not None else (1.0, 0.0)
        # the kernel's result is a plain tuple (foc_step's docstring), unpacked here by name
        (u_alpha, u_beta, self.theta, self.i_d, self.i_q, self.i_d_ref, self.i_q_ref, self.T_e_ref,
         self.omega_s, T_lim, u_max, u_q_max, pd.I, pq.I, pp.I, pw.I) = self._kernel(
            i_alpha, i_beta, psi_alpha, psi_beta, w_m, w_m_ref, psi_ref, u_dc, speed_loop,
            orientation is not None, c, s, pd.I, pq.I, pp.I, pw.I, pw.k_p, pw.k_i, pw.k_t, self._prm)
        # the limits the loops ran with (state of the PI objects, as a PI step leaves them)
        if speed_loop:
            pw.u_max, pw.u_min = T_lim, -T_lim
        pd.u_max, pd.u_min = u_max, -u_max
        pq.u_max, pq.u_min = u_q_max, -u_q_max
        return u_alpha, u_beta
