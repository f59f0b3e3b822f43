"""The coefficients of the induction motor's model, as plain functions of its parameters.

One place for the formulas that the bench's motor (``host/``) and the firmware's model of it
(``firmware_model/``) both need; docs/notation.md has the symbols. The rig's model is the
inverse-Gamma model (R_s, L_sigma, L_M, R_R, p, J, F; docs/notation.md, the model), which is the ECKF
paper's (Alonge et al. 2014, eqs. 1-8) with L_e = L_sigma and L_s - L_e = L_M::

    di_s/dt   = -a11 i_s + f1 (a22 - j w) psi_R + f1 u_s            (1)-(2)
    dpsi_R/dt =  a21 i_s - (a22 - j w) psi_R                         (3)-(4)
    T_e       =  1.5 p Im(conj(psi_R) i_s)                           (5)

Each function evaluates its formula exactly as written here (the order of the operations
is part of the contract: the rig's runs are compared bit for bit).
"""

from __future__ import annotations

import math
from typing import NamedTuple


# -- the inverse-Gamma model's derived quantities ---------------------------------------------
def stator_inductance(L_sigma: float, L_M: float) -> float:
    """L_s = L_sigma + L_M = L_e + (L_s - L_e) (H)."""
    return L_sigma + L_M


def rotor_time_constant(L_M: float, R_R: float) -> float:
    """tau_r = L_M/R_R = L_r/R_r (s)."""
    return L_M / R_R


def leakage_factor(L_sigma: float, L_M: float) -> float:
    """sigma = L_sigma/L_s = L_e/L_s."""
    return L_sigma / (L_sigma + L_M)


def a11(R_s: float, R_R: float, L_sigma: float) -> float:
    """a11 = (R_s + (L_s - L_e)/tau_r)/L_e = (R_s + R_R)/L_sigma (1/s), eq. (1)."""
    return (R_s + R_R) / L_sigma


def a21(R_R: float) -> float:
    """a21 = (L_s - L_e)/tau_r = R_R (ohm), eq. (3)."""
    return R_R


def a22(R_R: float, L_M: float) -> float:
    """a22 = 1/tau_r = R_R/L_M (1/s), eq. (3)."""
    return R_R / L_M


def f1(L_sigma: float) -> float:
    """f1 = 1/L_e = 1/L_sigma (1/H), eq. (1)."""
    return 1.0 / L_sigma


def torque_constant(p: int) -> float:
    """1.5 p: T_e = 1.5 p (psi_alpha i_beta - psi_beta i_alpha), eq. (5) (amplitude-invariant
    Clarke transform)."""
    return 1.5 * p


# -- the ECKF paper's Euler discretization --------------------------------------------------------
class EulerCoefficients(NamedTuple):
    """The forward-Euler model at the sample period T_s, eqs. (21)-(23) of the ECKF paper:
    x1(k+1) = a11t x1 + f1t (a22 - j x3) x2 + f1t u,  x2(k+1) = a21t x1 + (1 - T_s (a22 - j x3)) x2."""

    a11t: float     # a~11 = 1 - a11 T_s
    f1t: float      # f~1 = f1 T_s
    a22: float
    a21t: float     # a~21 = a21 T_s
    T_s: float


def euler_coefficients(a11: float, f1: float, a22: float, a21: float, T_s: float) -> EulerCoefficients:
    """(a~11, f~1, a22, a~21, T_s) of eqs. (21)-(23)."""
    return EulerCoefficients(1.0 - a11 * T_s, f1 * T_s, a22, a21 * T_s, T_s)


def rotor_flux_step(a22: float, L_M: float, T_s: float) -> tuple[float, float]:
    """(e, g) of the rotor model (3) in rotor coordinates discretized exactly for a current
    held over the sample: psi^r(k+1) = e psi^r(k) + g i^r(k), e = exp(-a22 T_s),
    g = (1 - e) L_M (a21/a22 = L_M)."""
    e = math.exp(-a22 * T_s)
    return e, (1.0 - e) * L_M


# -- the other forms of the model ---------------------------------------------------------------
def from_eckf_form(L_s: float, L_e: float, tau_r: float) -> tuple[float, float, float]:
    """(L_sigma, L_M, R_R) from the ECKF paper's (L_s, L_e, tau_r): L_sigma = L_e,
    L_M = L_s - L_e, R_R = L_M/tau_r."""
    L_M = L_s - L_e
    return L_e, L_M, L_M / tau_r


def from_t_model(R_r: float, L_s: float, L_r: float, L_m: float) -> tuple[float, float, float]:
    """(L_sigma, L_M, R_R) from the T-model: L_sigma = L_s - L_m^2/L_r, L_M = L_m^2/L_r,
    R_R = (L_m/L_r)^2 R_r."""
    k_r = L_m / L_r
    L_M = L_m * k_r
    return L_s - L_M, L_M, k_r * k_r * R_r


def t_model_of(L_M: float, R_R: float, L_r: float) -> tuple[float, float]:
    """(L_m, R_r) of the T-model with rotor inductance L_r equivalent to the inverse-Gamma
    model: L_m = sqrt(L_M L_r), R_r = R_R (L_r/L_m)^2 (the leakage split L_r is free)."""
    L_m = math.sqrt(L_M * L_r)
    return L_m, R_R * (L_r / L_m) ** 2


class TModelCoefficients(NamedTuple):
    """The HGO paper's model (1) coefficients (Wang et al. 2016, Table I), T-model, L_r = L_s."""

    L_r: float      # = L_s
    L_m: float      # sqrt(L_M L_r)
    sigma: float    # (L_s L_r - L_m^2)/L_r = L_sigma
    alpha: float    # R_r/L_r = R_R/L_M
    beta: float     # L_m/(sigma L_r)
    gamma: float    # R_s/sigma + alpha beta L_m
    mu: float       # 3 p L_m/(2 J L_r)


def t_model_coefficients(R_s: float, L_sigma: float, L_M: float, R_R: float, p: int,
                         J: float) -> TModelCoefficients:
    """(L_r, L_m, sigma, alpha, beta, gamma, mu) of the HGO paper's model (1) from the
    inverse-Gamma parameters, with the T-model's L_r = L_s."""
    L_r = stator_inductance(L_sigma, L_M)
    L_m = t_model_of(L_M, R_R, L_r)[0]
    sigma = L_sigma
    alpha = a22(R_R, L_M)
    beta = L_m / (sigma * L_r)
    gamma = R_s / sigma + alpha * beta * L_m
    mu = 3.0 * p * L_m / (2.0 * J * L_r)
    return TModelCoefficients(L_r, L_m, sigma, alpha, beta, gamma, mu)
