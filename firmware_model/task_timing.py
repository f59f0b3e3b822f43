"""Task timings in bounded memory: a streaming log-bucketed histogram (DDSketch-like).

Why: the target times its task (the turnaround, in us) and each estimator's step (in ns)
every sample. Kept as one float per sample, that is 8 bytes per sample and per series:
288 MB an hour at 10 kHz, for the four numbers the metrics want (p50, p99, max, mean).
:class:`TimingHistogram` keeps them in a few KB whatever the run's length.

How: bucket ``i`` counts the values in ``[gamma**i, gamma**(i+1))``, with
``gamma = (1 + a) / (1 - a)`` and ``a`` the relative accuracy (0.005: 0.5 %); values below
``floor`` (zero, negative, or too small to matter) go to one zero bucket. The buckets
between the smallest and the largest value seen are one numpy ``int64`` array and an
offset, so the state grows with the logarithm of the values' spread, never with their
number: a spread of 1 to 1000 is about 690 buckets (5.5 KB). The count, the sum (so the
mean), the minimum and the maximum are kept exactly.

The hot path, :meth:`TimingHistogram.add`, stores the value in a preallocated
``array('d')`` buffer; when the buffer is full (and before anything is read) numpy folds it
into the buckets (``np.log``, ``np.bincount``): no allocation per sample.

Accuracy guarantee: :meth:`~TimingHistogram.quantile` ``(q)`` returns, for the order
statistic ``x`` of rank ``ceil(q / 100 * n)`` (``np.percentile(..., method="inverted_cdf")``),
a value within ``a * |x|`` of it when ``x >= floor``, and within ``floor`` of it when
``0 <= x < floor``: the estimate of bucket ``i`` is ``2 * gamma**(i+1) / (gamma + 1)``
(DDSketch's, whose relative error is at most ``(gamma - 1) / (gamma + 1) = a`` over the whole
bucket; the geometric midpoint ``gamma**(i+1/2)`` would be off by up to
``sqrt(gamma) - 1 = 0.50125 %``), clipped to ``[min, max]``; ranks 1 and ``n`` return the exact
minimum and maximum. Values must be finite.
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

__all__ = ["BUFFER_SIZE", "FLOOR", "RELATIVE_ACCURACY", "TimingHistogram"]

RELATIVE_ACCURACY = 0.005
#: Values below it count in the zero bucket (1e-9 us or ns: far below any clock's resolution).
FLOOR = 1e-9
#: Values held before numpy folds them into the buckets (64 KB).
BUFFER_SIZE = 8192
# to_array's layout: a tag, then the header's numbers, then the bucket counts.
_TAG = 1953066100.0                 # "task" in ASCII as an integer: not a plausible timing
_HEADER = ("tag", "relative_accuracy", "floor", "count", "sum", "min", "max", "zero_count", "offset")


class TimingHistogram:
    """A streaming histogram of positive timings with relative accuracy ``relative_accuracy``.

    ``add(x)`` per sample; ``count``, ``sum``, ``mean``, ``min``, ``max`` (exact),
    ``quantile(q)`` / ``quantiles(qs)`` (q in percent, 0..100, as ``np.percentile``),
    ``merge(other)``, and ``to_dict`` / ``from_dict`` (JSON) and ``to_array`` / ``from_array``
    (one float64 array, for ``.npy`` / ``.npz``) to hand it to another process."""

    __slots__ = ("_buf", "_cap", "_comp", "_counts", "_i", "_inv_log_gamma", "_log_gamma", "_max", "_min",
                 "_n", "_offset", "_sum", "_zero", "floor", "gamma", "relative_accuracy")

    def __init__(self, relative_accuracy: float = RELATIVE_ACCURACY, floor: float = FLOOR,
                 buffer_size: int = BUFFER_SIZE) -> None:
        a, floor = float(relative_accuracy), float(floor)
        if not 0.0 < a < 1.0:
            raise ValueError(f"relative_accuracy must be in (0, 1), not {relative_accuracy!r}")
        if not (floor > 0.0 and math.isfinite(floor)):
            raise ValueError(f"floor must be positive and finite, not {floor!r}")
        if int(buffer_size) < 1:
            raise ValueError(f"buffer_size must be at least 1, not {buffer_size!r}")
        self.relative_accuracy, self.floor = a, floor
        self.gamma = (1.0 + a) / (1.0 - a)
        self._log_gamma = math.log(self.gamma)
        self._inv_log_gamma = 1.0 / self._log_gamma
        self._cap = int(buffer_size)
        self._buf = array("d", bytes(8 * self._cap))
        self._i = 0                                 # values waiting in _buf
        self._n = self._zero = self._offset = 0     # folded count, zero bucket, index of _counts[0]
        self._counts = np.zeros(0, dtype=np.int64)
        self._sum = self._comp = 0.0                # Neumaier's compensated sum
        self._min, self._max = math.inf, -math.inf

    # -- the hot path -------------------------------------------------------------------------
    def add(self, x: float) -> None:
        """Count one value (finite; timings are >= 0)."""
        self._buf[self._i] = x
        self._i += 1
        if self._i == self._cap:
            self._fold()

    def extend(self, values: Iterable[float] | np.ndarray) -> None:
        """Count many values at once (numpy, no buffer)."""
        self._fold_values(np.asarray(values, dtype=float).ravel())

    def _fold(self) -> None:
        if self._i:
            v = np.frombuffer(self._buf, dtype=float, count=self._i)
            self._i = 0
            self._fold_values(v)

    def _fold_values(self, v: np.ndarray) -> None:
        if v.size == 0:
            return
        self._n += v.size
        self._add_sum(float(v.sum()), 0.0)
        self._min = min(self._min, float(v.min()))
        self._max = max(self._max, float(v.max()))
        pos = v[v >= self.floor]
        self._zero += v.size - pos.size
        if pos.size:
            lg = np.log(pos)
            lg *= self._inv_log_gamma
            idx = np.floor(lg, out=lg).astype(np.int64)
            lo = int(idx.min())
            b = np.bincount(idx - lo)
            self._cover(lo, lo + b.size)
            self._counts[lo - self._offset:lo - self._offset + b.size] += b

    def _add_sum(self, s: float, comp: float) -> None:
        t = self._sum + s
        if abs(self._sum) >= abs(s):
            self._comp += (self._sum - t) + s
        else:
            self._comp += (s - t) + self._sum
        self._sum = t
        self._comp += comp

    def _cover(self, lo: int, hi: int) -> None:
        """Grow the bucket array to cover the indices [lo, hi)."""
        c, off = self._counts, self._offset
        if c.size == 0:
            self._counts, self._offset = np.zeros(hi - lo, dtype=np.int64), lo
            return
        new_lo, new_hi = min(lo, off), max(hi, off + c.size)
        if new_lo < off or new_hi > off + c.size:
            grown = np.zeros(new_hi - new_lo, dtype=np.int64)
            grown[off - new_lo:off - new_lo + c.size] = c
            self._counts, self._offset = grown, new_lo

    # -- reading ------------------------------------------------------------------------------
    @property
    def count(self) -> int:
        return self._n + self._i

    @property
    def sum(self) -> float:
        self._fold()
        return self._sum + self._comp

    @property
    def mean(self) -> float:
        n = self.count
        return self.sum / n if n else math.nan

    @property
    def min(self) -> float:
        self._fold()
        return self._min if self._n else math.nan

    @property
    def max(self) -> float:
        self._fold()
        return self._max if self._n else math.nan

    @property
    def n_buckets(self) -> int:
        """Length of the bucket array (the state that depends on the data)."""
        return int(self._counts.size)

    @property
    def nbytes(self) -> int:
        """Bytes of the bucket counts and the buffer."""
        return int(self._counts.nbytes) + self._cap * self._buf.itemsize

    def quantile(self, q: float) -> float:
        """The q-th percentile (0..100), within the relative accuracy (see the module)."""
        return self.quantiles([q])[0]

    def quantiles(self, qs: Iterable[float]) -> list[float]:
        """The percentiles ``qs`` (each 0..100) as a list of floats; NaNs if empty."""
        q = np.asarray(list(qs), dtype=float)
        if np.any(np.isnan(q)) or np.any((q < 0) | (q > 100)):
            raise ValueError(f"percentiles must be in [0, 100], not {q.tolist()}")
        self._fold()
        n = self._n
        if n == 0:
            return [math.nan] * q.size
        rank = np.clip(np.ceil(n * (q / 100.0)), 1, n).astype(np.int64)
        j = np.searchsorted(np.cumsum(self._counts), rank - self._zero, side="left")
        est = 2.0 / (self.gamma + 1.0) * np.exp((self._offset + j + 1) * self._log_gamma)
        est = np.where(rank <= self._zero, 0.0, est)
        est = np.clip(est, self._min, self._max)
        est = np.where(rank == 1, self._min, np.where(rank == n, self._max, est))
        return [float(x) for x in est]

    def __repr__(self) -> str:
        return (f"TimingHistogram(count={self.count}, mean={self.mean:.6g}, min={self.min:.6g}, "
                f"max={self.max:.6g}, buckets={self.n_buckets})")

    # -- combining and handing over -----------------------------------------------------------
    def merge(self, other: TimingHistogram) -> TimingHistogram:
        """Add ``other``'s values to this histogram (in place; returns self). Both must have
        the same relative accuracy and floor."""
        if (other.relative_accuracy, other.floor) != (self.relative_accuracy, self.floor):
            raise ValueError("cannot merge histograms of different relative_accuracy or floor")
        self._fold()
        other._fold()
        if other._n == 0:
            return self
        self._n += other._n
        self._zero += other._zero
        self._add_sum(other._sum, other._comp)
        self._min, self._max = min(self._min, other._min), max(self._max, other._max)
        if other._counts.size:
            lo = other._offset
            self._cover(lo, lo + other._counts.size)
            self._counts[lo - self._offset:lo - self._offset + other._counts.size] += other._counts
        return self

    def to_dict(self) -> dict[str, Any]:
        """The state as JSON-able numbers (min and max None when empty)."""
        self._fold()
        empty = self._n == 0
        return {"relative_accuracy": self.relative_accuracy, "floor": self.floor, "count": self._n,
                "sum": self._sum + self._comp, "min": None if empty else self._min,
                "max": None if empty else self._max, "zero_count": self._zero, "offset": self._offset,
                "counts": [int(c) for c in self._counts]}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TimingHistogram:
        """The histogram :meth:`to_dict` described; ValueError if ``d`` is not consistent."""
        try:
            h = cls(d["relative_accuracy"], d["floor"])
            counts = np.asarray(d["counts"], dtype=float).ravel()
            h._restore(d["count"], d["sum"], d["min"], d["max"], d["zero_count"], d["offset"], counts)
        except (KeyError, TypeError) as exc:
            raise ValueError(f"not a TimingHistogram: {type(exc).__name__}: {exc}") from None
        return h

    def to_array(self) -> np.ndarray:
        """The state as one float64 array (a tag, the header, the counts) for ``np.save``."""
        d = self.to_dict()
        head = [_TAG] + [math.nan if d[k] is None else float(d[k]) for k in _HEADER[1:]]
        return np.concatenate([np.array(head), self._counts.astype(float)])

    @classmethod
    def from_array(cls, a: np.ndarray) -> TimingHistogram:
        """The histogram :meth:`to_array` wrote; ValueError if ``a`` is not one."""
        a = np.asarray(a)
        if a.ndim != 1 or a.dtype.kind != "f" or a.size < len(_HEADER) or a[0] != _TAG:
            raise ValueError("not a TimingHistogram array (a raw sample array from before, or another file)")
        head = dict(zip(_HEADER, a[:len(_HEADER)].tolist(), strict=True))
        h = cls(head["relative_accuracy"], head["floor"])
        mn, mx = (None if math.isnan(head[k]) else head[k] for k in ("min", "max"))
        h._restore(head["count"], head["sum"], mn, mx, head["zero_count"], head["offset"], a[len(_HEADER):])
        return h

    def _restore(self, n: Any, s: Any, mn: Any, mx: Any, zero: Any, offset: Any, counts: np.ndarray) -> None:
        ints = np.array([n, zero, offset], dtype=float)
        if (not np.all(np.isfinite(ints)) or np.any(ints != np.round(ints)) or np.any(counts < 0)
                or np.any(counts != np.round(counts)) or ints[0] < 0 or ints[1] < 0):
            raise ValueError("not a TimingHistogram: counts must be non-negative integers")
        n, zero, offset = (int(x) for x in ints)
        if n != zero + int(counts.sum()):
            raise ValueError(f"not a TimingHistogram: count {n} is not the buckets' total")
        if n and (mn is None or mx is None or not float(mn) <= float(mx)):
            raise ValueError("not a TimingHistogram: min and max missing or out of order")
        self._n, self._zero, self._offset = n, zero, offset
        self._counts = counts.astype(np.int64)
        self._sum = float(s)
        if n:
            self._min, self._max = float(mn), float(mx)
