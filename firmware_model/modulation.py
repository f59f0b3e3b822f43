"""Duty generation: space-vector PWM by min-max zero-sequence injection."""

from __future__ import annotations

_SQRT3_2 = 0.8660254037844386


def svpwm_duties(u_alpha: float, u_beta: float, u_dc: float) -> tuple[float, float, float]:
    """Phase duties of the averaged space-vector modulator for the voltage u_s = u_alpha + j u_beta.

    Phase references from the inverse amplitude-invariant Clarke transform, plus the
    min-max zero sequence; linear up to |u_s| = u_dc/sqrt(3). Duties are clamped to [0, 1]
    (overmodulation clips), and the caller limits |u_s| first to keep the angle. With a DC
    link below 1 V (not charged) the duties are 0.5: zero volts.
    """
    u_a = u_alpha
    u_b = -0.5 * u_alpha + _SQRT3_2 * u_beta
    u_c = -0.5 * u_alpha - _SQRT3_2 * u_beta
    hi = u_a if u_a > u_b else u_b
    hi = hi if hi > u_c else u_c
    lo = u_a if u_a < u_b else u_b
    lo = lo if lo < u_c else u_c
    off = -0.5 * (hi + lo)
    k = 1.0 / u_dc if u_dc > 1.0 else 0.0
    d_a = 0.5 + (u_a + off) * k
    d_b = 0.5 + (u_b + off) * k
    d_c = 0.5 + (u_c + off) * k
    d_a = 0.0 if d_a < 0.0 else (1.0 if d_a > 1.0 else d_a)
    d_b = 0.0 if d_b < 0.0 else (1.0 if d_b > 1.0 else d_b)
    d_c = 0.0 if d_c < 0.0 else (1.0 if d_c > 1.0 else d_c)
    return d_a, d_b, d_c


def duties_to_voltage(d_a: float, d_b: float, d_c: float, u_dc: float) -> complex:
    """The stator voltage vector an averaged inverter makes of the duties (what the firmware
    feeds its estimators: the applied voltage reconstructed from the duties and the measured
    DC link, as drives do, rather than the unclamped reference)."""
    u_a, u_b, u_c = d_a * u_dc, d_b * u_dc, d_c * u_dc
    return complex((2.0 * u_a - u_b - u_c) / 3.0, (u_b - u_c) / 3.0 * 1.7320508075688772)


def pole_voltages_to_vector(u_a: float, u_b: float, u_c: float) -> complex:
    """The stator voltage vector of three pole voltages (V, to any common reference): the
    amplitude-invariant Clarke transform u_s = (2/3)(u_a + a u_b + a^2 u_c), a = exp(j 2 pi/3),
    which drops the common mode. The same arithmetic as :func:`duties_to_voltage` (so pole
    voltages d_x u_dc give its result to the bit); the firmware feeds it the pole voltages its
    inverter model (:mod:`firmware_model.inverter_model`) expects of the duties sent."""
    return complex((2.0 * u_a - u_b - u_c) / 3.0, (u_b - u_c) / 3.0 * 1.7320508075688772)
