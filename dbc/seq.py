"""Sequence counters: Seq = k mod 65536 on every frame (mod 256 on the 8-bit ``Adc_Seq`` of the
compact measurement frame), and frames that take effect at a sample.

``HIL_Ref`` and ``HIL_Param`` take effect at the sample their ``Seq`` names: in one process
the manager sends them just before that sample's measurement; across processes it sends
them ahead (a look-ahead window), and the receiver holds them until the sample comes. A
frame whose sample has already passed (it came late) takes effect at once.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

MOD = 1 << 16
HALF = 1 << 15
#: Messages whose counter is not 16 bits: their modulus.
SEQ_MOD: dict[str, int] = {"BENCH_Adc": 1 << 8}


def seq_ahead(seq: int, k: int, mod: int = MOD) -> int:
    """How many samples sample ``seq`` (mod ``mod``, 2^16 by default) lies after sample ``k``:
    in [-mod/2, mod/2)."""
    d = (seq - k) % mod
    return d - mod if d >= mod >> 1 else d


class PendingBySeq:
    """Items that become due at a sample, in arrival order."""

    __slots__ = ("items",)

    def __init__(self) -> None:
        self.items: list[tuple[int, Any]] = []

    def add(self, seq: int, item: Any) -> None:
        self.items.append((seq, item))

    def due(self, k: int) -> Iterator[Any]:
        """Remove and yield, in arrival order, the items due at or before sample ``k``."""
        if not self.items:
            return
        keep, now = [], []
        for entry in self.items:
            if seq_ahead(entry[0], k) <= 0:
                now.append(entry[1])
            else:
                keep.append(entry)
        self.items = keep
        yield from now


def unwrap(seqs: Any, mod: int = MOD) -> Any:
    """Sample indices from a sequence of counters modulo ``mod`` (2^16 by default; numpy array
    in, int64 array out)."""
    import numpy as np
    s = np.asarray(seqs, dtype=np.int64)
    if s.size == 0:
        return s
    d = np.diff(s)
    half = mod >> 1
    wraps = np.concatenate([[0], np.cumsum(np.where(d < -half, mod, 0) - np.where(d > half, mod, 0))])
    return s + wraps


def unwrap_by_reference(seqs: Any, ts: Any, ref_ts: Any, ref_k: Any, mod: int) -> Any:
    """Sample indices from counters modulo a small ``mod`` (the 8-bit ``Adc_Seq``) that may jump by
    more than half their range (a bus-off): unwrapped frame to frame, then each frame moved by the
    multiple of ``mod`` that brings it nearest to the sample ``ref_k`` of the reference frame nearest
    to it in the trace (the bench's heartbeat, which carries k, every 10 ms: always within 128
    samples). Timestamps are only compared with each other, so wall-clock traces work too."""
    return nearest_reference(unwrap(seqs, mod), ts, ref_ts, ref_k, mod)


def nearest_reference(idx: Any, ts: Any, ref_ts: Any, ref_k: Any, mod: int) -> Any:
    """The second step of :func:`unwrap_by_reference`: each frame's unwrapped index ``idx`` moved by
    the multiple of ``mod`` that brings it nearest to the reference sample nearest in time (frame by
    frame, so that it can be applied to a long trace a piece at a time)."""
    import numpy as np
    idx = np.asarray(idx, dtype=np.int64)
    rt = np.asarray(ref_ts, dtype=np.float64)
    if idx.size == 0 or rt.size == 0:
        return idx
    t = np.asarray(ts, dtype=np.float64)
    j = np.clip(np.searchsorted(rt, t), 1, rt.size) - 1
    nxt = np.minimum(j + 1, rt.size - 1)
    j = np.where(np.abs(rt[nxt] - t) < np.abs(t - rt[j]), nxt, j)
    k_ref = np.asarray(ref_k, dtype=np.int64)[j]
    return idx + np.rint((k_ref - idx) / mod).astype(np.int64) * mod
