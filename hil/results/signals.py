"""The signal table of a run: one row per sample k, one column per decoded signal.

Per-sample frames (``BENCH_Adc`` or ``BENCH_Meas``, ``BENCH_Truth``, ``TGT_Pwm``, ``TGT_Telemetry``) land on
the row of their sample, found from their sequence counter (unwrapped), not from their
timestamp, so that a trace with wall-clock timestamps (a real bus, processes) gives the same
table; NaN where a frame is absent (e.g. decimated telemetry). The references (``HIL_Ref``)
are held from the sample their Seq names on. Derived physical columns are added:
measured phase currents, torque and DC link in SI units (through the firmware's
calibration), the true flux magnitude, and the reference speed. Written as NPZ (default),
CSV, MATLAB .mat, Parquet (needs pyarrow, the ``parquet`` extra) or MF4 (needs asammdf, the
``mf4`` extra), each with every column's unit and description: a DBC signal's from the DBC, a
derived column's from :attr:`SignalTable.DERIVED` (each format's module in
:mod:`hil.results.formats` says how it holds them; :func:`hil.results.units.read_units` reads
them back).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from dbc.seq import SEQ_MOD
from hil.errors import HilError
from hil.results import derived, units
from hil.results.formats import FORMATS, read_with, sidecars
from hil.results.sample_index import BLOCK, RowIndex, build_index, column_of, distinct
from hil.results.units import ColumnInfo

PER_SAMPLE = ("BENCH_Meas", "BENCH_Adc", "BENCH_Truth", "TGT_Pwm", "TGT_Telemetry")
HELD = ("HIL_Ref", "BENCH_Aux")
SIGNAL_FORMATS = tuple(FORMATS)


def sample_index(timestamps: np.ndarray, T_s: float, t0: float = 0.0) -> np.ndarray:
    """Sample index of frames stamped t_k (+ up to a period): floor((t - t0)/T_s)."""
    return np.floor((timestamps - t0) / T_s + 1e-6).astype(np.int64)


class SignalTable(Mapping):
    """The signal table as a read-only mapping name -> column, built from the per-message tables
    (``(names, rows)`` with rows a 2-D array or a :class:`~hil.traces.columns.ColumnTable`) a
    block of :data:`BLOCK` samples at a time: :meth:`blocks` and :meth:`block` give the table in
    pieces, so that writing it or computing its metrics holds a few blocks, never a whole column,
    however long the run; ``table[name]`` builds the whole column (for figures of short runs,
    tests and small tables; the last :attr:`CACHED` are kept). :meth:`raw_block` and
    :meth:`scaling` give a decoded column's raw values and how they map to physical ones, and
    :meth:`recipes` how the computed columns are computed (the signals files store those).
    ``dbc``: the DBC the tables were decoded with (the rig's when None), for the units and
    comments :func:`write_signals` exports."""

    CACHED = 4
    CACHED_BLOCKS = 48

    #: Unit and description of each column computed here rather than decoded from the DBC.
    DERIVED: Mapping[str, ColumnInfo] = {
        "t": ColumnInfo("s", "Time of sample k: k*T_s from the start of the run."),
        "k": ColumnInfo("", "Sample index k (from the frames' sequence counters, unwrapped)."),
        "Tru_FluxMag": ColumnInfo("Wb", "Magnitude of the true scaled rotor flux: hypot(Tru_PsiA, Tru_PsiB)."),
        "Meas_Ia": ColumnInfo("A", "Measured phase-a current: Meas_IaAdc through the firmware's calibration."),
        "Meas_Ib": ColumnInfo("A", "Measured phase-b current: Meas_IbAdc through the firmware's calibration."),
        "Meas_Torque": ColumnInfo("N.m", "Measured torque (the brake's torque sensor): Meas_TorqueAdc through "
                                         "the firmware's calibration."),
        "Meas_Vdc": ColumnInfo("V", "Measured DC-link voltage: Meas_VdcAdc through the firmware's calibration."),
    }

    def __init__(self, tables: Mapping[str, tuple[tuple[str, ...], Any]], T_s: float,
                 n_samples: int, calibration: dict[str, float] | None = None,
                 dbc: str | Path | None = None) -> None:
        self.tables = tables
        self.T_s = T_s
        self.n = n_samples
        self.calibration = calibration
        self.dbc = dbc
        self._where: dict[str, tuple[str, int]] = {}
        for name in PER_SAMPLE + HELD:
            if name in tables:
                cols = tables[name][0]
                for j, c in enumerate(cols[1:], 1):
                    self._where[c] = (name, j)
        self._derived: dict[str, tuple[str, ...]] = {}
        if "Tru_PsiA" in self._where:
            self._derived["Tru_FluxMag"] = ("Tru_PsiA", "Tru_PsiB")
        if calibration:     # the rig-2025 layout's BENCH_Meas, or BENCH_Adc with BENCH_Aux (held)
            for out, srcs in (("Meas_Ia", ("Meas_IaAdc", "Adc_IaAdc")), ("Meas_Ib", ("Meas_IbAdc", "Adc_IbAdc")),
                              ("Meas_Torque", ("Meas_TorqueAdc", "Aux_TorqueAdc")),
                              ("Meas_Vdc", ("Meas_VdcAdc", "Aux_VdcAdc"))):
                src = next((x for x in srcs if x in self._where and len(self.tables[self._where[x][0]][1])), None)
                if src is not None:
                    self._derived[out] = (src,)
        self._recipes = derived.recipes(T_s, self._derived, calibration)
        self._keys = ("t", "k", *self._where, *self._derived)
        self._keyset = frozenset(self._keys)
        self._index: dict[str, RowIndex] = {}
        self._recent: OrderedDict[str, np.ndarray] = OrderedDict()      # the last CACHED columns
        self._blocks: OrderedDict[tuple[str, int], np.ndarray] = OrderedDict()

    def __len__(self) -> int:
        return len(self._keys)

    def __iter__(self) -> Iterator[str]:
        return iter(self._keys)

    def __contains__(self, key: object) -> bool:
        return key in self._keyset

    @property
    def n_blocks(self) -> int:
        return -(-self.n // BLOCK)

    def bounds(self, b: int) -> tuple[int, int]:
        """Samples [k0, k1) of block b."""
        return b * BLOCK, min(self.n, (b + 1) * BLOCK)

    def _rows(self, name: str) -> RowIndex:
        r = self._index.get(name)
        if r is None:
            rows = self.tables[name][1]
            ref = None
            if name in SEQ_MOD and "BENCH_Status" in self.tables:   # a short counter: the heartbeat has k
                hb = self.tables["BENCH_Status"][1]
                ref = (column_of(hb, 0), column_of(hb, 2))
            r = self._index[name] = build_index(name, rows, self.n, ref)
        return r

    def __getitem__(self, key: str) -> np.ndarray:
        """The whole column (a cached one is shared: do not modify it in place)."""
        col = self._recent.get(key)
        if col is not None:
            self._recent.move_to_end(key)
            return col
        if key not in self._keyset:
            raise KeyError(key)
        col = self._whole(key)
        self._recent[key] = col
        if len(self._recent) > self.CACHED:
            self._recent.popitem(last=False)
        return col

    def _whole(self, key: str) -> np.ndarray:
        if self.n_blocks <= 1:
            return self.block(key, 0) if self.n else np.empty(0)
        return np.concatenate([self.block(key, b) for b in range(self.n_blocks)])

    def items(self) -> Iterator[tuple[str, np.ndarray]]:        # type: ignore[override]
        """Every (name, whole column), built one at a time and not cached."""
        for key in self._keys:
            col = self._recent.get(key)
            yield key, (col if col is not None else self._whole(key))

    def values(self) -> Iterator[np.ndarray]:                    # type: ignore[override]
        for _, col in self.items():
            yield col

    def blocks(self, keys: Iterable[str] | None = None) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
        """(k0, {name: samples [k0, k1) of the column}) for each block in turn, of ``keys`` (those
        in the table; every column when None)."""
        keys = [k for k in (self._keys if keys is None else keys) if k in self._keyset]
        for b in range(self.n_blocks):
            yield b * BLOCK, {k: self.block(k, b) for k in keys}

    def block(self, key: str, b: int) -> np.ndarray:
        """Samples [k0, k1) of a column (:meth:`bounds`), physical values, NaN where no frame
        gave one (a cached block is shared: do not modify it in place)."""
        got = self._blocks.get((key, b))
        if got is not None:
            self._blocks.move_to_end((key, b))
            return got
        k0, k1 = self.bounds(b)
        if key in self._recipes:
            col = derived.compute(self._recipes[key], k0, k1, lambda src: self.block(src, b))
        elif key in self._where:
            raw, present = self.raw_block(key, b, physical=True)
            col = raw if present is None else np.where(present, raw, np.nan)
        else:
            raise KeyError(key)
        self._blocks[(key, b)] = col
        if len(self._blocks) > self.CACHED_BLOCKS:
            self._blocks.popitem(last=False)
        return col

    def scaling(self, key: str) -> tuple[np.dtype, float, float] | None:
        """(raw dtype, scale, offset) of a decoded column (physical = raw * scale + offset); None
        for a computed one (:meth:`recipes`)."""
        if key not in self._where:
            return None
        name, j = self._where[key]
        rows = self.tables[name][1]
        if hasattr(rows, "dtypes"):
            return (rows.dtypes[j], *rows.scaling[j])
        return np.dtype("<f8"), 1.0, 0.0

    def complete(self, key: str) -> bool:
        """Whether every sample of the column has its own frame, in order (a computed column: its
        sources'); a held message's only if it has a frame every sample."""
        if key in self._recipes:
            return all(self.complete(s) for s in self._recipes[key]["of"])
        return self._rows(self._where[key][0]).identity

    def sequence(self) -> dict[str, dict[str, int]]:
        """Per per-sample message with frames: its rows; from its counters the samples between its
        first and its last frame that no frame gave (lost, or never sent: ``gaps``), the frames of a
        sample already given (``repeats``) and the frames that came after a later sample's
        (``out_of_order``)."""
        out = {}
        for name in PER_SAMPLE:
            if name in self.tables and len(self.tables[name][1]):
                r = self._rows(name)
                have = distinct(r, self.bounds)
                span = 0 if r.first is None else r.latest - r.first + 1
                out[name] = {"frames": len(self.tables[name][1]), "gaps": span - have, "repeats": r.valid - have,
                             "out_of_order": r.back}
        return out

    def recipes(self) -> dict[str, dict[str, Any]]:
        """How each computed column (``t``, ``k``, the derived ones) is computed
        (:func:`hil.results.derived.compute`)."""
        return dict(self._recipes)

    def raw_block(self, key: str, b: int, physical: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
        """(values, present) of a decoded column over block b: raw values (physical ones with
        ``physical``), and which samples had a frame (None: all of them); an absent sample's value
        is 0. A held message (``HIL_Ref``, ``BENCH_Aux``) holds its latest frame's value."""
        name, j = self._where[key]
        k0, k1 = self.bounds(b)
        ix = self._rows(name)
        if ix.identity:
            return column_of(ix.rows, j, k0, k1, raw=not physical), None
        dtype = np.float64 if physical else self.scaling(key)[0]
        vals = np.zeros(k1 - k0, dtype)
        present = np.zeros(k1 - k0, bool)
        got = ix.select(b, k0, k1)
        if name in HELD:
            self._hold(ix, j, b, k0, got, vals, present, physical)
        elif got is not None:
            rows, idx = got
            vals[idx - k0] = _gather(ix.rows, j, rows, raw=not physical)
            present[idx - k0] = True
        return vals, present

    @staticmethod
    def _hold(ix: RowIndex, j: int, b: int, k0: int, got: tuple[np.ndarray, np.ndarray] | None,
              vals: np.ndarray, present: np.ndarray, physical: bool) -> None:
        """Fill a held message's block: each sample the value of the latest frame at or before it."""
        c = ix.carry(b)
        if c is not None:
            vals[:] = column_of(ix.rows, j, c, c + 1, raw=not physical)[0]
            present[:] = True
        if got is None:
            return
        rows, idx = got
        order = np.argsort(idx, kind="stable")
        rows, idx = rows[order], idx[order]
        pos = np.searchsorted(idx, np.arange(k0, k0 + len(vals)), side="right") - 1
        have = pos >= 0
        v = _gather(ix.rows, j, rows, raw=not physical)
        vals[have] = v[pos[have]]
        present[have] = True


def _gather(rows: Any, j: int, which: np.ndarray, raw: bool) -> np.ndarray:
    """Column j's values at the rows ``which`` (ascending or not), read as one span."""
    if not len(which):
        return column_of(rows, j, 0, 0, raw=raw)
    lo, hi = int(which.min()), int(which.max()) + 1
    return column_of(rows, j, lo, hi, raw=raw)[which - lo]


def column_info(names: Iterable[str], dbc: str | Path | None = None) -> dict[str, ColumnInfo]:
    """Unit and description of each column named: ``t`` and ``k`` and the derived columns from
    :attr:`SignalTable.DERIVED`, a DBC signal's from ``dbc`` (the rig's when None), empty for any
    other. A DBC that cannot be read gives a warning and empty DBC units (the table is still
    written)."""
    try:
        dbc_cols = units.dbc_info(dbc, PER_SAMPLE + HELD)
    except HilError as exc:
        import warnings
        warnings.warn(str(exc), stacklevel=2)
        dbc_cols = {}
    own = SignalTable.DERIVED
    return {n: own[n] if n in ("t", "k") else dbc_cols.get(n) or own.get(n, units.NONE) for n in names}


def build_signals(tables: Mapping[str, tuple[tuple[str, ...], Any]], T_s: float,
                  n_samples: int, calibration: dict[str, float] | None = None) -> dict[str, np.ndarray]:
    """The whole signal table in memory (see :class:`SignalTable` for the columns)."""
    return dict(SignalTable(tables, T_s, n_samples, calibration))


def check_format(fmt: str, what: str = "signals format") -> str:
    """``fmt`` if it is a signal-table format that can be written here, else a HilError that
    says why (unknown, or its optional package is not installed): checked before a run or an
    export starts, so that nothing is written for a table that cannot be."""
    if fmt not in SIGNAL_FORMATS:
        raise HilError(f"{what} {fmt!r}: unknown (expected one of {', '.join(SIGNAL_FORMATS)})")
    if FORMATS[fmt].NEEDS:
        import importlib
        module, extra = FORMATS[fmt].NEEDS
        try:
            importlib.import_module(module)
        except ImportError:
            raise HilError(f"{what} {fmt!r} needs {module}: pip install '.[{extra}]'") from None
    return fmt


def write_signals(path: Path, signals: Mapping[str, np.ndarray], fmt: str = "npz",
                  dbc: str | Path | None = None) -> Path:
    """Write the table; returns the file written (``path`` with the format's suffix, or
    ``path`` itself when its suffix is the format's in another case, e.g. ``x.CSV``).
    NPZ (the default) is written a column at a time; the other formats hold the table in
    memory while they write it. Each column's unit and description go with it
    (:func:`column_info`, from ``dbc``, else the table's own ``dbc``, else the rig's DBC); a
    CSV's go to its sidecar ``<stem>.units.json``.

    The table is written to a temporary file beside it first and renamed over ``path`` only
    when complete: a failed write leaves an earlier file of that name as it was."""
    import os
    path = Path(path)
    if path.suffix.lower() != "." + fmt:
        path = path.with_suffix("." + fmt)
    if fmt not in SIGNAL_FORMATS:
        raise HilError(f"unknown signals format {fmt!r} (expected one of {', '.join(SIGNAL_FORMATS)})")
    info = column_info(signals, dbc if dbc is not None else getattr(signals, "dbc", None))
    form = FORMATS[fmt]
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}.{fmt}")
    temps = (tmp, *sidecars(form, tmp))
    try:
        form.write(tmp, signals, info, path.name)
        for done, final in zip(temps, (path, *sidecars(form, path)), strict=True):
            os.replace(done, final)
    except OSError as exc:      # named as the file asked for, not as its temporary twin
        if exc.filename is not None and Path(exc.filename) in temps:
            exc.filename = str(path)
        raise
    finally:
        for done in temps:
            done.unlink(missing_ok=True)
    return path


def read_signals(path: str | Path) -> dict[str, np.ndarray]:
    """Read a signal table written by :func:`write_signals` (any of :data:`SIGNAL_FORMATS`);
    the units and comments it holds are left out (:func:`hil.results.units.read_units` reads
    them)."""
    return read_with(Path(path), "signals", "read")
