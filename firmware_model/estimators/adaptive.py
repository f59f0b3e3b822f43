"""The speed-adaptive flux observer of Kubota, Matsuse, Nakano (1993): the HGO paper's baseline.

A full-order observer of the inverse-Gamma model (docs/notation.md, the model) with the speed treated
as a parameter, in complex form:

    di^/dt   = -a11 i^ + f1 (a22 - j w^) psi^ + f1 u + g1 (i^ - i)
    dpsi^/dt =  a21 i^ - (a22 - j w^) psi^ + g2 (i^ - i)

with the observer poles placed at ``k`` times the motor's (Kubota's choice), which gives
g1 = -(k-1)(a11 + lam), g2 = [(k-1)(a11 + lam) - (k^2-1)(a11 - f1 a21)] / f1, lam = a22 - j w^,
and the speed from the PI adaptation law of the Lyapunov design,

    w^ = K_p eps + K_i integral(eps),   eps = e_d psi^_q - e_q psi^_d = -Im(conj(psi^) e),

e = i - i^ (electrical speed). Forward Euler at the board's rate. K_p, K_i are tuned by
trial and error, as in the paper ("to balance ... the harmonics reduction during steady
state and the fast estimation during transient"); defaults in ``docs/hgo.md``.
"""

from __future__ import annotations

from firmware_model.estimators.kernels import AdaptiveParams, adaptive_step, kernel_for
from firmware_model.machine_model import MotorModel


class AdaptiveObserver:
    name = "adaptive"
    uses_speed_sensor = False

    def __init__(self, model: MotorModel, T_s: float, *, k: float = 1.2, K_p: float = 20.0,
                 K_i: float = 2000.0, kernel: str = "auto", name: str | None = None) -> None:
        if not k >= 1.0 or K_p < 0 or K_i < 0:
            raise ValueError("adaptive: k must be >= 1 and K_p, K_i >= 0")
        self._kernel, self.kernel = kernel_for(adaptive_step, kernel)
        self.T_s = T_s
        self.k = float(k)
        self.K_p = float(K_p)
        self.K_i = float(K_i)
        if name:
            self.name = name
        self.set_model(model)
        self.reset()
        if self.kernel == "numba":      # compile (or load from the cache) now, not in the first sample
            self._kernel(0j, 0j, 0.0, 0.0, 0j, 0j, self._prm)

    def set_model(self, model: MotorModel) -> None:
        self.model = model
        self.params = prm = AdaptiveParams.from_model(model, self.T_s, self.k, self.K_p, self.K_i)
        self.a11, self.a21, self.a22, self.f1, self.c0 = prm.a11, prm.a21, prm.a22, prm.f1, prm.c0
        self.p = model.p
        self._prm = tuple(prm)      # the kernel's argument: a plain tuple (kernels' docstring)

    def reset(self) -> None:
        self.i = 0j
        self.innovation = 0.0   # current error |i_s - i_hat| (A)
        self.psi = 0j
        self.w = 0.0          # electrical
        self.I = 0.0
        self.w_m_hat = 0.0
        self.psi_alpha = 0.0
        self.psi_beta = 0.0

    def step(self, i_alpha: float, i_beta: float, u_alpha: float, u_beta: float,
             w_m_meas: float, theta_m_meas: float) -> None:
        """Outputs of sample k, then the Euler step (:func:`~firmware_model.estimators.kernels.adaptive_step`)."""
        psi = self.psi
        self.w_m_hat = self.w / self.p
        self.psi_alpha, self.psi_beta = psi.real, psi.imag
        self.i, self.psi, self.w, self.I, self.innovation = self._kernel(
            self.i, psi, self.w, self.I, complex(i_alpha, i_beta), complex(u_alpha, u_beta), self._prm)
