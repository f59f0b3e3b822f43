"""Incremental quadrature encoder with the board's up/down counter."""

from __future__ import annotations

import math

_TWO_PI = 2.0 * math.pi


class QuadratureEncoder:
    """A ``lines``-line encoder decoded x``quadrature`` into a wrapping counter.

    count = floor((theta_m - theta0)/(2 pi) * lines * quadrature)
            mod 2**counter_bits
    i.e. the raw unsigned register of an up/down counter (two's complement
    wrap). An angle exactly on an edge may fall either side at floating
    precision, as on a real disc.
    """

    def __init__(
        self,
        lines: int = 2048,
        counter_bits: int = 24,
        quadrature: int = 4,
        theta0: float = 0.0,
    ) -> None:
        if lines < 1 or counter_bits < 2 or quadrature not in (1, 2, 4):
            raise ValueError("need lines >= 1, counter_bits >= 2, quadrature 1, 2 or 4")
        self.lines = lines
        self.counter_bits = counter_bits
        self.quadrature = quadrature
        self.theta0 = theta0
        self.counts_per_rev = lines * quadrature
        self._mask = (1 << counter_bits) - 1

    def count(self, theta_m: float) -> int:
        """Counter register value (unsigned) at shaft angle theta_m (rad)."""
        return math.floor((theta_m - self.theta0) * self.counts_per_rev / _TWO_PI) & self._mask

    def angle(self, count: int) -> float:
        """Angle (rad) of the lower edge of an unwrapped count (inverse of count)."""
        return self.theta0 + count * _TWO_PI / self.counts_per_rev

    @staticmethod
    def counts_delta(new: int, old: int, counter_bits: int = 24) -> int:
        """Signed difference new - old of two wrapping registers (two's complement)."""
        modulus = 1 << counter_bits
        d = (new - old) & (modulus - 1)
        return d - modulus if d >= modulus >> 1 else d
