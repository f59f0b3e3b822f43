"""Parquet (needs pyarrow, the ``parquet`` extra), zstd, a row group per block of samples: each
field of the Arrow schema has the metadata ``{"unit": ..., "comment": ...}``, and ``scale`` and
``offset`` for a decoded column (stored as its raw integers, null where absent: physical = raw *
scale + offset), or the ``recipe`` of a computed one (stored as float64)."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from hil.errors import HilError
from hil.results.formats.view import TableView
from hil.results.units import NONE, ColumnInfo

SUFFIX = ".parquet"
NEEDS = ("pyarrow", "parquet")
SIDECARS = ()
COMPRESSION = "zstd"


def arrow_with_info(table: Any, info: Mapping[str, ColumnInfo]) -> Any:
    """A pyarrow table with each field's metadata ``{"unit": ..., "comment": ...}``."""
    import pyarrow as pa
    fields = [f.with_metadata(info.get(f.name, NONE)._asdict()) for f in table.schema]
    return pa.Table.from_arrays(table.columns, schema=pa.schema(fields, table.schema.metadata))


def write(path: Path, signals: Mapping[str, np.ndarray], info: Mapping[str, ColumnInfo],
          name: str | None = None) -> None:
    """A row group per block of samples, zstd-compressed: a decoded column as its raw integers
    (null where no frame gave a value) with ``scale`` and ``offset`` in its field's metadata, a
    computed one (``t``, ``Tru_FluxMag``...) as float64 with its ``recipe``."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise HilError("signals format 'parquet' needs pyarrow: pip install '.[parquet]'") from None
    v = TableView(signals)
    fields = []
    for c in v.names:
        meta = info.get(c, NONE)._asdict()
        recipe = v.recipe(c)
        if recipe is not None:
            fields.append(pa.field(c, pa.float64(), metadata={**meta, "recipe": json.dumps(recipe)}))
        else:
            dtype, scale, offset = v.scaling(c)
            fields.append(pa.field(c, pa.from_numpy_dtype(dtype),
                                   metadata={**meta, "scale": repr(scale), "offset": repr(offset)}))
    schema = pa.schema(fields)
    with pq.ParquetWriter(path, schema, compression=COMPRESSION) as w:
        for b in range(v.n_blocks):
            cols = []
            for c in v.names:
                if v.recipe(c) is not None:
                    cols.append(pa.array(v.block(c, b)))
                else:
                    raw, present = v.raw(c, b)
                    cols.append(pa.array(raw, mask=None if present is None else ~present))
            w.write_table(pa.Table.from_arrays(cols, schema=schema))


def read(path: Path) -> dict[str, np.ndarray]:
    """The physical columns (float64, NaN where null), equal to the table written."""
    import pyarrow.parquet as pq
    t = pq.read_table(path)
    out = {}
    for f in t.schema:
        meta = {k.decode(): v.decode() for k, v in (f.metadata or {}).items()}
        col = t[f.name]
        x = col.to_numpy(zero_copy_only=False) if col.null_count == 0 else \
            col.cast("float64").fill_null(float("nan")).to_numpy()
        if "scale" in meta:
            x = x.astype(np.float64)
            scale, offset = float(meta["scale"]), float(meta["offset"])
            if scale != 1.0:
                x *= scale
            if offset != 0.0:
                x += offset
            if col.null_count:
                x[np.asarray(col.is_null())] = np.nan
        out[f.name] = x
    return out


def read_units(path: Path) -> dict[str, ColumnInfo]:
    """Each field's unit and comment, from its metadata."""
    import pyarrow.parquet as pq
    schema = pq.read_schema(path)
    return {f.name: ColumnInfo.from_dict({k.decode(): v.decode() for k, v in (f.metadata or {}).items()})
            for f in schema}
