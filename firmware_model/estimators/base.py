"""The estimator plug-in interface.

An estimator is a plain object stepped once per sample with numbers (no I/O, no clock):

    step(i_alpha, i_beta, u_alpha, u_beta, w_m_meas, theta_m_meas) -> None

with the stator currents sampled at t_k, the stator voltage that the inverter applies over
[t_k, t_k+1] (known at k because of the computation delay: it is the command of sample k-d,
d = 1 with the papers' one-period delay, 2 where the bus takes longer than a period
(``[target] output_delay``); reconstructed from the duties and the measured DC link), and the encoder speed
and shaft angle (used only by estimators that need them, e.g. the current model; a
sensorless estimator must ignore them). After ``step`` it exposes
its estimates of sample k: ``w_m_hat`` (mechanical rad/s), ``psi_alpha``, ``psi_beta``
(scaled rotor flux psi_R, Wb), and ``uses_speed_sensor``; optionally ``innovation``, the
magnitude of measured minus predicted stator current (A), which the target's protection
watches for divergence.
"""

from __future__ import annotations

from typing import Any, Protocol

from firmware_model.machine_model import MotorModel


class Estimator(Protocol):
    name: str
    uses_speed_sensor: bool
    w_m_hat: float
    psi_alpha: float
    psi_beta: float

    def reset(self) -> None: ...

    def step(self, i_alpha: float, i_beta: float, u_alpha: float, u_beta: float,
             w_m_meas: float, theta_m_meas: float) -> None: ...

    def set_model(self, model: MotorModel) -> None: ...


class EstimatorFactory(Protocol):
    def __call__(self, model: MotorModel, T_s: float, **options: Any) -> Estimator: ...
