"""Magnetic powder brake (the ECKF bench's load).

Two first-order lags in series, with datasheet-like figures for a 7.5 N m
brake: the coil current follows its command with the coil's L/R time
constant ``tau_coil`` (~60 ms), the torque follows k_T i_coil with the powder
magnetisation lag ``tau_torque`` (~140 ms); together about 0.2 s (the mean
delay tau_coil + tau_torque)::

    tau_coil   di_coil/dt  = T_cmd/k_T - i_coil
    tau_torque dT_brake/dt = k_T i_coil - T_brake

The pair is discretised exactly for a command held over each sample (ZOH),
so the samples equal the continuous step response
1 - (tau_c e^{-t/tau_c} - tau_t e^{-t/tau_t})/(tau_c - tau_t).
The torque-current curve is taken linear (no saturation, no hysteresis) and
static friction equals kinetic friction. The brake torque is independent of
speed and opposes motion: the motor model applies it as a Coulomb torque
with stiction.
"""

from __future__ import annotations

import math

I_COIL_RATED = 0.9
"""Default rated coil current (A) giving T_max, used when k_T is not given."""


class PowderBrake:
    """Powder brake stepped at T_s; ``step`` returns the Coulomb torque T_c.

    ``i_coil`` is in A (rated ``T_max/k_T``, default 0.9 A), ``T_brake`` in
    N m. ``T_drag`` is the brake's residual drag (bearings, seals, powder)
    that acts even unexcited.
    """

    def __init__(
        self,
        T_s: float,
        T_max: float = 7.5,
        tau_coil: float = 0.06,
        tau_torque: float = 0.14,
        T_drag: float = 0.04,
        k_T: float | None = None,
    ) -> None:
        if not (T_s > 0.0 and T_max > 0.0 and tau_coil > 0.0 and tau_torque > 0.0):
            raise ValueError("T_s, T_max, tau_coil, tau_torque must be positive")
        if T_drag < 0.0:
            raise ValueError("T_drag must be >= 0")
        self.T_s = T_s
        self.T_max = T_max
        self.tau_coil = tau_coil
        self.tau_torque = tau_torque
        self.T_drag = T_drag
        self.k_T = T_max / I_COIL_RATED if k_T is None else k_T
        if not self.k_T > 0.0:
            raise ValueError("k_T must be positive")
        self.i_coil_rated = T_max / self.k_T
        e1 = math.exp(-T_s / tau_coil)
        e2 = math.exp(-T_s / tau_torque)
        if abs(tau_coil - tau_torque) > 1e-9 * tau_torque:
            g = tau_coil * (e1 - e2) / (tau_coil - tau_torque)
        else:  # equal time constants: the limit (T_s/tau) exp(-T_s/tau)
            g = T_s / tau_torque * e2
        # i' = e1 i + (1-e1) i_cmd ; T' = g k_T i + e2 T + (1-e2-g) k_T i_cmd
        self._e1 = e1
        self._e2 = e2
        self._gk = g * self.k_T
        self._b1 = (1.0 - e1) / self.k_T       # per N m of command
        self._b2 = 1.0 - e2 - g
        self.reset()

    def reset(self) -> None:
        """De-energise: i_coil = 0, T_brake = 0."""
        self.i_coil = 0.0
        self.T_brake = 0.0

    @property
    def T_c(self) -> float:
        """Coulomb torque magnitude now: T_drag + T_brake (N m)."""
        return self.T_drag + self.T_brake

    def step(self, T_cmd: float) -> float:
        """Advance one T_s with T_cmd (N m, clamped to [0, T_max]) held; return T_c."""
        T_max = self.T_max
        T_cmd = 0.0 if T_cmd < 0.0 else (T_max if T_cmd > T_max else T_cmd)
        i0 = self.i_coil
        self.i_coil = self._e1 * i0 + self._b1 * T_cmd
        T = self._gk * i0 + self._e2 * self.T_brake + self._b2 * T_cmd
        self.T_brake = 0.0 if T < 0.0 else T
        return self.T_drag + self.T_brake
