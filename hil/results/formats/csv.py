"""CSV: a plain one-header-row CSV (9 significant digits) of the physical values, written a block
of rows at a time, its units in a sidecar.

The sidecar ``<stem>.units.json`` beside it holds
``{"file": ..., "columns": {name: {"unit", "comment"}}}``.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from hil.results.formats.view import TableView
from hil.results.units import ColumnInfo

SUFFIX = ".csv"
NEEDS = None
SIDECAR = ".units.json"                                   # the sidecar's suffix
SIDECARS = (SIDECAR,)


def sidecar_path(path: Path) -> Path:
    """The units sidecar of a CSV file: ``signals.csv`` -> ``signals.units.json``."""
    return path.with_suffix(SIDECAR)


def write_sidecar(path: Path, name: str, info: Mapping[str, ColumnInfo]) -> None:
    """The CSV's sidecar at ``path``, for the CSV file called ``name``."""
    doc = {"file": name, "columns": {n: i._asdict() for n, i in info.items()}}
    path.write_text(json.dumps(doc, indent=1, ensure_ascii=False) + "\n", encoding="utf-8")


def write(path: Path, signals: Mapping[str, np.ndarray], info: Mapping[str, ColumnInfo],
          name: str | None = None) -> None:
    """The CSV at ``path``, written a block of rows at a time, and its sidecar, which names the
    CSV ``name`` (``path``'s by default)."""
    v = TableView(signals)
    with open(path, "w", encoding="utf-8", newline="") as f:
        f.write(",".join(v.names) + "\n")
        for b in range(v.n_blocks):
            np.savetxt(f, np.column_stack([v.block(c, b) for c in v.names]), delimiter=",", fmt="%.9g")
    write_sidecar(sidecar_path(path), name or path.name, info)


def read(path: Path) -> dict[str, np.ndarray]:
    """The columns (floats)."""
    arr = np.genfromtxt(path, delimiter=",", names=True)
    return {n: np.asarray(arr[n]) for n in arr.dtype.names}


def read_units(path: Path) -> dict[str, ColumnInfo]:
    """The header's columns with the sidecar's units (none without a sidecar)."""
    with path.open(encoding="utf-8") as f:
        names = f.readline().strip().split(",")
    side = sidecar_path(path)
    cols = json.loads(side.read_text(encoding="utf-8")).get("columns", {}) if side.is_file() else {}
    return {n: ColumnInfo.from_dict(cols.get(n)) for n in names}
