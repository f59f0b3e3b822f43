"""Speed from the incremental-encoder counter: windowed difference plus a low-pass filter."""

from __future__ import annotations

import math


class EncoderSpeed:
    """Mechanical speed from the raw position counter of a quadrature encoder interface.

    The counter is read every sample; the difference over a window of ``n_window`` samples
    (with two's-complement wrap-around of the ``counter_bits``-bit register) gives the mean
    speed over the window (the M-method; resolution 2 pi / (4 lines n_window T_s)), and a
    first-order low-pass filter with time constant ``tau`` removes the quantization noise
    (the "low pass filter to remove the encoder noise" of Wang et al. 2016, Sec. IV-B).
    The angle ``theta_m`` is kept unwrapped for field-angle use.
    """

    __slots__ = (
        "alpha",
        "buf",
        "count",
        "half",
        "inv_window_time",
        "k_rad",
        "last",
        "mask",
        "n_window",
        "pos",
        "started",
        "theta_m",
        "w_m",
        "w_raw",
    )

    def __init__(self, lines: int, counter_bits: int, T_s: float, window: float = 2e-3,
                 tau: float = 2e-3) -> None:
        self.k_rad = 2.0 * math.pi / (4 * lines)
        self.n_window = max(1, round(window / T_s))
        self.inv_window_time = 1.0 / (self.n_window * T_s)
        self.buf = [0] * self.n_window
        self.pos = 0
        self.mask = (1 << counter_bits) - 1
        self.half = 1 << (counter_bits - 1)
        self.alpha = 1.0 - math.exp(-T_s / tau) if tau > 0 else 1.0
        self.reset()

    def reset(self) -> None:
        self.started = False
        self.count = 0          # unwrapped count
        self.last = 0
        self.w_raw = 0.0
        self.w_m = 0.0
        self.theta_m = 0.0
        for i in range(self.n_window):
            self.buf[i] = 0

    def step(self, raw: int) -> float:
        """Consume the counter register of this sample; return the filtered speed (rad/s)."""
        if not self.started:
            self.started = True
            self.last = raw
            for i in range(self.n_window):
                self.buf[i] = 0
        d = (raw - self.last) & self.mask
        if d >= self.half:
            d -= self.mask + 1
        self.last = raw
        self.count += d
        old = self.buf[self.pos]
        self.buf[self.pos] = self.count
        self.pos = (self.pos + 1) % self.n_window
        self.w_raw = (self.count - old) * self.k_rad * self.inv_window_time
        self.w_m += self.alpha * (self.w_raw - self.w_m)
        self.theta_m = self.count * self.k_rad
        return self.w_m
