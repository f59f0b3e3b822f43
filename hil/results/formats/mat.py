"""MATLAB .mat (version 5, uncompressed): a column vector per column, physical values.

The structs ``units`` and ``descriptions`` beside the column variables hold one char field
per column (``units.Tel_SpeedEst`` is ``'rad/s'``); the names are reserved for them.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from hil.errors import HilError
from hil.results.formats.view import TableView
from hil.results.units import ColumnInfo

SUFFIX = ".mat"
NEEDS = None
SIDECARS = ()
MAT_UNITS, MAT_DESCRIPTIONS = "units", "descriptions"     # the metadata structs


def mat_structs(info: Mapping[str, ColumnInfo]) -> dict[str, dict[str, str]]:
    """The MAT file's ``units`` and ``descriptions`` structs (a field per column whose name
    MATLAB can take as a field name)."""
    clash = [n for n in (MAT_UNITS, MAT_DESCRIPTIONS) if n in info]
    if clash:
        raise HilError(f"signals format 'mat': column name(s) {', '.join(clash)} are reserved "
                       "for the units and descriptions")
    ok = [n for n in info if n.isidentifier() and len(n) <= 63]
    return {MAT_UNITS: {n: info[n].unit for n in ok}, MAT_DESCRIPTIONS: {n: info[n].comment for n in ok}}


def write(path: Path, signals: Mapping[str, np.ndarray], info: Mapping[str, ColumnInfo],
          name: str | None = None) -> None:
    """The columns (physical float64) and the two structs, one variable at a time: MAT 5 cannot
    append to a variable, so a column is whole in memory while it is written, with the copy scipy
    makes of it (16 bytes a sample: 580 MB for an hour at 10 kHz; the other formats hold a block)."""
    from scipy.io.matlab._mio5 import MatFile5Writer
    v = TableView(signals)
    structs = mat_structs(info)
    with open(path, "wb") as f:
        w = MatFile5Writer(f, do_compression=False, oned_as="column", long_field_names=True)
        first = True
        for c in v.names:
            col = np.empty(v.n)
            for b in range(v.n_blocks):
                k0, k1 = v.bounds(b)
                col[k0:k1] = v.block(c, b)
            w.put_variables({c: col}, write_header=first)
            del col
            first = False
        w.put_variables(structs, write_header=first)


def read(path: Path) -> dict[str, np.ndarray]:
    """The column variables (each at least 1-D), without the structs."""
    from scipy.io import loadmat
    m = loadmat(path, squeeze_me=True)
    return {n: np.atleast_1d(v) for n, v in m.items()
            if not n.startswith("__") and n not in (MAT_UNITS, MAT_DESCRIPTIONS)}


def _text(v: Any) -> str:
    return v if isinstance(v, str) else "".join(np.atleast_1d(v).astype(str).ravel())


def read_units(path: Path) -> dict[str, ColumnInfo]:
    """The column variables' units and descriptions, from the structs."""
    from scipy.io import loadmat, whosmat
    names = [w[0] for w in whosmat(path) if w[0] not in (MAT_UNITS, MAT_DESCRIPTIONS)]
    m = loadmat(path, variable_names=[MAT_UNITS, MAT_DESCRIPTIONS], simplify_cells=True)
    units, desc = m.get(MAT_UNITS, {}), m.get(MAT_DESCRIPTIONS, {})
    return {n: ColumnInfo(_text(units.get(n, "")), _text(desc.get(n, ""))) for n in names}
