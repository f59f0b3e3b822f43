"""A discrete PI controller with output limits and anti-windup."""

from __future__ import annotations


class PIController:
    """u = k_p e + k_i sum(e T_s), clamped to [u_min, u_max].

    Anti-windup by back-calculation: the integrator is corrected by the saturation excess,
    ``I += T_s (k_i e + k_t (u_sat - u))`` with ``k_t = k_i / k_p`` (the usual choice), so the
    integrator never winds up beyond what the limits let through. ``step`` takes an optional
    feed-forward added before the limiter.
    """

    __slots__ = ("I", "T_s", "k_i", "k_p", "k_t", "u_max", "u_min")

    def __init__(self, k_p: float, k_i: float, T_s: float, u_min: float, u_max: float) -> None:
        self.T_s = T_s
        self.set_gains(k_p, k_i)
        self.u_min, self.u_max = u_min, u_max
        self.I = 0.0

    def set_gains(self, k_p: float, k_i: float) -> None:
        """Change the gains; the back-calculation gain k_t = k_i/k_p follows."""
        self.k_p, self.k_i = k_p, k_i
        self.k_t = k_i / k_p if k_p > 0 else 0.0

    def reset(self, I: float = 0.0) -> None:
        self.I = I

    def step(self, e: float, ff: float = 0.0) -> float:
        u = self.k_p * e + self.I + ff
        u_sat = self.u_max if u > self.u_max else (self.u_min if u < self.u_min else u)
        self.I += self.T_s * (self.k_i * e + self.k_t * (u_sat - u))
        return u_sat
