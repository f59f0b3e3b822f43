"""Streaming statistics: accumulated a block of samples at a time, the same numbers as over the
whole column (to rounding).

:class:`Stats` merges each block's count, mean and sum of squared deviations with the pairwise
update of Chan, Golub and LeVeque (1979), which keeps the variance accurate however many blocks;
:class:`Mean` is a NaN-skipping mean.
"""

from __future__ import annotations

import math

import numpy as np


class Stats:
    """n, mean, std (population), rms and max |e| of the finite values added, block by block."""

    __slots__ = ("m2", "max_abs", "mean", "n", "sq")

    def __init__(self) -> None:
        self.n, self.mean, self.m2, self.sq, self.max_abs = 0, 0.0, 0.0, 0.0, 0.0

    def add(self, e: np.ndarray) -> None:
        e = e[np.isfinite(e)]
        m = e.size
        if not m:
            return
        mean = float(e.mean())
        m2 = float(np.sum((e - mean) ** 2))
        n = self.n + m
        delta = mean - self.mean
        self.mean += delta * m / n
        self.m2 += m2 + delta * delta * self.n * m / n
        self.sq += float(np.dot(e, e))
        self.max_abs = max(self.max_abs, float(np.max(np.abs(e))))
        self.n = n

    def result(self) -> dict[str, float]:
        if not self.n:
            return {"n": 0}
        return {"n": self.n, "mean": self.mean, "std": math.sqrt(max(self.m2, 0.0) / self.n),
                "rms": math.sqrt(self.sq / self.n), "max_abs": self.max_abs}


class Mean:
    """nanmean of the values added."""

    __slots__ = ("n", "s")

    def __init__(self) -> None:
        self.s, self.n = 0.0, 0

    def add(self, x: np.ndarray) -> None:
        ok = ~np.isnan(x)
        self.s += float(np.sum(x[ok]))
        self.n += int(ok.sum())

    def value(self) -> float:
        return self.s / self.n if self.n else math.nan
