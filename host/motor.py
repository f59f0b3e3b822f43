"""Induction motor: inverse-Gamma model in the stationary frame.

Space vectors (amplitude-invariant Clarke), docs/notation.md, the model::

    di_s/dt   = -a11 i_s + f1 (a22 - j w) psi_R + f1 u_s            (M1)
    dpsi_R/dt =  a21 i_s - (a22 - j w) psi_R                         (M2)
    T_e       = 1.5 p Im(conj(psi_R) i_s)                            (M3)
    J dw_m/dt = T_e - F w_m - T_L - T_c sgn(w_m),  dtheta_m/dt = w_m (M4)

(M1)-(M3) are the ECKF paper's (1)-(5) (:mod:`induction_motor.coefficients` numbers them as the
paper does); (M4) is the paper's mechanics with the load and the brake of this bench.

with w = p w_m. ``T_L`` is an active (signed) load torque, ``T_c >= 0`` the
magnitude of a passive Coulomb torque (powder brake + drag) with stiction:
static and kinetic levels are equal, handled Karnopp-style (a shaft at rest
stays exactly at rest while |T_e - T_L| <= T_c).

Integration: classical RK4 over ``n_sub`` substeps of T_s/n_sub with u_s held
(zero-order hold). With an imposed speed (``w_m_fixed``) the electrical
system (M1)-(M2) is linear time-invariant, so it is discretised exactly (ZOH
matrix exponential, computed once) instead.
"""

from __future__ import annotations

import cmath
import math

from fastpath import kernel_for
from host.motor_kernel import MotorCoefficients, motor_step
from host.motor_params import MotorParams
from induction_motor.coefficients import torque_constant


def _expm(m: list[list[complex]]) -> list[list[complex]]:
    """Matrix exponential of a small complex matrix (scaling, Taylor, squaring).

    Set-up only (not the hot path). Scaled to inf-norm <= 0.5, where the
    truncated Taylor series converges to machine precision.
    """
    n = len(m)
    norm = max(sum(abs(x) for x in row) for row in m)
    s = 0
    while norm > 0.5:
        norm *= 0.5
        s += 1
    scale = 0.5**s
    a = [[x * scale for x in row] for row in m]
    result = [[complex(r == c) for c in range(n)] for r in range(n)]
    term = [row[:] for row in result]
    for k in range(1, 40):
        term = [[sum(term[r][q] * a[q][c] for q in range(n)) / k for c in range(n)]
                for r in range(n)]
        biggest = 0.0
        for r in range(n):
            for c in range(n):
                result[r][c] += term[r][c]
                biggest = max(biggest, abs(term[r][c]))
        if biggest < 1e-18:
            break
    for _ in range(s):
        result = [[sum(result[r][q] * result[q][c] for q in range(n)) for c in range(n)]
                  for r in range(n)]
    return result


