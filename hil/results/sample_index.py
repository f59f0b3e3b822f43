"""Where each decoded frame of a message lands in the signal table: its sample index k.

A message's rows are read a piece at a time (:data:`CHUNK` rows), their sequence counters
unwrapped across the pieces (:func:`dbc.seq.unwrap` carried over; the 8-bit ``Adc_Seq`` put
right by the bench's heartbeat, :func:`dbc.seq.nearest_reference`), so that the memory this
takes does not grow with the run. What is kept: for each block of :data:`BLOCK` samples, the
span of rows that land in it, and the rows' indices in a temporary file, unless row j is
sample j for every row (a complete message in order, the common case: nothing is kept).
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, BinaryIO

import numpy as np

from dbc.seq import MOD, SEQ_MOD, nearest_reference

BLOCK = 1 << 16         # samples a block of the signal table holds (6.5 s at 10 kHz)
CHUNK = 1 << 18         # rows read at a time while indexing


@dataclass
class RowIndex:
    """The sample index of one message's rows."""

    rows: Any
    identity: bool = True            # row j is sample j for every row, and every sample has one
    spans: dict[int, tuple[int, int]] = field(default_factory=dict)    # block -> rows [lo, hi)
    last: dict[int, tuple[int, int]] = field(default_factory=dict)     # block -> (k, row) of its latest sample
    file: BinaryIO | None = None     # int64 sample index of every row (when not identity)
    back: int = 0                    # rows whose sample is before the previous row's (reordered)
    valid: int = 0                   # rows that land in the table
    first: int | None = None         # the earliest and the latest sample a row lands on
    latest: int | None = None

    def idx(self, lo: int, hi: int) -> np.ndarray:
        """The sample index of rows [lo, hi)."""
        if self.file is None:
            return np.arange(lo, hi, dtype=np.int64)
        self.file.seek(8 * lo)
        return np.fromfile(self.file, dtype=np.int64, count=hi - lo)

    def select(self, b: int, k0: int, k1: int) -> tuple[np.ndarray, np.ndarray] | None:
        """(rows, their samples) of the rows that land in block b's samples [k0, k1), in row
        order; None if none does."""
        span = self.spans.get(b)
        if span is None:
            return None
        lo, hi = span
        idx = self.idx(lo, hi)
        sel = np.flatnonzero((idx >= k0) & (idx < k1))
        return sel + lo, idx[sel]

    def carry(self, b: int) -> int | None:
        """The row that holds the value entering block b (a held message): the latest sample's
        row (the last such row) of the nearest earlier block that has one; None if none has."""
        earlier = [c for c in self.last if c < b]
        return self.last[max(earlier)][1] if earlier else None


def column_of(rows: Any, j: int, lo: int = 0, hi: int | None = None, raw: bool = False) -> np.ndarray:
    """Rows [lo, hi) of column j of a ColumnTable or a 2-D array (physical, or raw values)."""
    if hasattr(rows, "column"):
        return rows.raw(j, lo, hi) if raw else rows.column(j, lo, hi)
    return np.asarray(rows)[lo:hi, j]


def build_index(name: str, rows: Any, n: int, ref: tuple[np.ndarray, np.ndarray] | None) -> RowIndex:
    """The :class:`RowIndex` of a message's rows for a table of ``n`` samples; ``ref`` the
    heartbeat's (timestamps, k) for a message whose counter is short (:data:`dbc.seq.SEQ_MOD`)."""
    out = RowIndex(rows)
    total = len(rows)
    mod = SEQ_MOD.get(name, MOD)
    prev, wraps = None, 0
    f = tempfile.TemporaryFile()
    identity = total == n
    last = None
    for lo in range(0, total, CHUNK):
        hi = min(total, lo + CHUNK)
        s = column_of(rows, 1, lo, hi, raw=True).astype(np.int64)
        d = np.diff(s, prepend=s[0] if prev is None else prev)
        idx = s + wraps + np.cumsum(np.where(d < -(mod >> 1), mod, 0) - np.where(d > mod >> 1, mod, 0))
        wraps, prev = int(idx[-1] - s[-1]), int(s[-1])
        if name in SEQ_MOD and ref is not None:
            idx = nearest_reference(idx, column_of(rows, 0, lo, hi), ref[0], ref[1], mod)
        identity = identity and bool(np.array_equal(idx, np.arange(lo, hi)))
        _note_order(out, idx, last, n)
        last = int(idx[-1])
        idx.astype(np.int64).tofile(f)
        _note_blocks(out, idx, lo, n)
    if identity:
        f.close()
    else:
        f.flush()
        out.file, out.identity = f, False
    return out


def _note_order(out: RowIndex, idx: np.ndarray, last: int | None, n: int) -> None:
    """Count the steps back between consecutive rows (from the previous piece's last row on), the
    rows that land in the table, and the earliest and latest sample they land on."""
    d = np.diff(idx, prepend=idx[0] if last is None else last)
    out.back += int(np.count_nonzero(d < 0))
    ok = idx[(idx >= 0) & (idx < n)]
    if ok.size:
        out.valid += int(ok.size)
        lo, hi = int(ok.min()), int(ok.max())
        out.first = lo if out.first is None else min(out.first, lo)
        out.latest = hi if out.latest is None else max(out.latest, hi)


def distinct(ix: RowIndex, bounds: Callable[[int], tuple[int, int]]) -> int:
    """How many samples have at least one row."""
    if ix.file is None:
        return ix.valid
    total = 0
    for b in ix.spans:
        got = ix.select(b, *bounds(b))
        if got is not None:
            total += int(np.unique(got[1]).size)
    return total


def _note_blocks(out: RowIndex, idx: np.ndarray, lo: int, n: int) -> None:
    """Widen each block's row span by the rows [lo, lo + len(idx)) that land in it, and note
    its latest sample (the last row of it)."""
    row = np.flatnonzero((idx >= 0) & (idx < n))
    if not row.size:
        return
    k = idx[row]
    order = np.lexsort((row, k))            # by sample, then by row
    k, row = k[order], row[order] + lo
    blk = k // BLOCK
    firsts = np.flatnonzero(np.r_[True, blk[1:] != blk[:-1]])
    lasts = np.r_[firsts[1:] - 1, len(blk) - 1]
    for a, z in zip(firsts.tolist(), lasts.tolist(), strict=True):
        b = int(blk[a])
        r_lo, r_hi = int(row[a:z + 1].min()), int(row[a:z + 1].max()) + 1
        old = out.spans.get(b)
        out.spans[b] = (r_lo, r_hi) if old is None else (min(old[0], r_lo), max(old[1], r_hi))
        best = (int(k[z]), int(row[z]))
        if b not in out.last or best > out.last[b]:
            out.last[b] = best
