"""The extended complex Kalman filter of Alonge, D'Ippolito, Fagiolini, Sferlazza (2014).

State x = (x1, x2, x3) = (i_s, psi_R, omega): complex stator current, complex scaled rotor
flux, electrical speed (eqs. 6-8). Euler-discretized model (21)/(23):

    x1(k+1) = a~11 x1 + f~1 (a22 - j x3) x2 + f~1 u
    x2(k+1) = a~21 x1 + (1 - T_s (a22 - j x3)) x2
    x3(k+1) = x3,          a~11 = 1 - a11 T_s, f~1 = f1 T_s, a~21 = a21 T_s

time update (24)-(25) with the complex Jacobian F_k (after eq. 25), measurement update
(26)-(28) with H = [1 0 0]: the innovation y - x1 is a complex scalar and so is
H P H^T + R, so the gain needs one scalar division and no matrix inverse.

Choices where the paper is silent (docs/eckf.md):
- the speed state is real but the complex update (26) makes it complex: after each
  measurement update x3 is projected onto the real axis (``speed_projection``);
- P0 is not given: P0 = diag(1, 1, 1) by default (option ``P0``);
- the paper claims P stays real (Remark 2.4); it does not in general (F_k has complex
  entries), so P is kept Hermitian-complex and its imaginary part is monitored
  (``max_imag_P``, the largest |Im P_ij| / max|P_ij| seen).

Two forms of the same arithmetic (option ``form``):

- ``"dense"``: the paper's formulas as written, generically (``measurement_update``,
  ``time_update`` on lists of the full 3x3 P), so that :mod:`hil.opcount` can count its real
  operations with counting scalars; the estimator runs it on Python ``complex``;
- ``"hermitian"`` (default): the same update on the six entries of the upper triangle of P,
  unrolled in scalar Python. P = F P F^H + Q and P - L H P keep P Hermitian, so the lower
  triangle is the conjugate of the upper and the diagonal is real; the third row of F_k is
  (0, 0, 1), so half of the products of F P F^H are copies. It agrees with the dense form to
  rounding (``tests/test_eckf.py``) at about 40 % of its cost (``benchmarks/suite.py``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from firmware_model.machine_model import MotorModel

J = 1j


def measurement_update(x: list, P: list, y: Any, R: Any) -> None:
    """Eqs. (26)-(28) in place: L = P H^T / (H P H^T + R), x += L (y - x1), P -= L H P."""
    e = y - x[0]
    s = P[0][0] + R
    inv_s = 1.0 / s
    L0 = P[0][0] * inv_s
    L1 = P[1][0] * inv_s
    L2 = P[2][0] * inv_s
    x[0] = x[0] + L0 * e
    x[1] = x[1] + L1 * e
    x[2] = x[2] + L2 * e
    r0 = P[0]
    p00, p01, p02 = r0[0], r0[1], r0[2]
    for i, Li in ((0, L0), (1, L1), (2, L2)):
        row = P[i]
        row[0] = row[0] - Li * p00
        row[1] = row[1] - Li * p01
        row[2] = row[2] - Li * p02


def time_update(x: list, P: list, u: Any, c: Sequence[float], Q: Sequence[float]) -> None:
    """Eqs. (24)-(25) in place: x = g(x, u), P = F P F^H + Q (F evaluated at x_k|k).

    ``c`` = (a~11, f~1, a22, a~21, T_s); dense 3x3 products, as the paper's formulas.
    """
    a11t, f1t, a22, a21t, T = c
    x1, x2, x3 = x
    eta = a22 - J * x3
    F = ((a11t, f1t * eta, -J * f1t * x2),
         (a21t, 1.0 - T * eta, J * T * x2),
         (0.0, 0.0, 1.0))
    x[0] = a11t * x1 + f1t * eta * x2 + f1t * u
    x[1] = a21t * x1 + (1.0 - T * eta) * x2
    FP = [[F[i][0] * P[0][j] + F[i][1] * P[1][j] + F[i][2] * P[2][j] for j in range(3)]
          for i in range(3)]
    for i in range(3):
        row, fp = P[i], FP[i]
        for j in range(3):
            Fj = F[j]
            row[j] = (fp[0] * Fj[0].conjugate() + fp[1] * Fj[1].conjugate()
                      + fp[2] * Fj[2].conjugate())
        row[i] = row[i] + Q[i]


class ECKF:
    """Alonge et al. (2014) ECKF as an estimator plug-in (sensorless: ignores the encoder)."""

    name = "eckf"
    uses_speed_sensor = False

    def __init__(self, model: MotorModel, T_s: float, *, Q: Sequence[float] = (1.0, 1e-3, 10.0),
                 R: float = 1.0, P0: Sequence[float] = (1.0, 1.0, 1.0), speed_projection: bool = True,
                 form: str = "hermitian", name: str | None = None) -> None:
        if len(Q) != 3 or len(P0) != 3 or min(Q) < 0 or min(P0) < 0 or not R > 0:
            raise ValueError("eckf: Q and P0 need 3 non-negative entries and R must be > 0")
        if form not in ("hermitian", "dense"):
            raise ValueError(f"eckf: form must be 'hermitian' or 'dense', not {form!r}")
        self.form = form
        if form == "dense":
            self.step = self._step_dense     # type: ignore[method-assign]
        self.T_s = T_s
        self.Q = tuple(float(q) for q in Q)
        self.R = float(R)
        self.P0 = tuple(float(p) for p in P0)
        self.speed_projection = speed_projection
        if name:
            self.name = name
        self.set_model(model)
        self.reset()

    def set_model(self, model: MotorModel) -> None:
        T = self.T_s
        self.model = model
        self.p = model.p
        self.c = (1.0 - model.a11 * T, model.f1 * T, model.a22, model.a21 * T, T)

    def reset(self) -> None:
        """x_0|0 = 0 (the paper's initialization), P_0|0 = diag(P0); the first sample
        starts with the measurement update of x_0 (x_0|-1 = 0, P_0|-1 = P0)."""
        self.x: list[complex] = [0j, 0j, 0j]
        self.innovation = 0.0   # |y_k - x1_k|k-1| (A), watched by the target's protection
        self._Pd: list[list[complex]] = [[complex(self.P0[i]) if i == j else 0j for j in range(3)]
                                         for i in range(3)]
        # Hermitian form: (p00, p11, p22) real, (p01, p02, p12) complex.
        self._Ph: tuple = (self.P0[0], self.P0[1], self.P0[2], 0j, 0j, 0j)
        self.w_m_hat = 0.0
        self.psi_alpha = 0.0
        self.psi_beta = 0.0
        self.i_hat = 0j
        self.max_imag_P = 0.0

    @property
    def P(self) -> list[list[complex]]:
        """The covariance P_k|k-1 as a full 3x3 list (a copy in the Hermitian form)."""
        if self.form == "dense":
            return self._Pd
        p00, p11, p22, p01, p02, p12 = self._Ph
        c = complex.conjugate
        return [[complex(p00), p01, p02], [c(p01), complex(p11), p12], [c(p02), c(p12), complex(p22)]]

    def _step_dense(self, i_alpha: float, i_beta: float, u_alpha: float, u_beta: float,
                    w_m_meas: float, theta_m_meas: float) -> None:
        x, P = self.x, self._Pd
        self.innovation = abs(complex(i_alpha, i_beta) - x[0])
        measurement_update(x, P, complex(i_alpha, i_beta), self.R)
        if self.speed_projection:
            x[2] = complex(x[2].real, 0.0)
        self.i_hat = x[0]
        psi = x[1]
        self.psi_alpha, self.psi_beta = psi.real, psi.imag
        self.w_m_hat = x[2].real / self.p
        time_update(x, P, complex(u_alpha, u_beta), self.c, self.Q)
        self._watch_imag(P)

    def step(self, i_alpha: float, i_beta: float, u_alpha: float, u_beta: float,
             w_m_meas: float, theta_m_meas: float) -> None:
        """Eqs. (26)-(28) then (24)-(25) on the upper triangle of P (see the module doc)."""
        x = self.x
        x1, x2, x3 = x
        p00, p11, p22, p01, p02, p12 = self._Ph
        # -- measurement update (26)-(28): L = P H^T / (p00 + R), P -= L P[0, :]
        e = complex(i_alpha, i_beta) - x1
        self.innovation = abs(e)
        inv_s = 1.0 / (p00 + self.R)
        L0 = p00 * inv_s
        c01, c02 = p01.conjugate(), p02.conjugate()
        L1 = c01 * inv_s
        L2 = c02 * inv_s
        x1 = x1 + L0 * e
        x2 = x2 + L1 * e
        x3 = x3 + L2 * e
        p11 = p11 - (L1 * p01).real
        p12 = p12 - L1 * p02
        p22 = p22 - (L2 * p02).real
        p01 = p01 - L0 * p01
        p02 = p02 - L0 * p02
        p00 = p00 - L0 * p00
        if self.speed_projection:
            x3 = complex(x3.real, 0.0)
        self.i_hat = x1
        self.psi_alpha, self.psi_beta = x2.real, x2.imag
        self.w_m_hat = x3.real / self.p
        # -- time update (24)-(25): F = [[a, b, c], [d, ee, f], [0, 0, 1]], P = F P F^H + Q
        a, f1t, a22, d, T = self.c
        eta = a22 - 1j * x3
        b = f1t * eta
        c = -1j * f1t * x2
        ee = 1.0 - T * eta
        f = 1j * T * x2
        c01, c02, c12 = p01.conjugate(), p02.conjugate(), p12.conjugate()
        fp00 = a * p00 + b * c01 + c * c02
        fp01 = a * p01 + b * p11 + c * c12
        fp02 = a * p02 + b * p12 + c * p22
        fp10 = d * p00 + ee * c01 + f * c02
        fp11 = d * p01 + ee * p11 + f * c12
        fp12 = d * p02 + ee * p12 + f * p22
        cb, cc, cee, cf = b.conjugate(), c.conjugate(), ee.conjugate(), f.conjugate()
        Q = self.Q
        n00 = (fp00 * a + fp01 * cb + fp02 * cc).real + Q[0]
        n01 = fp00 * d + fp01 * cee + fp02 * cf
        n11 = (fp10 * d + fp11 * cee + fp12 * cf).real + Q[1]
        self._Ph = (n00, n11, p22 + Q[2], n01, fp02, fp12)
        x[0] = a * x1 + b * x2 + f1t * complex(u_alpha, u_beta)
        x[1] = d * x1 + ee * x2
        x[2] = x3
        # Remark 2.4 watch: |Im P| against the largest |Re P| (the diagonal is real).
        big = max(abs(n00), abs(n11), abs(p22 + Q[2]), abs(n01.real), abs(fp02.real), abs(fp12.real))
        im = max(abs(n01.imag), abs(fp02.imag), abs(fp12.imag))
        if big > 0.0 and im > self.max_imag_P * big:
            self.max_imag_P = im / big

    def _watch_imag(self, P: list[list[complex]]) -> None:
        big = im = 0.0
        for row in P:
            for v in row:
                a, b = abs(v.real), abs(v.imag)
                if a > big:
                    big = a
                if b > im:
                    im = b
        if big > 0.0 and im / big > self.max_imag_P:
            self.max_imag_P = im / big
