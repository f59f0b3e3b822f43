"""Induction-motor parameter sets in the inverse-Gamma form.

Notation (docs/notation.md, the model): the inverse-Gamma model has the stator leakage
``L_sigma`` (= the ECKF paper's ``L_e = sigma L_s``), the magnetising
inductance ``L_M`` and the rotor resistance ``R_R``; its rotor flux is the
ECKF's "scaled rotor flux" ``psi_R = (L_m/L_r) Phi_r``. With the T-model
(``R_r, L_s, L_r, L_m``)::

    L_sigma = L_s - L_m**2/L_r,  L_M = L_m**2/L_r,  R_R = (L_m/L_r)**2 R_r

and with the ECKF form (``R_s, L_s, L_e, tau_r``)::

    L_sigma = L_e,  L_M = L_s - L_e,  R_R = L_M/tau_r   (tau_r = L_r/R_r)

The model coefficients (ECKF paper eq. 1-5, docs/notation.md, the model)::

    a11 = (R_s + R_R)/L_sigma,  a21 = R_R,  a22 = R_R/L_M,  f1 = 1/L_sigma

The formulas are :mod:`induction_motor.coefficients`' (the firmware's model uses the same).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from induction_motor import coefficients as co

_SCALABLE = ("R_s", "L_sigma", "L_M", "R_R", "J", "F")


@dataclass(frozen=True)
class MotorParams:
    """Inverse-Gamma induction-motor parameters plus rated data.

    R_s, R_R in ohm; L_sigma, L_M in H; p pole pairs; J in kg m^2; F in
    N m s (viscous friction, per mechanical rad/s); psi_R_rated in Wb
    (inverse-Gamma rotor flux amplitude); w_m_rated in mechanical rad/s;
    T_rated in N m; source: where the numbers come from.
    """

    name: str
    R_s: float
    L_sigma: float
    L_M: float
    R_R: float
    p: int
    J: float
    F: float
    psi_R_rated: float
    w_m_rated: float
    T_rated: float
    source: str = ""

    def __post_init__(self) -> None:
        for field in ("R_s", "L_sigma", "L_M", "R_R", "J"):
            value = getattr(self, field)
            if not (value > 0.0 and math.isfinite(value)):
                raise ValueError(f"{field} must be positive and finite, got {value}")
        if not (self.F >= 0.0 and math.isfinite(self.F)):
            raise ValueError(f"F must be >= 0, got {self.F}")
        if not isinstance(self.p, int) or self.p < 1:
            raise ValueError(f"p must be a positive int, got {self.p!r}")

    # -- derived quantities -------------------------------------------------
    @property
    def L_s(self) -> float:
        """Stator inductance L_s = L_sigma + L_M (H)."""
        return co.stator_inductance(self.L_sigma, self.L_M)

    @property
    def L_e(self) -> float:
        """The ECKF paper's stator equivalent inductance L_e = L_sigma (H)."""
        return self.L_sigma

    @property
    def sigma(self) -> float:
        """Leakage factor sigma = L_sigma/L_s."""
        return co.leakage_factor(self.L_sigma, self.L_M)

    @property
    def tau_r(self) -> float:
        """Rotor time constant tau_r = L_M/R_R = L_r/R_r (s)."""
        return co.rotor_time_constant(self.L_M, self.R_R)

    @property
    def a11(self) -> float:
        """a11 = (R_s + R_R)/L_sigma = (R_s + (L_s - L_e)/tau_r)/L_e (1/s)."""
        return co.a11(self.R_s, self.R_R, self.L_sigma)

    @property
    def a21(self) -> float:
        """a21 = R_R = (L_s - L_e)/tau_r (ohm)."""
        return co.a21(self.R_R)

    @property
    def a22(self) -> float:
        """a22 = R_R/L_M = 1/tau_r (1/s)."""
        return co.a22(self.R_R, self.L_M)

    @property
    def f1(self) -> float:
        """f1 = 1/L_sigma = 1/L_e (1/H)."""
        return co.f1(self.L_sigma)

    @property
    def w_rated(self) -> float:
        """Rated electrical speed p*w_m_rated (el. rad/s)."""
        return self.p * self.w_m_rated

    # -- conversions ----------------------------------------------------------
    @classmethod
    def from_eckf(
        cls,
        name: str,
        R_s: float,
        L_s: float,
        L_e: float,
        tau_r: float,
        *,
        p: int,
        J: float,
        F: float,
        psi_R_rated: float,
        w_m_rated: float,
        T_rated: float,
        source: str = "",
    ) -> MotorParams:
        """From the ECKF paper's form: L_sigma = L_e, L_M = L_s - L_e, R_R = L_M/tau_r."""
        L_sigma, L_M, R_R = co.from_eckf_form(L_s, L_e, tau_r)
        return cls(name, R_s, L_sigma, L_M, R_R, p, J, F,
                   psi_R_rated, w_m_rated, T_rated, source)

    @classmethod
    def from_t_model(
        cls,
        name: str,
        R_s: float,
        R_r: float,
        L_s: float,
        L_r: float,
        L_m: float,
        *,
        p: int,
        J: float,
        F: float,
        psi_R_rated: float,
        w_m_rated: float,
        T_rated: float,
        source: str = "",
    ) -> MotorParams:
        """From the T-model: L_sigma = L_s - L_m^2/L_r, L_M = L_m^2/L_r, R_R = (L_m/L_r)^2 R_r.

        ``psi_R_rated`` is the inverse-Gamma flux (L_m/L_r) Phi_r, not Phi_r.
        """
        if not (0.0 < L_m <= min(L_s, L_r)):
            raise ValueError("need 0 < L_m <= min(L_s, L_r)")
        L_sigma, L_M, R_R = co.from_t_model(R_r, L_s, L_r, L_m)
        return cls(name, R_s, L_sigma, L_M, R_R, p, J, F,
                   psi_R_rated, w_m_rated, T_rated, source)

    def to_t_model(self, L_r: float | None = None) -> dict[str, float]:
        """An equivalent T-model {R_s, R_r, L_s, L_r, L_m}.

        The T-model is not unique (one degree of freedom, the leakage split):
        give ``L_r``, or by default L_r = L_s (equal stator and rotor leakage
        inductances). Requires L_M <= L_r <= L_s^2/L_M. Then
        L_m = sqrt(L_M L_r), R_r = R_R (L_r/L_m)^2.
        """
        L_s = self.L_s
        if L_r is None:
            L_r = L_s
        if not (self.L_M <= L_r <= L_s * L_s / self.L_M):
            raise ValueError("L_r must lie in [L_M, L_s^2/L_M] for non-negative leakages")
        L_m, R_r = co.t_model_of(self.L_M, self.R_R, L_r)
        return {"R_s": self.R_s, "R_r": R_r, "L_s": L_s, "L_r": L_r, "L_m": L_m}

    def to_eckf(self) -> dict[str, float]:
        """The ECKF paper's form {R_s, L_s, L_e, tau_r}."""
        return {"R_s": self.R_s, "L_s": self.L_s, "L_e": self.L_sigma,
                "tau_r": self.tau_r}

    def with_changes(self, **changes: object) -> MotorParams:
        """A copy with some fields replaced (dataclasses.replace)."""
        return dataclasses.replace(self, **changes)  # type: ignore[arg-type]

    def detuned(self, factors: dict[str, float]) -> MotorParams:
        """A copy with fields multiplied, e.g. ``{"R_s": 1.5, "R_R": 3.0}``.

        Allowed keys: R_s, L_sigma, L_M, R_R, J, F. The name gets a suffix
        such as ``alonge2014[R_s*1.5]``.
        """
        unknown = set(factors) - set(_SCALABLE)
        if unknown:
            raise KeyError(f"cannot detune {sorted(unknown)}; allowed: {_SCALABLE}")
        changes: dict[str, object] = {k: getattr(self, k) * f for k, f in factors.items()}
        tag = ",".join(f"{k}*{f:g}" for k, f in factors.items())
        changes["name"] = f"{self.name}[{tag}]" if tag else self.name
        return dataclasses.replace(self, **changes)  # type: ignore[arg-type]


