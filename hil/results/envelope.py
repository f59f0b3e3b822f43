"""Decimation for drawing only: each line of a figure as its min/max envelope.

A figure 880 pixels wide cannot show 100 000 samples, and drawing them all is what made the
figures of a 10 s run cost a second. Striding (every n-th sample) is cheap but aliases: the
PWM ripple of the currents or a one-sample spike of the turnaround vanishes or turns into a
slow wave. The envelope keeps, for each of ``bins`` equal runs of samples, its smallest and its
largest value at the times they occur, in their order (the M4 idea of Jugel et al., VLDB 2014,
without the first and last points, which a line through ~2 points per pixel column does not
need). What the eye sees, the extremes and the band a ripple fills, is the full signal's;
metrics never use this (they read the whole columns).

A :class:`~hil.results.signals.SignalTable` is read a block at a time, so a figure of an
hour's run never holds a whole column.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

BINS = 1000     # bins per line: at most 2000 points (the figures are 880 px wide at 110 dpi)


class Envelope:
    """The min/max envelope of a table's columns, for drawing: :meth:`xy` gives a line's points.

    ``sig`` is a SignalTable (read by blocks) or a mapping of equal-length arrays with a ``t``
    column (a decoded trace's table); a table of at most ``bins`` samples is drawn whole."""

    def __init__(self, sig: Mapping[str, np.ndarray], bins: int = BINS) -> None:
        self.sig = sig
        self.blocked = hasattr(sig, "blocks")
        self.n = int(sig.n) if self.blocked else len(sig["t"])
        self.size = max(1, -(-self.n // bins))      # samples per bin (the last bin may be short)
        self._t = self._column("t")
        self.T_s = float(sig.T_s) if hasattr(sig, "T_s") else (
            float(self._t[1] - self._t[0]) if len(self._t) > 1 else 0.0)

    def __contains__(self, key: object) -> bool:
        return key in self.sig

    def xy(self, key: str, minus: str | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The points (t, value) of column ``key``, or of ``key - minus`` (an estimation error:
        its extremes are not the difference of the two columns' extremes)."""
        if self.size == 1:
            y = self._column(key) if minus is None else self._column(key) - self._column(minus)
            return self._t, y
        idx, y = self._extremes(key, minus)
        return self._t_at(idx), y

    # -- reading ----------------------------------------------------------------------------------
    def _chunks(self, keys: tuple[str, ...]):
        """(k0, tuple of arrays) of ``keys``, by blocks (the whole columns for a plain mapping)."""
        if self.blocked:
            for k0, blk in self.sig.blocks(keys):
                yield k0, tuple(blk[k] for k in keys)
        else:
            yield 0, tuple(np.asarray(self.sig[k]) for k in keys)

    def _column(self, key: str) -> np.ndarray:
        if not self.blocked:
            return np.asarray(self.sig[key])
        if self.size > 1 and key == "t":     # only the envelope's sample times are needed
            return np.empty(0)
        parts = [c[0] for _, c in self._chunks((key,))]
        return np.concatenate(parts) if parts else np.empty(0)

    def _t_at(self, idx: np.ndarray) -> np.ndarray:
        if self.blocked:
            return idx * float(self.sig.T_s)
        return self._t[idx]

    def _extremes(self, key: str, minus: str | None) -> tuple[np.ndarray, np.ndarray]:
        """Sample indices and values of each bin's minimum and maximum, in time order."""
        keys = (key,) if minus is None else (key, minus)
        b = self.size
        idx_parts: list[np.ndarray] = []
        val_parts: list[np.ndarray] = []
        carry = np.empty(0)
        carry_k0 = 0
        for k0, cols in self._chunks(keys):
            y = cols[0] if minus is None else cols[0] - cols[1]
            if len(carry):                  # a bin split between two blocks
                y = np.concatenate((carry, y))
                k0 = carry_k0
            full = (len(y) // b) * b
            if full:
                self._bins(y[:full], k0, idx_parts, val_parts)
            carry, carry_k0 = y[full:], k0 + full
        if len(carry):
            self._bins(carry, carry_k0, idx_parts, val_parts)
        if not idx_parts:
            return np.empty(0, dtype=np.int64), np.empty(0)
        return np.concatenate(idx_parts), np.concatenate(val_parts)

    def _bins(self, y: np.ndarray, k0: int, idx_parts: list, val_parts: list) -> None:
        """Append the extremes of ``y`` (whole bins, or one short last bin) starting at sample k0."""
        b = min(self.size, len(y))
        rows = y.reshape(-1, b)
        gaps = np.isnan(rows)
        if gaps.any():      # a missing sample (a decimated or lost frame) is skipped; an empty bin is a gap
            i_lo = np.argmin(np.where(gaps, np.inf, rows), axis=1)
            i_hi = np.argmax(np.where(gaps, -np.inf, rows), axis=1)
        else:
            i_lo, i_hi = np.argmin(rows, axis=1), np.argmax(rows, axis=1)
        first = np.minimum(i_lo, i_hi)
        second = np.maximum(i_lo, i_hi)
        r = np.arange(len(rows))
        idx = np.empty(2 * len(rows), dtype=np.int64)
        idx[0::2], idx[1::2] = k0 + b * r + first, k0 + b * r + second
        val = np.empty(2 * len(rows))
        val[0::2], val[1::2] = rows[r, first], rows[r, second]
        idx_parts.append(idx)
        val_parts.append(val)


def line(ax: Any, env: Envelope, key: str, *style: Any, minus: str | None = None, **kw: Any) -> None:
    """Draw column ``key`` (or ``key - minus``) of ``env`` on ``ax`` with matplotlib's ``style``."""
    ax.plot(*env.xy(key, minus), *style, **kw)
