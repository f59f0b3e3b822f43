"""Measurement chain: transducers (gain, offset, noise) and a bipolar ADC.

Noise is Gaussian from a caller-supplied, seeded ``random.Random`` (so runs
are reproducible and sensors do not share a stream by accident); a sensor
with noise_std > 0 requires one.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass


@dataclass(frozen=True)
class AdcSpec:
    """A ``bits``-bit ADC over [v_min, v_max] (V) giving signed codes.

    Code c in [-2**(bits-1), 2**(bits-1) - 1] stands for v_mid + c*LSB with
    v_mid = (v_min + v_max)/2 and LSB = (v_max - v_min)/2**bits (for
    -10..10 V, 16 bit: LSB = 305 uV, +10 V clips to 32767).
    """

    bits: int = 16
    v_min: float = -10.0
    v_max: float = 10.0

    def __post_init__(self) -> None:
        if self.bits < 2 or not self.v_max > self.v_min:
            raise ValueError("need bits >= 2 and v_max > v_min")
        # The constants of to_counts, computed once (the same arithmetic as the properties).
        object.__setattr__(self, "_mid", 0.5 * (self.v_min + self.v_max))
        object.__setattr__(self, "_lsb", (self.v_max - self.v_min) / (1 << self.bits))
        object.__setattr__(self, "_cmin", -(1 << (self.bits - 1)))
        object.__setattr__(self, "_cmax", (1 << (self.bits - 1)) - 1)

    @property
    def lsb(self) -> float:
        """Volts per code."""
        return (self.v_max - self.v_min) / (1 << self.bits)

    @property
    def code_min(self) -> int:
        return -(1 << (self.bits - 1))

    @property
    def code_max(self) -> int:
        return (1 << (self.bits - 1)) - 1

    def to_counts(self, v: float) -> int:
        """Round to the nearest code (halves up), clip at the full-scale codes."""
        x = (v - self._mid) / self._lsb      # type: ignore[attr-defined]
        if not x < self._cmax:              # also catches +inf  # type: ignore[attr-defined]
            return self._cmax               # type: ignore[attr-defined]
        if not x > self._cmin:              # type: ignore[attr-defined]
            return self._cmin               # type: ignore[attr-defined]
        return math.floor(x + 0.5)

    def counts_to_volts(self, c: int) -> float:
        """The voltage a code stands for."""
        return 0.5 * (self.v_min + self.v_max) + c * self.lsb


_DEFAULT_ADC = AdcSpec()


def _check_rng(noise_std: float, rng: random.Random | None) -> None:
    if noise_std < 0.0:
        raise ValueError("noise std must be >= 0")
    if noise_std > 0.0 and rng is None:
        raise ValueError("noise needs a seeded rng, e.g. random.Random(1)")


class HallCurrentSensor:
    """Hall current transducer: v = gain (i + noise) + offset, then the ADC."""

    def __init__(
        self,
        gain_v_per_a: float,
        offset_v: float = 0.0,
        noise_std_a: float = 0.0,
        rng: random.Random | None = None,
        adc: AdcSpec = _DEFAULT_ADC,
    ) -> None:
        _check_rng(noise_std_a, rng)
        self.gain_v_per_a = gain_v_per_a
        self.offset_v = offset_v
        self.noise_std_a = noise_std_a
        self.rng = rng
        self.adc = adc

    def measure(self, i: float) -> int:
        """ADC code for the phase current i (A)."""
        if self.noise_std_a > 0.0:
            i += self.rng.gauss(0.0, self.noise_std_a)  # type: ignore[union-attr]
        return self.adc.to_counts(self.gain_v_per_a * i + self.offset_v)

    def value_from_counts(self, c: int) -> float:
        """Ideal calibration back to A (what a target would compute)."""
        return (self.adc.counts_to_volts(c) - self.offset_v) / self.gain_v_per_a


class TorqueSensor:
    """Torque sensor in the brake: T + ripple sin(h theta_m + phase) + noise.

    ``ripple_nm`` is the amplitude of a ripple locked to the shaft angle,
    ``ripple_harmonic`` times per revolution (1: once per revolution).
    """

    def __init__(
        self,
        gain_v_per_nm: float,
        offset_v: float = 0.0,
        noise_std_nm: float = 0.0,
        ripple_nm: float = 0.0,
        rng: random.Random | None = None,
        adc: AdcSpec = _DEFAULT_ADC,
        ripple_harmonic: int = 1,
        ripple_phase: float = 0.0,
    ) -> None:
        _check_rng(noise_std_nm, rng)
        self.gain_v_per_nm = gain_v_per_nm
        self.offset_v = offset_v
        self.noise_std_nm = noise_std_nm
        self.ripple_nm = ripple_nm
        self.rng = rng
        self.adc = adc
        self.ripple_harmonic = ripple_harmonic
        self.ripple_phase = ripple_phase

    def measure(self, T: float, theta_m: float) -> int:
        """ADC code for the torque T (N m) at shaft angle theta_m (rad)."""
        if self.ripple_nm != 0.0:
            T += self.ripple_nm * math.sin(self.ripple_harmonic * theta_m + self.ripple_phase)
        if self.noise_std_nm > 0.0:
            T += self.rng.gauss(0.0, self.noise_std_nm)  # type: ignore[union-attr]
        return self.adc.to_counts(self.gain_v_per_nm * T + self.offset_v)

    def value_from_counts(self, c: int) -> float:
        """Ideal calibration back to N m."""
        return (self.adc.counts_to_volts(c) - self.offset_v) / self.gain_v_per_nm


class DcLinkSensor:
    """DC-link voltage divider/isolation amplifier: v = gain (u_dc + noise) + offset."""

    def __init__(
        self,
        gain_v_per_v: float,
        offset_v: float = 0.0,
        noise_std_v: float = 0.0,
        rng: random.Random | None = None,
        adc: AdcSpec = _DEFAULT_ADC,
    ) -> None:
        _check_rng(noise_std_v, rng)
        self.gain_v_per_v = gain_v_per_v
        self.offset_v = offset_v
        self.noise_std_v = noise_std_v
        self.rng = rng
        self.adc = adc

    def measure(self, u_dc: float) -> int:
        """ADC code for the DC-link voltage u_dc (V)."""
        if self.noise_std_v > 0.0:
            u_dc += self.rng.gauss(0.0, self.noise_std_v)  # type: ignore[union-attr]
        return self.adc.to_counts(self.gain_v_per_v * u_dc + self.offset_v)

    def value_from_counts(self, c: int) -> float:
        """Ideal calibration back to V."""
        return (self.adc.counts_to_volts(c) - self.offset_v) / self.gain_v_per_v