def _alonge2014() -> MotorParams:
    return MotorParams.from_eckf(
        "alonge2014", R_s=15.6808, L_s=0.5236, L_e=4.30e-2, tau_r=6.69e-2,
        p=2, J=5.6e-3, F=2.3e-3,
        psi_R_rated=1.0, w_m_rated=150.0, T_rated=3.0,
        source=(
            "Alonge, D'Ippolito, Fagiolini, Sferlazza (2014), Extended complex "
            "Kalman filter for sensorless control of an induction motor, Sec. 6 "
            "(0.75 kW motor). Rated speed 150 rad/s read as mechanical (rig "
            "decision: the paper's Table 1 says el rad/s); rated flux 1 Wb, "
            "rated load 3 N m from the paper's tests."
        ),
    )


_WANG_T = {"R_s": 11.05, "R_r": 6.11, "L_s": 0.3165, "L_r": 0.3165, "L_m": 0.2939}
_WANG_PHI_R = 0.6  # assumed rated rotor flux amplitude Phi_r (Wb, T-model)


def _wang2016() -> MotorParams:
    t = _WANG_T
    return MotorParams.from_t_model(
        "wang2016", t["R_s"], t["R_r"], t["L_s"], t["L_r"], t["L_m"],
        p=2, J=1.2e-3, F=5e-4,
        psi_R_rated=_WANG_PHI_R * t["L_m"] / t["L_r"],
        w_m_rated=150.0, T_rated=1.0,
        source=(
            "Wang, Zhou, Bortoff, Satake, Furutani (2016), high-gain observer "
            "testbed, Marathon motor: R_s, R_r, L_s = L_r, L_m, J from the "
            "paper. ASSUMPTIONS (not in the paper): p = 2; F = 5e-4 N m s (no "
            "load mounted); rated Phi_r = 0.6 Wb (psi_R = 0.6 L_m/L_r); rated "
            "speed 150 mech rad/s (the experiments run at 30-70 rad/s); rated "
            "torque 1.0 N m."
        ),
    )


MOTOR_SETS: dict[str, MotorParams] = {
    m.name: m for m in (_alonge2014(), _wang2016())
}
"""Named motor sets: "alonge2014" (ECKF bench), "wang2016" (HGO bench; p, F
and the rated data are assumptions, see its ``source``)."""


def get_motor(name: str) -> MotorParams:
    """The motor set called ``name``; KeyError lists the known names."""
    try:
        return MOTOR_SETS[name]
    except KeyError:
        raise KeyError(
            f"unknown motor set {name!r}; known: {', '.join(sorted(MOTOR_SETS))}"
        ) from None
