"""The signal table of a run: one row per sample k, one column per decoded signal.

Per-sample frames (``BENCH_Meas``, ``BENCH_Truth``, ``TGT_Pwm``, ``TGT_Telemetry``) land on
the row of their sample, found from their sequence counter (unwrapped), not from their
timestamp, so that a trace with wall-clock timestamps (a real bus, processes) gives the same
table; NaN where a frame is absent (e.g. decimated telemetry). The references (``HIL_Ref``)
are held from the sample their Seq names on. Derived physical columns are added:
measured phase currents, torque and DC link in SI units (through the firmware's
calibration), the true flux magnitude, and the reference speed. Written as NPZ (default),
CSV, MATLAB .mat, Parquet (needs pyarrow, the ``parquet`` extra) or MF4 (needs asammdf, the
``mf4`` extra).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dbc.seq import unwrap
from hil.errors import HilError

PER_SAMPLE = ("BENCH_Meas", "BENCH_Truth", "TGT_Pwm", "TGT_Telemetry")
HELD = ("HIL_Ref",)
SIGNAL_FORMATS = ("npz", "csv", "mat", "parquet", "mf4")


def sample_index(timestamps: np.ndarray, T_s: float, t0: float = 0.0) -> np.ndarray:
    """Sample index of frames stamped t_k (+ up to a period): floor((t - t0)/T_s)."""
    return np.floor((timestamps - t0) / T_s + 1e-6).astype(np.int64)


def build_signals(tables: dict[str, tuple[tuple[str, ...], np.ndarray]], T_s: float,
                  n_samples: int, calibration: dict[str, float] | None = None,
                  t0: float = 0.0) -> dict[str, np.ndarray]:
    k = np.arange(n_samples, dtype=np.int64)
    out: dict[str, np.ndarray] = {"t": k * T_s, "k": k.astype(np.float64)}
    for name in PER_SAMPLE + HELD:
        if name not in tables:
            continue
        cols, arr = tables[name]
        idx = unwrap(arr[:, 1]) if len(arr) else np.empty(0, np.int64)   # column 1: the Seq
        ok = (idx >= 0) & (idx < n_samples)
        idx, arr = idx[ok], arr[ok]
        if name in HELD:
            order = np.argsort(idx, kind="stable")
            idx, arr = idx[order], arr[order]
            pos = np.searchsorted(idx, k, side="right") - 1
            have = pos >= 0
            for j, c in enumerate(cols[1:], 1):
                col = np.full(n_samples, np.nan)
                col[have] = arr[pos[have], j]
                out[c] = col
        else:
            for j, c in enumerate(cols[1:], 1):
                col = np.full(n_samples, np.nan)
                col[idx] = arr[:, j]
                out[c] = col
    if "Tru_PsiA" in out:
        out["Tru_FluxMag"] = np.hypot(out["Tru_PsiA"], out["Tru_PsiB"])
    if calibration and "Meas_IaAdc" in out:
        lsb, mid = calibration["adc_lsb"], calibration["adc_mid"]
        out["Meas_Ia"] = (out["Meas_IaAdc"] * lsb + mid) / calibration["current_gain"]
        out["Meas_Ib"] = (out["Meas_IbAdc"] * lsb + mid) / calibration["current_gain"]
        out["Meas_Torque"] = (out["Meas_TorqueAdc"] * lsb + mid) / calibration["torque_gain"]
        out["Meas_Vdc"] = (out["Meas_VdcAdc"] * lsb + mid) / calibration["vdc_gain"]
    return out


_NEEDS = {"parquet": ("pyarrow", "parquet"), "mf4": ("asammdf", "mf4")}


def check_format(fmt: str, what: str = "signals format") -> str:
    """``fmt`` if it is a signal-table format that can be written here, else a HilError that
    says why (unknown, or its optional package is not installed): checked before a run or an
    export starts, so that nothing is written for a table that cannot be."""
    if fmt not in SIGNAL_FORMATS:
        raise HilError(f"{what} {fmt!r}: unknown (expected one of {', '.join(SIGNAL_FORMATS)})")
    if fmt in _NEEDS:
        import importlib
        module, extra = _NEEDS[fmt]
        try:
            importlib.import_module(module)
        except ImportError:
            raise HilError(f"{what} {fmt!r} needs {module}: pip install '.[{extra}]'") from None
    return fmt


def write_signals(path: Path, signals: dict[str, np.ndarray], fmt: str = "npz") -> Path:
    """Write the table; returns the file written (``path`` with the format's suffix, or
    ``path`` itself when its suffix is the format's in another case, e.g. ``x.CSV``).

    The table is written to a temporary file beside it first and renamed over ``path`` only
    when complete: a failed write leaves an earlier file of that name as it was."""
    import os
    path = Path(path)
    if path.suffix.lower() != "." + fmt:
        path = path.with_suffix("." + fmt)
    if fmt not in SIGNAL_FORMATS:
        raise HilError(f"unknown signals format {fmt!r} (expected one of {', '.join(SIGNAL_FORMATS)})")
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}.{fmt}")
    try:
        _write(tmp, signals, fmt)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def _write(path: Path, signals: dict[str, np.ndarray], fmt: str) -> None:
    if fmt == "npz":
        np.savez(path, **signals)
    elif fmt == "csv":
        names = list(signals)
        np.savetxt(path, np.column_stack([signals[n] for n in names]), delimiter=",",
                   header=",".join(names), comments="", fmt="%.9g")
    elif fmt == "mat":
        from scipy.io import savemat
        savemat(path, signals, do_compression=False, oned_as="column")
    elif fmt == "parquet":
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError:
            raise HilError("signals format 'parquet' needs pyarrow: pip install '.[parquet]'") from None
        pq.write_table(pa.table(signals), path)
    elif fmt == "mf4":
        try:
            from asammdf import MDF, Signal
        except ImportError:
            raise HilError("signals format 'mf4' needs asammdf: pip install '.[mf4]'") from None
        t = np.asarray(signals["t"], dtype=float)
        mdf = MDF(version="4.10")
        mdf.append([Signal(np.asarray(v, dtype=float), t, name=n) for n, v in signals.items() if n != "t"],
                   comment="sensorless-hil-rig signals")
        mdf.save(path, overwrite=True)


def read_signals(path: str | Path) -> dict[str, np.ndarray]:
    """Read a signal table written by :func:`write_signals` (npz, csv, mat, parquet)."""
    path = Path(path)
    suf = path.suffix.lower()
    try:
        if suf == ".npz":
            with np.load(path) as z:
                return {n: z[n] for n in z.files}
        if suf == ".csv":
            arr = np.genfromtxt(path, delimiter=",", names=True)
            return {n: np.asarray(arr[n]) for n in arr.dtype.names}
        if suf == ".mat":
            from scipy.io import loadmat
            m = loadmat(path, squeeze_me=True)
            return {n: np.atleast_1d(v) for n, v in m.items() if not n.startswith("__")}
        if suf == ".parquet":
            import pyarrow.parquet as pq
            t = pq.read_table(path)
            return {n: t[n].to_numpy() for n in t.column_names}
    except (OSError, ValueError) as exc:
        raise HilError(f"{path}: cannot read signals: {exc}") from None
    raise HilError(f"{path}: unknown signals file type {suf!r}")
