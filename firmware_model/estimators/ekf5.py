"""The 5th-order real EKF on the same model, with constant speed: the ECKF paper's comparison.

State (i_alpha, i_beta, psi_alpha, psi_beta, omega) of eqs. (1)-(4) with d(omega)/dt = 0,
Euler-discretized like (21); measurement (i_alpha, i_beta), so H P H^T + R is 2x2 and the
gain needs its inverse (an explicit 2x2 inversion, "an ad hoc 2x2 inversion algorithm" as
in the paper's Sec. 7). Noise covariances mapped from the ECKF's: Q5 = diag(q1, q1, q2, q2,
q3), R5 = R I2 (a circular complex variance q splits into q/2 per real component; scaling
Q and R together leaves the gain unchanged).

Two paths, the option ``kernel``:

- ``"python"``: ``measurement_update`` and ``time_update`` below, on lists of the full 5x5 P,
  as the paper wrote the filter; the paper's computation-time comparison with the ECKF's dense
  form is made on this path (``eckf_compute_time``, ``benchmarks/opcount.py``);
- ``"numba"`` (the default ``"auto"`` when numba is installed): the same operations in the same
  order, :func:`~firmware_model.estimators.kernels.ekf5_step`, compiled, on float64 arrays
  (``tests/test_ekf5_kernel.py`` checks both against each other).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from firmware_model.estimators.kernels import ekf5_step, kernel_for
from firmware_model.machine_model import MotorModel


def measurement_update(x: list, P: list, y0: Any, y1: Any, R: Any) -> None:
    """Real EKF update with H = [I2 0]: S = P[:2,:2] + R I, K = P[:, :2] S^-1."""
    s00 = P[0][0] + R
    s01 = P[0][1]
    s10 = P[1][0]
    s11 = P[1][1] + R
    inv_det = 1.0 / (s00 * s11 - s01 * s10)
    i00, i01, i10, i11 = s11 * inv_det, -s01 * inv_det, -s10 * inv_det, s00 * inv_det
    e0 = y0 - x[0]
    e1 = y1 - x[1]
    K = [(P[i][0] * i00 + P[i][1] * i10, P[i][0] * i01 + P[i][1] * i11) for i in range(5)]
    for i in range(5):
        x[i] = x[i] + K[i][0] * e0 + K[i][1] * e1
    r0, r1 = P[0][:], P[1][:]
    for i in range(5):
        k0, k1 = K[i]
        row = P[i]
        for j in range(5):
            row[j] = row[j] - (k0 * r0[j] + k1 * r1[j])


def time_update(x: list, P: list, u0: Any, u1: Any, c: Sequence[float], Q: Sequence[float]) -> None:
    """x = g(x, u), P = F P F^T + Q with the 5x5 Jacobian; dense products."""
    a11t, f1t, a22, a21t, T = c
    ia, ib, pa, pb, w = x
    f1a22 = f1t * a22
    b = 1.0 - a22 * T
    F = ((a11t, 0.0, f1a22, f1t * w, f1t * pb),
         (0.0, a11t, -f1t * w, f1a22, -f1t * pa),
         (a21t, 0.0, b, -T * w, -T * pb),
         (0.0, a21t, T * w, b, T * pa),
         (0.0, 0.0, 0.0, 0.0, 1.0))
    x[0] = a11t * ia + f1a22 * pa + f1t * w * pb + f1t * u0
    x[1] = a11t * ib + f1a22 * pb - f1t * w * pa + f1t * u1
    x[2] = a21t * ia + b * pa - T * w * pb
    x[3] = a21t * ib + b * pb + T * w * pa
    FP = [[0.0] * 5 for _ in range(5)]
    for i in range(5):
        for j in range(5):
            acc = 0     # summed left to right, as sum() did before Python 3.12 (compensated since)
            for k in range(5):
                acc = acc + F[i][k] * P[k][j]
            FP[i][j] = acc
    for i in range(5):
        row, fp = P[i], FP[i]
        for j in range(5):
            Fj = F[j]
            row[j] = fp[0] * Fj[0] + fp[1] * Fj[1] + fp[2] * Fj[2] + fp[3] * Fj[3] + fp[4] * Fj[4]
        row[i] = row[i] + Q[i]


class EKF5:
    """5th-order real EKF with constant speed (estimator plug-in ``ekf5``; sensorless)."""

    name = "ekf5"
    uses_speed_sensor = False

    def __init__(self, model: MotorModel, T_s: float, *, Q: Sequence[float] = (1.0, 1e-3, 10.0),
                 R: float = 1.0, P0: Sequence[float] = (1.0, 1.0, 1.0), kernel: str = "auto",
                 name: str | None = None) -> None:
        if len(Q) != 3 or len(P0) != 3 or min(Q) < 0 or min(P0) < 0 or not R > 0:
            raise ValueError("ekf5: Q and P0 need 3 non-negative entries (current, flux, speed) and R > 0")
        self._kernel, self.kernel = kernel_for(ekf5_step, kernel)
        self.T_s = T_s
        q1, q2, q3 = (float(q) for q in Q)
        self.Q = (q1, q1, q2, q2, q3)
        self.R = float(R)
        p1, p2, p3 = (float(p) for p in P0)
        self.P0 = (p1, p1, p2, p2, p3)
        if name:
            self.name = name
        self.set_model(model)
        self.reset()
        if self.kernel == "numba":          # compile (or load from the cache) now, not in the first sample
            self.step(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            self.reset()
        else:
            self.step = self._step_reference     # type: ignore[method-assign]

    def set_model(self, model: MotorModel) -> None:
        self.model = model
        self.p = model.p
        self.c = model.euler(self.T_s)      # (a~11, f~1, a22, a~21, T_s), as the ECKF's
        self._prm = (self.R, *self.c, *self.Q, float(self.p))   # ekf5_step's parameters

    @property
    def P(self) -> Any:
        """The covariance: a list of its 5 rows, or on the compiled path a 5x5 view of the kernel's array."""
        return self._P.reshape(5, 5) if self.kernel == "numba" else self._Pl

    @P.setter
    def P(self, value: Sequence[Sequence[float]]) -> None:
        if self.kernel == "numba":
            self._P[:] = [float(v) for row in value for v in row]
        else:
            self._Pl = [[float(v) for v in row] for row in value]

    @property
    def x(self) -> Any:
        """The state (i_alpha, i_beta, psi_alpha, psi_beta, omega): a list, or the kernel's array."""
        return self._x

    @x.setter
    def x(self, value: Sequence[float]) -> None:
        if self.kernel == "numba":
            self._x[:] = value
        else:
            self._x = [float(v) for v in value]

    def reset(self) -> None:
        self.innovation = 0.0   # |y_k - C x_k|k-1| (A)
        P0 = [[self.P0[i] if i == j else 0.0 for j in range(5)] for i in range(5)]
        if self.kernel == "numba":          # the kernel's state: x and P (row-major) as float64 arrays
            import numpy as np
            self._x: Any = np.zeros(5)
            self._P = np.array([v for row in P0 for v in row])
        else:
            self._x = [0.0] * 5
            self._Pl = P0
        self.w_m_hat = 0.0
        self.psi_alpha = 0.0
        self.psi_beta = 0.0

    def step(self, i_alpha: float, i_beta: float, u_alpha: float, u_beta: float,
             w_m_meas: float, theta_m_meas: float) -> None:
        """One sample on the compiled kernel (:func:`~firmware_model.estimators.kernels.ekf5_step`)."""
        self.w_m_hat, self.psi_alpha, self.psi_beta, self.innovation = self._kernel(
            self._x, self._P, i_alpha, i_beta, u_alpha, u_beta, self._prm)

    def state(self) -> tuple[list[float], list[list[float]]]:
        """(x, P) as lists, whichever path runs."""
        if self.kernel == "numba":
            return self._x.tolist(), self._P.reshape(5, 5).tolist()
        return list(self._x), [row[:] for row in self._Pl]

    def _step_reference(self, i_alpha: float, i_beta: float, u_alpha: float, u_beta: float,
                        w_m_meas: float, theta_m_meas: float) -> None:
        """One sample as the paper writes it (``measurement_update``, ``time_update``)."""
        x, P = self.x, self.P
        self.innovation = math.hypot(i_alpha - x[0], i_beta - x[1])
        measurement_update(x, P, i_alpha, i_beta, self.R)
        self.psi_alpha, self.psi_beta = x[2], x[3]
        self.w_m_hat = x[4] / self.p
        time_update(x, P, u_alpha, u_beta, self.c, self.Q)
