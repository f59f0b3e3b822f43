"""ASAM MDF 4.10 (needs asammdf, the ``mf4`` extra): one channel group, its time master channel
``time`` being column ``t``, appended a block at a time; each channel carries its column's unit
and comment. A decoded column is stored as its raw integers with a linear conversion and
invalidation bits (as a logger writes a CAN signal), a computed one as float64."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from hil.errors import HilError
from hil.results.formats.view import TableView
from hil.results.units import NONE, ColumnInfo

SUFFIX = ".mf4"
NEEDS = ("asammdf", "mf4")
SIDECARS = ()
_MASTER = (2, 3)             # MF4 channel types of a master channel (real, virtual)
_NEEDED = "signals format 'mf4' needs asammdf: pip install '.[mf4]'"


def mf4_master_info(mdf: Any, info: ColumnInfo) -> None:
    """Unit and comment of the time master channel of every channel group of an asammdf MDF."""
    for group in mdf.groups:
        for ch in group.channels:
            if ch.channel_type in _MASTER:
                ch.unit, ch.comment = info.unit or "s", info.comment


def write(path: Path, signals: Mapping[str, np.ndarray], info: Mapping[str, ColumnInfo],
          name: str | None = None) -> None:
    """Every column but ``t`` as a channel over the master ``t``, appended a block at a time: a
    decoded column as its raw integers with a linear conversion (physical = raw * scale + offset)
    and invalidation bits where no frame gave a value, a computed one as float64."""
    try:
        from asammdf import MDF, Signal
    except ImportError:
        raise HilError(_NEEDED) from None
    v = TableView(signals)
    cols = [c for c in v.names if c != "t"]
    mdf = MDF(version="4.10")
    for b in range(max(1, v.n_blocks)):     # (an empty table: one empty group)
        t = np.asarray(v.block("t", b), dtype=float)
        parts = [_part(v, c, b) for c in cols]
        if b == 0:
            mdf.append([Signal(x, t, name=c, unit=info[c].unit, comment=info[c].comment, invalidation_bits=inv,
                               **({"conversion": conv} if conv else {}))
                        for c, (x, inv, conv) in zip(cols, parts, strict=True)], comment="sensorless-hil-rig signals")
        else:
            mdf.extend(0, [(t, None), *((x, inv) for x, inv, _ in parts)])
    mf4_master_info(mdf, info.get("t", NONE))
    mdf.save(path, overwrite=True)
    mdf.close()


def _part(v: TableView, c: str, b: int) -> tuple[np.ndarray, np.ndarray | None, dict | None]:
    """(samples, invalidation bits, conversion) of a column over block b."""
    if v.recipe(c) is not None:
        return np.asarray(v.block(c, b), dtype=float), None, None
    _, scale, offset = v.scaling(c)
    raw, present = v.raw(c, b)
    return raw, (None if present is None else ~present), {"a": scale, "b": offset}


def read(path: Path) -> dict[str, np.ndarray]:
    """The channels of a file of one channel group (as :func:`write` writes), the master as
    ``t``, in the file's order (that of :func:`read_units`): physical float64 values (a raw
    channel through its linear conversion, as the codec computes it), NaN where invalid."""
    try:
        from asammdf import MDF
        from asammdf.blocks.utils import MdfException
    except ImportError:
        raise HilError(_NEEDED) from None
    try:
        mdf = MDF(path)
    except MdfException as exc:
        raise ValueError(str(exc)) from None
    with mdf:
        if len(mdf.groups) != 1:
            raise ValueError(f"{len(mdf.groups)} channel groups (a signal table has one)")
        channels = mdf.groups[0].channels
        idx = [j for j, ch in enumerate(channels) if ch.channel_type not in _MASTER]
        sel = dict(zip(idx, mdf.select([(None, 0, j) for j in idx], raw=True), strict=True))
        out: dict[str, np.ndarray] = {}
        for j, ch in enumerate(channels):
            col = mdf.get_master(0) if ch.channel_type in _MASTER else _physical(sel[j])
            # a contiguous copy, without the unit asammdf keeps in the dtype's metadata
            out.setdefault("t" if ch.channel_type in _MASTER else ch.name,
                           np.ascontiguousarray(col, dtype=col.dtype.str))
    return out


def _physical(s: Any) -> np.ndarray:
    """A selected raw channel's physical values."""
    x = np.asarray(s.samples)
    conv = s.conversion
    if conv is not None and getattr(conv, "conversion_type", None) == 1:      # linear: a * raw + b
        x = x.astype(np.float64)
        if conv.a != 1.0:
            x *= conv.a
        if conv.b != 0.0:
            x += conv.b
    elif conv is not None:
        x = s.physical().samples
    if s.invalidation_bits is not None and np.any(s.invalidation_bits):
        x = x.astype(np.float64)
        x[np.asarray(s.invalidation_bits)] = np.nan
    return x


def read_units(path: Path) -> dict[str, ColumnInfo]:
    """Each channel's unit and comment (the master channel's as ``t``)."""
    from asammdf import MDF
    out: dict[str, ColumnInfo] = {}
    with MDF(path) as mdf:
        for group in mdf.groups:
            for ch in group.channels:
                name = "t" if ch.channel_type in _MASTER else ch.name
                out.setdefault(name, ColumnInfo(ch.unit or "", ch.comment or ""))
    return out
