"""Averaged two-level voltage-source inverter.

Averaged model: the pole voltages are the duty-weighted DC-link voltage over
one PWM period, u_x = d_x u_dc (x = a, b, c, referred to the negative rail);
no dead time, no switching ripple, no device drops. The space vector
(amplitude-invariant Clarke transform)::

    u_s = (2/3) (u_a + a u_b + a^2 u_c),   a = exp(j 2 pi/3)

removes the common mode automatically. The one-PWM-period computation delay
of the real board is applied by the bench node, not here.
"""

from __future__ import annotations

import math

_INV_SQRT3 = 1.0 / math.sqrt(3.0)


class AveragedInverter:
    """Duties (d_a, d_b, d_c) in [d_min, d_max] to the stator voltage vector.

    ``u_dc`` (V) is a plain attribute: set it when the DC link varies.
    """

    def __init__(self, u_dc: float, d_min: float = 0.0, d_max: float = 1.0) -> None:
        if not 0.0 <= d_min <= d_max <= 1.0:
            raise ValueError(f"need 0 <= d_min <= d_max <= 1, got {d_min}, {d_max}")
        self.u_dc = u_dc
        self.d_min = d_min
        self.d_max = d_max

    @property
    def u_max_linear(self) -> float:
        """Largest rotating-vector amplitude in the linear range, u_dc/sqrt(3)
        (with zero-sequence injection; u_dc/2 with plain sine PWM)."""
        return self.u_dc * _INV_SQRT3

    def voltage(self, d_a: float, d_b: float, d_c: float) -> complex:
        """u_s = (2/3)(u_a + a u_b + a^2 u_c) with u_x = clamp(d_x) u_dc."""
        lo = self.d_min
        hi = self.d_max
        d_a = lo if d_a < lo else (hi if d_a > hi else d_a)     # clamp (NaN passes, as min/max)
        d_b = lo if d_b < lo else (hi if d_b > hi else d_b)
        d_c = lo if d_c < lo else (hi if d_c > hi else d_c)
        u_dc = self.u_dc
        # Re: (2/3)(u_a - (u_b + u_c)/2); Im: (2/3)(sqrt(3)/2)(u_b - u_c)
        return complex(
            u_dc * (2.0 * d_a - d_b - d_c) / 3.0,
            u_dc * (d_b - d_c) * _INV_SQRT3,
        )
