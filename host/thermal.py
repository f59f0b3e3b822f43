"""Stator and rotor winding temperatures: two first-order thermal masses heated by copper losses.

Each winding (x = s, r) is one thermal mass C_th,x (J/K) behind one thermal resistance
R_th,x (K/W) to the ambient T_amb::

    C_th,x dT_x/dt = P_x - (T_x - T_amb)/R_th,x                          (T1)

discretised exactly for losses held over a step (T_x -> T_inf + (T_x - T_inf) e^{-h/tau},
T_inf = T_amb + P_x R_th,x, tau = R_th,x C_th,x), so the steady state is T_amb + P R_th
exactly. The resistances follow the temperature linearly::

    R_x(T_x) = R_x(T_ref) (1 + alpha_x (T_x - T_ref))                    (T2)

with alpha = 3.93e-3 1/K, copper's coefficient at 20 degC (IEC 60028); a die-cast aluminium
cage has 4.0e-3 (set ``alpha_rotor``). The motor set's R_s and R_R hold at ``T_ref``. The
stator and rotor are not coupled to each other (one node each): a stated simplification;
their time constants are minutes, so over the papers' seconds-long runs what matters is the
temperature the run starts at (a motor warm from earlier running), which ``T_stator_init``
and ``T_rotor_init`` set.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

ALPHA_COPPER = 3.93e-3
"""Temperature coefficient of copper's resistance at 20 degC, 1/K (IEC 60028)."""


@dataclass(frozen=True)
class ThermalSpec:
    """[bench.thermal]: off by default. Figures for a 0.75 kW TEFC motor: a stator winding
    that rises ~80 K over the ~160 W of rated copper loss (R_th 0.5 K/W) with a ~20 min time
    constant (C_th 2400 J/K); the rotor cage alike, faster (R_th 0.4 K/W, C_th 1500 J/K)."""

    enabled: bool = False
    T_ambient: float = 20.0
    T_ref: float = 20.0
    T_stator_init: float = 20.0
    T_rotor_init: float = 20.0
    R_th_stator: float = 0.5
    C_th_stator: float = 2400.0
    R_th_rotor: float = 0.4
    C_th_rotor: float = 1500.0
    alpha_stator: float = ALPHA_COPPER
    alpha_rotor: float = ALPHA_COPPER

    def __post_init__(self) -> None:
        for name in ("R_th_stator", "C_th_stator", "R_th_rotor", "C_th_rotor"):
            value = getattr(self, name)
            if not (value > 0.0 and math.isfinite(value)):
                raise ValueError(f"thermal.{name} must be > 0, got {value}")
        for name in ("alpha_stator", "alpha_rotor"):
            if not 0.0 <= getattr(self, name) < 0.1:
                raise ValueError(f"thermal.{name} must be in [0, 0.1) 1/K, got {getattr(self, name)}")


class ThermalModel:
    """(T1)-(T2) for the stator and the rotor; ``step`` takes the mean copper losses of an
    interval and returns the resistance factors R_x(T_x)/R_x(T_ref)."""

    def __init__(self, spec: ThermalSpec) -> None:
        self.spec = spec
        self.T_stator = spec.T_stator_init
        self.T_rotor = spec.T_rotor_init

    @property
    def factors(self) -> tuple[float, float]:
        """(R_s(T_s)/R_s(T_ref), R_R(T_r)/R_R(T_ref)) (T2)."""
        s = self.spec
        return (1.0 + s.alpha_stator * (self.T_stator - s.T_ref),
                1.0 + s.alpha_rotor * (self.T_rotor - s.T_ref))

    def steady_state(self, P_stator: float, P_rotor: float) -> tuple[float, float]:
        """The temperatures (T1) settles at under constant losses (W)."""
        s = self.spec
        return s.T_ambient + P_stator * s.R_th_stator, s.T_ambient + P_rotor * s.R_th_rotor

    def step(self, h: float, P_stator: float, P_rotor: float) -> tuple[float, float]:
        """Advance (T1) by h (s) with the losses (W) held; return the factors (T2)."""
        s = self.spec
        Ts_inf, Tr_inf = self.steady_state(P_stator, P_rotor)
        self.T_stator = Ts_inf + (self.T_stator - Ts_inf) * math.exp(-h / (s.R_th_stator * s.C_th_stator))
        self.T_rotor = Tr_inf + (self.T_rotor - Tr_inf) * math.exp(-h / (s.R_th_rotor * s.C_th_rotor))
        return self.factors