class InductionMotor:
    """Induction motor plant stepped at the sample time T_s.

    State: ``i_s``, ``psi_R`` (complex, A and Wb), ``w_m`` (mech rad/s),
    ``theta_m`` (rad, unwrapped). ``w_m_fixed`` (settable) imposes the speed
    like a speed-controlled dynamometer; ``None`` gives free mechanics (M4).
    """

    def __init__(
        self,
        params: MotorParams,
        T_s: float,
        n_sub: int = 1,
        w_m_fixed: float | None = None,
        kernel: str = "auto",
    ) -> None:
        if not T_s > 0.0:
            raise ValueError(f"T_s must be positive, got {T_s}")
        if not isinstance(n_sub, int) or n_sub < 1:
            raise ValueError(f"n_sub must be an int >= 1, got {n_sub!r}")
        self.T_s = T_s
        self.n_sub = n_sub
        self._h = T_s / n_sub
        # RK4 with the stick-slip logic: host.motor_kernel, compiled with the fast extra.
        self._kernel, self.kernel = kernel_for(motor_step, kernel)
        self.i_s = 0j
        self.psi_R = 0j
        self.w_m = 0.0
        self.theta_m = 0.0
        self._w_m_fixed = w_m_fixed
        self.set_params(params)
        self.reset()
        if self.kernel == "numba":      # compile (or load from the cache) now, not in the loop
            self._kernel(0j, 0j, 0.0, 0.0, 0j, 0.0, 1.0, self._prm, self._cT, 1, self._h)

    # -- configuration --------------------------------------------------------
    def set_params(self, params: MotorParams) -> None:
        """Set (possibly changed) parameters; keeps the state."""
        self.params = params
        self.coefficients = c = MotorCoefficients.from_params(params)
        self._p = c.p
        self._cT = torque_constant(params.p)      # T_e = cT Im(conj(psi) i)   (M3)
        # the kernel's argument: a plain tuple (a NamedTuple costs numba's dispatch ~2.5 us a call)
        self._prm = tuple(c)
        self._update_fixed()

    @property
    def w_m_fixed(self) -> float | None:
        """Imposed mechanical speed (rad/s), or None for free mechanics."""
        return self._w_m_fixed

    @w_m_fixed.setter
    def w_m_fixed(self, value: float | None) -> None:
        self._w_m_fixed = value
        self._update_fixed()
        if value is not None:
            self.w_m = float(value)

    def _update_fixed(self) -> None:
        """Exact ZOH discretisation of (M1)-(M2) at the imposed speed."""
        w = self._w_m_fixed
        if w is None:
            return
        h = self.T_s
        c = self.coefficients
        b = complex(c.a22, -self._p * w)
        f1 = c.f1
        e = _expm([[-c.a11 * h, f1 * b * h, f1 * h],
                   [c.a21 * h, -b * h, 0j],
                   [0j, 0j, 0j]])
        self._P11, self._P12, self._G1 = e[0]
        self._P21, self._P22, self._G2 = e[1][0], e[1][1], e[1][2]
        self._dtheta_fixed = w * h
        self._open_fixed = cmath.exp(-b * h)   # flux decay with i_s = 0

    def reset(
        self,
        i_s: complex = 0j,
        psi_R: complex = 0j,
        w_m: float = 0.0,
        theta_m: float = 0.0,
    ) -> None:
        """Set the state (default: de-energised, at rest; w_m_fixed wins)."""
        self.i_s = complex(i_s)
        self.psi_R = complex(psi_R)
        self.w_m = float(w_m) if self._w_m_fixed is None else float(self._w_m_fixed)
        self.theta_m = float(theta_m)

    # -- outputs --------------------------------------------------------------
    @property
    def T_e(self) -> float:
        """Electromagnetic torque (M3): 1.5 p (psi_a i_b - psi_b i_a), N m."""
        ps = self.psi_R
        i = self.i_s
        return self._cT * (ps.real * i.imag - ps.imag * i.real)

    @property
    def w(self) -> float:
        """Electrical speed p w_m (rad/s)."""
        return self._p * self.w_m

    def coulomb_torque(self, T_L: float, T_c: float) -> float:
        """Signed Coulomb torque the shaft transmits now (what a brake's torque
        sensor reads): +-T_c when slipping, the holding torque T_e - T_L
        (clamped to +-T_c) at rest."""
        w = self.w_m
        if w > 0.0:
            return T_c
        if w < 0.0:
            return -T_c
        net = self.T_e - T_L
        return min(max(net, -T_c), T_c)

    def derivatives(
        self,
        i_s: complex,
        psi_R: complex,
        w_m: float,
        u_s: complex,
        T_L: float,
        T_c: float = 0.0,
    ) -> tuple[complex, complex, float, float]:
        """Right-hand side (M1), (M2), (M4): (di_s, dpsi_R, dw_m, dtheta_m).

        The Coulomb term uses sgn(w_m) with sgn(0) = 0 (no stiction logic).
        """
        c = self.coefficients
        b = complex(c.a22, -self._p * w_m)
        di = -c.a11 * i_s + c.f1 * (b * psi_R + u_s)
        dpsi = c.a21 * i_s - b * psi_R
        T_e = self._cT * (psi_R.real * i_s.imag - psi_R.imag * i_s.real)
        sgn = (w_m > 0.0) - (w_m < 0.0)
        dw = (T_e - self.params.F * w_m - T_L - sgn * T_c) * c.invJ
        return di, dpsi, dw, w_m

    # -- integration ----------------------------------------------------------
    def step(self, u_s: complex, T_L: float = 0.0, T_c: float = 0.0) -> None:
        """Advance one T_s with u_s held (ZOH, the averaged inverter output)."""
        if self._w_m_fixed is not None:
            i0 = self.i_s
            ps0 = self.psi_R
            self.i_s = self._P11 * i0 + self._P12 * ps0 + self._G1 * u_s
            self.psi_R = self._P21 * i0 + self._P22 * ps0 + self._G2 * u_s
            self.theta_m += self._dtheta_fixed
            return
        self.i_s, self.psi_R, self.w_m, self.theta_m = self._kernel(
            self.i_s, self.psi_R, self.w_m, self.theta_m, u_s, T_L, T_c, self._prm, self._cT,
            self.n_sub, self._h)

    # -- inverter gates off ---------------------------------------------------
    def step_open(self, T_L: float = 0.0, T_c: float = 0.0) -> None:
        """Advance one T_s with the inverter gates off (stator open, i_s = 0).

        Then T_e = 0, the mechanics (M4) coast with constant forcing and are
        solved in closed form (with the stick-slip logic), and (M2) gives
        exactly psi_R(t) = psi_R(0) exp(-a22 t + j p (theta_m(t) - theta_m(0))).
        """
        self.i_s = 0j
        if self._w_m_fixed is not None:
            self.psi_R *= self._open_fixed
            self.theta_m += self._dtheta_fixed
            return
        th0 = self.theta_m
        h = self.T_s
        w0 = self.w_m
        if T_c <= 0.0:
            self._coast(h, T_L)
        elif w0 == 0.0:
            self._coast_from_rest(h, T_L, T_c)
        else:
            s = 1.0 if w0 > 0.0 else -1.0
            c = T_L + s * T_c              # constant decelerating torque (sign s)
            F = self.params.F
            t_stop = math.inf
            if F > 0.0:
                ratio = (c / F) / (w0 + c / F)   # exp(-F t_stop / J)
                if 0.0 < ratio <= 1.0:
                    t_stop = -math.log(ratio) * self.params.J / F
            elif c * s > 0.0:
                t_stop = w0 * self.params.J / c
            if t_stop < h:
                self._coast(t_stop, c)
                self.w_m = 0.0
                self._coast_from_rest(h - t_stop, T_L, T_c)
            else:
                self._coast(h, c)
        self.psi_R *= cmath.exp(complex(-self.coefficients.a22 * h, self._p * (self.theta_m - th0)))

    def _coast_from_rest(self, h: float, T_L: float, T_c: float) -> None:
        if T_L > T_c:
            self._coast(h, T_L - T_c)
        elif T_L < -T_c:
            self._coast(h, T_L + T_c)

    def _coast(self, t: float, c: float) -> None:
        """Exact solution of J dw/dt = -F w - c over t (c constant)."""
        J = self.params.J
        F = self.params.F
        w0 = self.w_m
        if F > 0.0:
            k = F / J
            w_inf = -c / F
            one_minus_e = -math.expm1(-k * t)
            self.theta_m += w_inf * t + (w0 - w_inf) * one_minus_e / k
            self.w_m = w0 + (w_inf - w0) * one_minus_e
        else:
            self.theta_m += w0 * t - 0.5 * c * t * t / J
            self.w_m = w0 - c * t / J
