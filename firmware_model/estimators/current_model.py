"""Current-model rotor-flux observer on the encoder angle (open loop, sensored)."""

from __future__ import annotations

import cmath

from firmware_model.machine_model import MotorModel
from induction_motor.coefficients import rotor_flux_step


class CurrentModelObserver:
    """The current model in rotor coordinates, on the measured shaft angle.

    In the stationary frame dpsi_R/dt = a21 i_s - (a22 - j w) psi_R (docs/notation.md, the model;
    Alonge et al. eq. 7). In rotor coordinates (angle theta = p theta_m) the speed term
    drops out: dpsi^r/dt = a21 i^r - a22 psi^r, with i^r = i_s e^{-j theta}. Discretized
    exactly for i^r constant over the sample:
        psi^r(k+1) = e^{-a22 T_s} psi^r(k) + (1 - e^{-a22 T_s}) L_M i^r(k)    (a21/a22 = L_M)
    and psi_R(k) = psi^r(k) e^{j theta(k)}. Using the encoder angle rather than the filtered
    speed avoids the speed filter's lag during accelerations (the angle is exact to the
    encoder's quantization, 2 pi / 8192 rad for 2048 lines x4). Its speed estimate is the
    measured speed. Outputs of sample k are the flux at t_k (before the update with i_s(k)).
    """

    name = "current_model"
    uses_speed_sensor = True

    def __init__(self, model: MotorModel, T_s: float) -> None:
        self.T_s = T_s
        self.set_model(model)
        self.reset()

    def set_model(self, model: MotorModel) -> None:
        self.model = model
        self.p = model.p
        self.e, self.g = rotor_flux_step(model.a22, model.L_M, self.T_s)

    def reset(self) -> None:
        self.psi_r = 0j
        self.psi_alpha = 0.0
        self.psi_beta = 0.0
        self.w_m_hat = 0.0

    def step(self, i_alpha: float, i_beta: float, u_alpha: float, u_beta: float,
             w_m_meas: float, theta_m_meas: float) -> None:
        rot = cmath.exp(1j * (self.p * theta_m_meas))
        psi = self.psi_r * rot
        self.psi_alpha = psi.real
        self.psi_beta = psi.imag
        self.w_m_hat = w_m_meas
        self.psi_r = self.e * self.psi_r + self.g * (complex(i_alpha, i_beta) / rot)
